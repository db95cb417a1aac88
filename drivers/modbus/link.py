"""One serial line as the Modbus master sees it: the port, the silence before each request, and
finding the reply frame among whatever else arrives.

pyserial opens and configures the port (baud rate, character format, an exclusive lock); the
exchange then reads and writes its file descriptor under select() with absolute deadlines,
because pyserial's read(n) can only wait for a fixed byte count or a per-call timeout, and a
reply's length is known only from its function byte (an exception reply is 5 bytes).

Bytes that are not part of a valid reply (noise between frames, a reply that came after its
timeout) are discarded and counted: before each request everything already received is stray,
and inside a reply the bytes before the first frame with the right slave, function and a good
CRC are stray. Reply frames are found by content, not by silence, so the line survives garbage
that arrives back to back with a reply.
"""

from __future__ import annotations

import os
import select
import time
from dataclasses import dataclass

import serial

from drivers.modbus.frames import EXCEPTION_LENGTH, BadCrc, NoReply, crc_ok
from drivers.modbus.map import Line
from drivers.modbus.timing import LineTiming

SPIN = 2e-4  # s before a gap's end spent busy-waiting: a sleep alone wakes up tens of us late


class LinkError(OSError):
    """The port itself failed (cannot be opened, vanished, I/O error): retrying will not help."""


@dataclass
class LinkStats:
    requests: int = 0  # every request sent, retries included
    retries: int = 0
    no_reply: int = 0
    bad_crc: int = 0
    exceptions: int = 0
    bad_reply: int = 0
    stray_bytes: int = 0  # received bytes that were not part of a valid reply


class Link:
    def __init__(self, path: str, line: Line, timing: LineTiming, enforce_gaps: bool, stats: LinkStats) -> None:
        self.path, self.timing, self.enforce_gaps, self.stats = path, timing, enforce_gaps, stats
        try:
            self.port = serial.Serial(path, line.baudrate, bytesize=8, parity=line.parity, stopbits=line.stopbits,
                                      timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open serial port {path!r} ({line.baudrate} baud, 8{line.parity}{line.stopbits}): "
                            f"{exc}") from exc
        self.fd = self.port.fd
        self._quiet_since = 0.0  # monotonic time the line last fell silent (end of the last reply)

    def close(self) -> None:
        self.port.close()

    def send(self, frame: bytes) -> None:
        """Discard stray input, keep the 3.5-character silence (on a real line), send."""
        waiting = self._read_available(0.0)
        self.stats.stray_bytes += len(waiting)
        if self.enforce_gaps:
            _sleep_until(self._quiet_since + self.timing.gap)
        self.stats.requests += 1
        try:
            while frame:
                frame = frame[os.write(self.fd, frame):]
        except OSError as exc:
            raise LinkError(f"serial port {self.path!r} failed while sending: {exc}") from exc

    def receive(self, slave: int, function: int, length: int, timeout: float) -> bytes:
        """The first reply frame from ``slave`` to ``function`` (``length`` bytes, or an
        exception frame) with a good CRC; NoReply when none completes within ``timeout``;
        BadCrc when a frame with the right header failed its CRC and the line then stayed quiet
        for a frame gap."""
        deadline = time.monotonic() + timeout
        buf = bytearray()
        scan = 0  # bytes before this offset cannot start a reply
        corrupt = False
        while True:
            found, scan, bad = _find_reply(buf, scan, slave, function, length)
            corrupt |= bad
            if found is not None:
                size = EXCEPTION_LENGTH if buf[found + 1] & 0x80 else length
                self.stats.stray_bytes += len(buf) - size
                self._quiet_since = time.monotonic()
                return bytes(buf[found:found + size])
            wait = min(deadline, time.monotonic() + self.timing.gap) if corrupt else deadline
            chunk = self._read_available(max(0.0, wait - time.monotonic()))
            if chunk:
                buf += chunk
            elif corrupt or time.monotonic() >= deadline:
                self._quiet_since = time.monotonic()
                self.stats.stray_bytes += len(buf)
                if corrupt:
                    raise BadCrc(f"reply from slave {slave} failed its CRC")
                raise NoReply(f"no reply from slave {slave} within {timeout * 1e3:.1f} ms")

    def _read_available(self, timeout: float) -> bytes:
        try:
            ready, _, _ = select.select([self.fd], [], [], timeout)
            return os.read(self.fd, 4096) if ready else b""
        except OSError as exc:
            raise LinkError(f"serial port {self.path!r} failed while receiving: {exc}") from exc


def _find_reply(buf: bytearray, scan: int, slave: int, function: int, length: int) -> tuple[int | None, int, bool]:
    """(offset of the first complete good reply or None, where the next scan starts, whether a
    complete candidate failed its CRC)."""
    bad = False
    incomplete = None
    for i in range(scan, len(buf) - 1):
        if buf[i] != slave or buf[i + 1] not in (function, function | 0x80):
            continue
        size = EXCEPTION_LENGTH if buf[i + 1] & 0x80 else length
        if len(buf) - i < size:
            incomplete = i if incomplete is None else incomplete
        elif crc_ok(buf[i:i + size]):
            return i, i, bad
        else:
            bad = True
    return None, incomplete if incomplete is not None else max(scan, len(buf) - 1), bad


def _sleep_until(deadline: float) -> None:
    remaining = deadline - time.monotonic()
    if remaining > SPIN:
        time.sleep(remaining - SPIN)
    while time.monotonic() < deadline:
        pass
