"""Bounds on what the ``history/**`` queryable serves, so that a peer cannot make the robot read
its store and send hundreds of MB in seconds (the robot's CPU and link belong to the loop).

One query's replies are capped (``MAX_REPLY_BYTES``: more is refused with a hint to narrow the
query, never cut silently), and all queries together draw on one token bucket of reply bytes
(``RATE`` per second sustained, ``BURST`` at once), each also paying ``QUERY_COST`` so that many
tiny queries are bounded too. A refused query gets an error reply saying when to retry.
Legitimate use fits with room to spare: a monitor catching up asks for one run's summaries
(about 1 kB per pass), fetch-profile for one profile (150 kB at 1 kHz).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

MAX_REPLY_BYTES = 16 * 2**20
RATE = 4 * 2**20  # bytes per second
BURST = 32 * 2**20
QUERY_COST = 16 * 2**10


class LimitExceeded(ValueError):
    """A query beyond the limits; the message goes back to the querier."""


def bounded(replies: Iterable[tuple], size: Callable[[tuple], int], limit: int) -> list[tuple]:
    """The replies while their total size stays within ``limit``; LimitExceeded past it."""
    kept, total = [], 0
    for reply in replies:
        total += size(reply)
        if total > limit:
            raise LimitExceeded(f"the query matches more than {limit} bytes of history: narrow it (a run, "
                                "?from=;to=, or history/latest/profile)")
        kept.append(reply)
    return kept


class ReplyBudget:
    """A token bucket of reply bytes shared by every query; thread-safe (Zenoh may answer
    queries on several threads)."""

    def __init__(self, rate: float = RATE, burst: float = BURST, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate, self.burst, self.clock = rate, burst, clock
        self.tokens, self.at = burst, clock()
        self.lock = threading.Lock()

    def _refill(self) -> None:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.at) * self.rate)
        self.at = now

    def admit(self) -> None:
        """Before a query is read: LimitExceeded while the bucket cannot pay for one."""
        with self.lock:
            self._refill()
            if self.tokens < QUERY_COST:
                wait = (QUERY_COST - self.tokens) / self.rate
                raise LimitExceeded(f"history is limited to {self.rate / 2**20:g} MiB/s of replies: retry in "
                                    f"{wait:.1f} s")

    def spend(self, nbytes: int) -> None:
        """After: what the query's replies cost (the bucket may go below zero by one query)."""
        with self.lock:
            self._refill()
            self.tokens -= nbytes + QUERY_COST
