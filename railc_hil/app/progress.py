"""The progress bar of `railc-hil run` and of long exports: on a terminal only, never in a file.

The bar lives on stderr and only when stderr is a terminal (and TERM is not "dumb"): `run > log.txt`
keeps the bar on the screen and the file free of control characters, and the daemon's journal
never sees one. It moves inside a pass: the loop's decimated sample hook only stores the tick
(an attribute write, so the loop never waits on a terminal), and a thread redraws a few times a
second. Anything printed while the bar shows goes through ``hidden()``, which takes the bar off
its line first and puts it back after.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import TextIO

REDRAW = 0.2  # s between redraws
HOOK_PERIOD = 0.1  # s of loop time between the samples the bar sees


def is_terminal(stream: TextIO) -> bool:
    """Whether ``stream`` is a terminal that understands carriage return and erase-line."""
    try:
        return stream.isatty() and os.environ.get("TERM", "") != "dumb"
    except ValueError:  # closed
        return False


class Progress:
    """Passes (or any units of work) done, drawn as one line. With ``stream`` None it is off and
    costs nothing: no thread, no sample hook."""

    def __init__(self, stream: TextIO | None, unit: str = "pass") -> None:
        self.stream, self.unit = stream, unit
        self.total, self.done, self.first = 0, 0, 0
        self.n_samples, self.k = 0, 0
        self.t0 = time.monotonic()
        self._shown = False
        self._quiet_until = 0.0  # a log line was just written: no redraw over it before then
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @classmethod
    def on_terminal(cls, quiet: bool = False, unit: str = "pass", stream: TextIO | None = None) -> Progress:
        """A bar on stderr if it is a terminal and not ``quiet``, otherwise one that is off."""
        stream = sys.stderr if stream is None else stream
        return cls(stream if not quiet and is_terminal(stream) else None, unit)

    @property
    def live(self) -> bool:
        return self.stream is not None

    # -- the producer side ---------------------------------------------------------------------

    def start(self, last: int, first: int = 0, n_samples: int = 0) -> None:
        """Work from ``first`` up to (not including) ``last``; ``n_samples`` ticks per unit when
        the sample hook reports within one."""
        self.total, self.first, self.done, self.n_samples, self.k = last, first, first, n_samples, 0
        self.t0 = time.monotonic()
        if self.live and self._thread is None:
            self._thread = threading.Thread(target=self._run, name="progress", daemon=True)
            self._thread.start()
            for handler in logging.getLogger().handlers:
                handler.addFilter(self._before_log)

    def sample_hook(self, sample_time: float) -> _Tick | None:
        """The loop's SampleHook (railc_hil.runtime.loop) that moves the bar inside a pass."""
        return _Tick(self, max(1, round(HOOK_PERIOD / sample_time))) if self.live else None

    def pass_done(self, index: int) -> None:
        """Unit ``index`` is finished (a pass, an exported pass)."""
        self.done, self.k = index + 1, 0

    def finish(self) -> None:
        """Stop redrawing and take the bar off the screen."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            self._erase()
        for handler in logging.getLogger().handlers:
            handler.removeFilter(self._before_log)

    def _before_log(self, record: logging.LogRecord) -> bool:
        """A logging filter: a log line takes the bar off its line and holds the next redraw."""
        with self._lock:
            self._erase()
            self._quiet_until = time.monotonic() + REDRAW
        return True

    @contextmanager
    def hidden(self) -> Iterator[None]:
        """Print inside this: the bar leaves its line first and comes back after."""
        with self._lock:
            self._erase()
            try:
                yield
            finally:
                if self._thread is not None:
                    self._draw()

    # -- drawing -------------------------------------------------------------------------------

    def line(self, width: int) -> str:
        """The bar as text of at most ``width`` characters."""
        span = max(self.total - self.first, 1)
        within = self.k / self.n_samples if self.n_samples and self.done < self.total else 0.0
        fraction = min(1.0, (self.done - self.first + within) / span)
        elapsed = time.monotonic() - self.t0
        eta = f"  {_clock(elapsed * (1 - fraction) / fraction)} left" if fraction > 0.02 else ""
        current = min(self.done + 1, self.total)
        text = f" {self.unit} {current}/{self.total} {100 * fraction:3.0f}%  {_clock(elapsed)}{eta}"
        bar_width = max(0, min(30, width - len(text) - 3))
        filled = int(bar_width * fraction)
        bar = f"[{'#' * filled}{'.' * (bar_width - filled)}]" if bar_width >= 5 else ""
        return (bar + text)[:width]

    def _run(self) -> None:
        while not self._stop.wait(REDRAW):
            with self._lock:
                if time.monotonic() >= self._quiet_until:
                    self._draw()

    def _draw(self) -> None:
        assert self.stream is not None
        width = shutil.get_terminal_size((80, 24)).columns - 1  # never the last column: no wrap
        self.stream.write("\r" + self.line(width) + "\033[K")
        self.stream.flush()
        self._shown = True

    def _erase(self) -> None:
        if self._shown and self.stream is not None:
            self.stream.write("\r\033[K")
            self.stream.flush()
            self._shown = False


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(seconds + 0.5), 60)
    return f"{minutes}:{secs:02d}"


class _Tick:
    """SampleHook of the bar: stores the tick, nothing else (the loop must not wait on a terminal)."""

    __slots__ = ("progress", "every")

    def __init__(self, progress: Progress, every: int) -> None:
        self.progress, self.every = progress, every

    def __call__(self, k: int, t: float, q: Sequence[float], qdot: Sequence[float], e: Sequence[float],
                 u: Sequence[float]) -> None:
        self.progress.k = k
