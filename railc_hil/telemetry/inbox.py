"""The watchers' inbox: what Zenoh's callback threads hand to the one thread that applies it.

Bounded twice, in items and in payload bytes, and it never makes a producer wait: a full inbox
drops its oldest items and counts them, so a flood (a forger, a storm of replies) costs a
watcher at most the inbox's size in memory and the user sees how much was lost (``dropped``, on
the monitor's title line, in the fleet table and on the web page). Several producers (Zenoh's
threads) and one consumer share it under one lock; ``get`` waits on a condition.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Generic, TypeVar

T = TypeVar("T")

ITEMS = 4096  # events queued at most (at 1,000 messages/s of a 20-arm fleet: 4 s of backlog)
BYTES = 4 * 1024 * 1024  # payload bytes queued at most


class Inbox(Generic[T]):
    """A drop-oldest FIFO bounded to ``items`` entries and ``size`` bytes (each ``put`` says its
    item's weight: its payload's length). ``dropped`` counts what the bounds pushed out."""

    def __init__(self, items: int = ITEMS, size: int = BYTES) -> None:
        if items < 1 or size < 1:
            raise ValueError(f"inbox bounds must be >= 1, got {items} items, {size} bytes")
        self.items, self.size = items, size
        self._queue: deque[tuple[T, int]] = deque()
        self._bytes = 0
        self._ready = threading.Condition(threading.Lock())
        self.dropped = 0

    def put(self, item: T, weight: int = 0) -> None:
        """Queue ``item``; the oldest go while either bound is exceeded (an item heavier than
        the whole inbox is dropped itself, and counted)."""
        with self._ready:
            self._queue.append((item, weight))
            self._bytes += weight
            while len(self._queue) > self.items or self._bytes > self.size:
                _, gone = self._queue.popleft()
                self._bytes -= gone
                self.dropped += 1
            self._ready.notify()

    def get(self, wait: float | None) -> T | None:
        """The oldest item, waiting up to ``wait`` s (None: for ever) for one; None if none came."""
        with self._ready:
            if not self._queue and not self._ready.wait_for(lambda: bool(self._queue), wait):
                return None
            item, weight = self._queue.popleft()
            self._bytes -= weight
            return item

    def __len__(self) -> int:
        return len(self._queue)
