"""Modbus RTU frames on the master side: CRC-16, the two requests the driver sends (FC03 read
holding registers, FC16 write multiple registers), checks of their replies, and register values.

Written on the bytes rather than through pymodbus, whose synchronous client polls for replies in
1 ms sleeps (bench/bench_modbus.py, docs/serial.md: 2.3 ms per transaction on a pseudo-terminal
against 0.1 ms here) and blocks per transaction, so it exchanges on several lines at once only
with a thread per line.
"""

from __future__ import annotations

import struct

from drivers.modbus.map import Register

READ_HOLDING, WRITE_MULTIPLE = 0x03, 0x10
EXCEPTION_NAMES = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "slave device failure",
    5: "acknowledge",
    6: "slave device busy",
}


class ReplyError(Exception):
    """One failed attempt at a transaction; the caller may retry it."""


class NoReply(ReplyError):
    pass


class BadCrc(ReplyError):
    pass


class BadReply(ReplyError):
    """A frame with a good CRC that does not answer the request (wrong echo or byte count)."""


class ExceptionReply(ReplyError):
    def __init__(self, function: int, code: int) -> None:
        super().__init__(f"exception {code:#04x} ({EXCEPTION_NAMES.get(code, 'unknown')}) to FC{function:02d}")
        self.code = code


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """CRC-16/MODBUS (reflected polynomial 0xA001, initial value 0xFFFF)."""
    crc = 0xFFFF
    for b in data:
        crc = (crc >> 8) ^ _TABLE[(crc ^ b) & 0xFF]
    return crc


def with_crc(body: bytes) -> bytes:
    return body + crc16(body).to_bytes(2, "little")  # the CRC goes low byte first


def crc_ok(frame: bytes) -> bool:
    return crc16(frame[:-2]) == int.from_bytes(frame[-2:], "little")


def read_request(slave: int, start: int, count: int) -> bytes:
    return with_crc(struct.pack(">BBHH", slave, READ_HOLDING, start, count))


def write_request(slave: int, start: int, words: list[int]) -> bytes:
    n = len(words)
    return with_crc(struct.pack(f">BBHHB{n}H", slave, WRITE_MULTIPLE, start, n, 2 * n, *words))


def read_reply_length(count: int) -> int:
    return 5 + 2 * count


WRITE_REPLY_LENGTH = 8
EXCEPTION_LENGTH = 5


def check_reply(frame: bytes, function: int) -> None:
    """Raise ExceptionReply for an exception frame (function code with bit 7 set)."""
    if frame[1] == function | 0x80:
        raise ExceptionReply(function, frame[2])


def read_words(frame: bytes, count: int) -> tuple[int, ...]:
    """The register values of a (CRC-checked) FC03 reply."""
    check_reply(frame, READ_HOLDING)
    if frame[2] != 2 * count:
        raise BadReply(f"FC03 reply carries {frame[2]} bytes, expected {2 * count}")
    return struct.unpack_from(f">{count}H", frame, 3)


def check_write_echo(frame: bytes, start: int, count: int) -> None:
    check_reply(frame, WRITE_MULTIPLE)
    got = struct.unpack_from(">HH", frame, 2)
    if got != (start, count):
        raise BadReply(f"FC16 reply echoes address {got[0]}, {got[1]} registers; expected {start}, {count}")


def decode(words: tuple[int, ...], offset: int, reg: Register, high_first: bool) -> int:
    """The integer value of ``reg`` whose first register is ``words[offset]``."""
    if reg.type == "uint16":
        return words[offset]
    if reg.type == "int16":
        w = words[offset]
        return w - 0x10000 if w & 0x8000 else w
    hi, lo = (words[offset], words[offset + 1]) if high_first else (words[offset + 1], words[offset])
    v = (hi << 16) | lo
    return v - 0x1_0000_0000 if v & 0x8000_0000 else v


def encode(value: int, reg: Register, high_first: bool) -> list[int]:
    """The register words of ``value``; ValueError when it does not fit the register's type."""
    lo_limit, hi_limit = {"uint16": (0, 0xFFFF), "int16": (-0x8000, 0x7FFF), "int32": (-(2**31), 2**31 - 1)}[reg.type]
    if not lo_limit <= value <= hi_limit:
        raise ValueError(f"{value} does not fit a {reg.type} register")
    if reg.type != "int32":
        return [value & 0xFFFF]
    v = value & 0xFFFF_FFFF
    words = [v >> 16, v & 0xFFFF]
    return words if high_first else words[::-1]
