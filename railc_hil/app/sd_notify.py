"""systemd service notifications (sd_notify): one datagram to $NOTIFY_SOCKET per message.

A few lines instead of a dependency: the protocol is "KEY=VALUE\\n..." in a unix datagram, the
socket path taken from the environment, a leading '@' meaning Linux's abstract namespace.
"""

from __future__ import annotations

import os
import socket
import time


class Notifier:
    def __init__(self, path: str | None, watchdog_usec: int | None) -> None:
        self.path = path
        self.watchdog_timeout = watchdog_usec / 1e6 if watchdog_usec else None  # s: systemd's WatchdogSec
        self.watchdog_interval = watchdog_usec / 1e6 / 2 if watchdog_usec else None  # kick at half
        self._last_kick = 0.0
        self.is_ready = False

    @classmethod
    def from_env(cls) -> Notifier:
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        if pid is not None and pid != str(os.getpid()):
            usec = None  # the watchdog is meant for another process
        return cls(os.environ.get("NOTIFY_SOCKET"), int(usec) if usec else None)

    def send(self, message: str) -> bool:
        if not self.path:
            return False
        address = "\0" + self.path[1:] if self.path.startswith("@") else self.path
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            try:
                sock.sendto(message.encode(), address)
            except OSError:
                return False  # systemd gone: nothing to tell, and never a reason to stop the loop
        return True

    def ready(self, status: str = "") -> None:
        self.is_ready = True
        self.send("READY=1\n" + (f"STATUS={status}\n" if status else ""))

    def status(self, status: str) -> None:
        self.send(f"STATUS={status}\n")

    def stopping(self) -> None:
        self.send("STOPPING=1\n")

    def keepalive(self) -> None:
        """WATCHDOG=1 at most every half watchdog interval; cheap enough to call every second."""
        if self.watchdog_interval is None:
            return
        now = time.monotonic()
        if now - self._last_kick >= self.watchdog_interval:
            self._last_kick = now
            self.send("WATCHDOG=1\n")
