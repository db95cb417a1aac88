"""The side channel of a plant emulator behind a wire: its EmulatorControl over a Unix socket.

Why a channel of its own: the drive's protocol stays the drive's. Emulator-only CAN objects or
Modbus registers would be things a real drive lacks and a driver has to know about; here the
driver knows nothing of the emulator, and the session reaches it directly. Why a Unix socket:
the same channel serves an emulator in another process (``railc-hil sim-plant``, even in another
network namespace, which a socket in the file system crosses) and one in this process (the CAN
emulator on python-can's in-process bus in the tests), so there is one path to test, not two.
Its path is the emulator's own setting, ``[emulator] control``; unset, there is
no channel and the session resets by a move, as it must on real drives.

The protocol: one connection per call, so neither end keeps state between calls and an
emulator restarted between runs is found again. The session sends one JSON object on a line,
``{"call": "start_pass", "iteration": 3}``, ``{"call": "end_pass"}`` or ``{"call": "place", "q":
[...], "qdot": [...]}``, and the emulator answers one line once the call has taken effect:
``{}``, ``{"placed": true}`` or ``{"error": "..."}``. The session waits for the answer before its
next frame on the wire, so lockstep stays deterministic; floats travel as their shortest repr,
so a placement is bit-exact.
"""

from __future__ import annotations

import json
import logging
import os
import select
import socket
import stat
import threading
from pathlib import Path

from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.errors import AxisError, BackendError, CommunicationLost

log = logging.getLogger(__name__)

CALL_TIMEOUT = 5.0  # s for one call, connection to answer (an emulator busy with its bus answers in ms)
REQUEST_TIMEOUT = 1.0  # s the emulator waits for a request line after accepting
MAX_LINE = 1 << 16
SUN_PATH = 107  # bytes of a Unix socket's path (sockaddr_un.sun_path, less the terminating NUL)


def _read_line(sock: socket.socket) -> bytes:
    data = b""
    while not data.endswith(b"\n"):
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError("closed before a complete line")
        data += chunk
        if len(data) > MAX_LINE:
            raise ValueError(f"a line longer than {MAX_LINE} bytes")
    return data


class ControlClient:
    """The session's end: an EmulatorControl whose calls are answered by the emulator."""

    def __init__(self, path: Path, timeout: float = CALL_TIMEOUT) -> None:
        self.path, self.timeout = path, timeout

    def start_pass(self, iteration: int) -> None:
        self._call({"call": "start_pass", "iteration": iteration})

    def end_pass(self) -> None:
        self._call({"call": "end_pass"})

    def place(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> bool:
        return bool(self._call({"call": "place", "q": list(q), "qdot": list(qdot)}).get("placed"))

    def _call(self, request: dict) -> dict:
        where = f"emulator control {self.path}: {request['call']}"
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
                sock.settimeout(self.timeout)
                sock.connect(str(self.path))
                sock.sendall(json.dumps(request).encode() + b"\n")
                reply = json.loads(_read_line(sock))
        except (OSError, ValueError) as exc:  # ValueError: json's decoding errors among them
            raise CommunicationLost(f"{where}: {exc}") from exc
        if "error" in reply:
            raise AxisError(f"{where}: the emulator refused: {reply['error']}")
        return reply


def connect(path: Path | None) -> ControlClient | None:
    """The client for an emulator's ``control`` setting (None: the config names no channel)."""
    return None if path is None else ControlClient(path)


def _listen(path: Path) -> socket.socket:
    if len(os.fsencode(path)) > SUN_PATH:
        raise BackendError(f"emulator.control: {path} is longer than a Unix socket's path "
                           f"may be ({SUN_PATH} bytes)")
    if path.is_symlink() or path.exists():
        if not stat.S_ISSOCK(path.lstat().st_mode):
            raise BackendError(f"emulator.control: {path} exists and is not a socket")
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
            if probe.connect_ex(str(path)) == 0:
                raise BackendError(f"emulator.control: another emulator serves {path}")
        path.unlink()  # left by an emulator that was killed
    path.parent.mkdir(parents=True, exist_ok=True)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind(str(path))
        sock.listen(8)
    except OSError as exc:
        sock.close()
        raise BackendError(f"emulator.control: cannot listen on {path}: {exc}") from exc
    return sock


class ControlServer:
    """The emulator's end: answers each call on ``target``, either from a select loop of the
    emulator's own (``fileno`` readable: ``answer``) or from a thread (``serve_in_thread``)."""

    def __init__(self, path: Path, target: EmulatorControl) -> None:
        self.path, self.target = path, target
        self.sock = _listen(path)
        self.calls = 0
        self._thread: threading.Thread | None = None
        self._wake: tuple[int, int] | None = None  # the pipe that ends the serving thread

    def fileno(self) -> int:
        return self.sock.fileno()

    def answer(self) -> None:
        """Accept one connection and answer its call; a broken client is logged, never raised."""
        conn, _ = self.sock.accept()
        with conn:
            try:
                conn.settimeout(REQUEST_TIMEOUT)
                reply = self._dispatch(json.loads(_read_line(conn)))
                conn.sendall(json.dumps(reply).encode() + b"\n")
            except (OSError, ValueError) as exc:
                log.error("emulator control %s: %s", self.path, exc)

    def _dispatch(self, request: dict) -> dict:
        self.calls += 1
        call = request.get("call")
        try:
            if call == "start_pass":
                self.target.start_pass(int(request["iteration"]))
                return {}
            if call == "end_pass":
                self.target.end_pass()
                return {}
            if call == "place":
                q, qdot = (tuple(float(x) for x in request[k]) for k in ("q", "qdot"))
                return {"placed": self.target.place(q, qdot)}
        except Exception as exc:  # the emulator's error goes to the caller, which aborts the pass
            log.exception("emulator control %s: %s", self.path, call)
            return {"error": f"{type(exc).__name__}: {exc}"}
        return {"error": f"unknown call {call!r}"}

    def serve_in_thread(self) -> ControlServer:
        self._wake = os.pipe()
        self._thread = threading.Thread(target=self._serve, args=(self._wake[0],), name="emulator-control",
                                        daemon=True)
        self._thread.start()
        return self

    def _serve(self, wake: int) -> None:
        while wake not in (ready := select.select([self.sock, wake], [], [])[0]):
            if self.sock in ready:
                self.answer()

    def close(self) -> None:
        if self._thread is not None and self._wake is not None:
            os.write(self._wake[1], b"x")
            self._thread.join()
            for fd in self._wake:
                os.close(fd)
            self._thread, self._wake = None, None
        self.sock.close()
        self.path.unlink(missing_ok=True)
