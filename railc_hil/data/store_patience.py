"""How long a write to the store waits for the store: another writer's lock, a disk that is full
for a moment, a flaky disk.

Every write of a Store goes through ``Patience.run``: a failure that may pass (a lock, a full
disk, an I/O error: StoreUnwritable.retryable) is tried again after a pause that doubles up to
``MAX_PAUSE``, for ``seconds`` in all; damage and bad input are not retried. SQLite's own wait
for a lock (its busy handler) is kept short on a writing connection (``BUSY_WAIT``), so that
the waiting happens here, where ``keepalive`` is called at least every ``STEP`` seconds (systemd's
watchdog, WatchdogSec=2, must not kill a daemon that waits for a lock) and ``stopping`` is asked
whether to give up at once (a SIGTERM: systemd's TimeoutStopSec leaves no time to wait out a lock).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TypeVar

from railc_hil.data.store_errors import StoreUnwritable

log = logging.getLogger(__name__)

T = TypeVar("T")

DEFAULT_SECONDS = 30.0  # store.commit_patience's default
BUSY_WAIT = 0.2  # s SQLite's busy handler waits for a lock before it answers SQLITE_BUSY to us
FIRST_PAUSE = 0.05  # s before the second try of a write that failed for want of space or an I/O error
MAX_PAUSE = 2.0
STEP = 0.1  # s between keep-alives (and looks at ``stopping``) while pausing


@dataclass(frozen=True)
class Patience:
    """How long a write may wait, and who is told that the process is alive meanwhile."""

    seconds: float = DEFAULT_SECONDS
    keepalive: Callable[[], None] | None = None
    stopping: Callable[[], bool] | None = None  # True: give up now (a stop was requested)

    def watched(self, keepalive: Callable[[], None] | None, stopping: Callable[[], bool] | None) -> Patience:
        return replace(self, keepalive=keepalive, stopping=stopping)

    def run(self, write: Callable[[], T], what: str) -> T:
        """``write()``, tried again while it fails in a way that may pass, for up to ``seconds``;
        the last StoreUnwritable when it does not (its message says how long it waited)."""
        deadline: float | None = None
        pause = FIRST_PAUSE
        tries = 0
        while True:
            tries += 1
            try:
                result = write()
            except StoreUnwritable as exc:
                now = time.monotonic()
                if deadline is None:
                    deadline = now + self.seconds
                    if exc.retryable and self.seconds > 0:
                        log.warning("%s: %s; trying again for up to %g s", what, exc, self.seconds)
                if not exc.retryable or now >= deadline or self._stopping():
                    if tries > 1:
                        waited = now - deadline + self.seconds
                        message = f"{exc} (still, after {tries} tries in {waited:.1f} s)"
                        raise StoreUnwritable(message, exc.code) from exc
                    raise
                if not exc.busy:  # SQLite's busy handler has already waited for a lock
                    self._pause(min(pause, deadline - now))
                    pause = min(2 * pause, MAX_PAUSE)
                self._keepalive()
                continue
            if tries > 1:
                log.warning("%s: done at try %d", what, tries)
            return result

    def _pause(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0 and not self._stopping():
            self._keepalive()
            time.sleep(min(left, STEP))

    def _keepalive(self) -> None:
        if self.keepalive is not None:
            self.keepalive()

    def _stopping(self) -> bool:
        return self.stopping is not None and self.stopping()
