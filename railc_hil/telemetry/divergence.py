"""The divergence judge: is a joint's max|e| growing over passes, judged on a robust trend and
never on one noisy pass?

Each joint is judged on its own (one joint diverging cannot hide behind others converging)
over its newest ``window`` completed passes (aborted ones have no max|e| and are left out; the
rest count as equally spaced). The trend is the Theil-Sen slope of log max|e| against the pass:
the median of the slopes between every pair of passes in the window. The
judge says *diverging* when that slope, carried over the window, amounts to growth by more
than ``growth`` times. Why this estimator:

- A median of pairwise slopes ignores a single outlier (it breaks down only when about 29 % of
  the passes are bad), so one noisy pass never makes a trend.
- It has a bound one can state: if each pass's value is a converging (non-increasing) sequence
  times noise within a factor ``exp(delta)`` either way, a pair ``d`` passes apart has a slope of
  at most ``2 delta / d``, and for 8 passes at least half of the 28 pairs are 3 or more apart, so
  the median is at most ``2 delta / 3``: over the window's 7 steps at most ``exp(4.67 delta)``.
  The default ``growth`` of 4 is therefore never reached by noise within +-34 %
  (``tolerated_noise()``), whatever its pattern; the hypothesis tests check exactly that.
- Conversely, growth by ``g`` a pass under the same noise gives a slope of at least
  ``log g - 2 delta / 3``: with noise within +-30 %, any sustained growth by 1.45x a pass or more
  is called within ``window`` passes.

A one-pass rise beyond ``jump`` times, after a pass that did not rise so, is an outside change
(a disturbance switching on), as the divergence guard treats it (railc_hil/control/guard.py): the
joint's window starts again at that pass, and the passes after it show whether learning takes it
down. Values below ``floor`` (rad or m) count as the floor: growth of numerical noise is not
divergence. The judge reports the start of a divergence once; it reports again only after a
window that was not diverging.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import median

WINDOW = 8  # passes in a joint's trend
GROWTH = 4.0  # growth over the window, by the robust trend, that is divergence
JUMP = 10.0  # a one-pass rise beyond this, after a pass that did not rise so, restarts the window
FLOOR = 1e-6  # rad or m: smaller errors count as this much


@dataclass(frozen=True)
class Divergence:
    """One joint found diverging: by the trend of its passes ``first``..``last``, max|e| grew
    ``growth`` times over them (``per_pass`` a pass), to ``value`` (rad or m) in pass ``last``."""

    axis: int
    first: int
    last: int
    growth: float
    per_pass: float
    value: float


def theil_sen_slope(y: Sequence[float]) -> float:
    """The median of the slopes (y_j - y_i) / (j - i) over every pair i < j of equally spaced points."""
    if len(y) < 2:
        raise ValueError("a trend needs two points")
    return median((y[j] - y[i]) / (j - i) for i in range(len(y)) for j in range(i + 1, len(y)))


def tolerated_noise(window: int = WINDOW, growth: float = GROWTH) -> float:
    """The factor of noise (either way, any pattern) on a converging sequence that can never make
    ``window`` passes look like growth by ``growth``: each pair ``d`` apart has a slope of at most
    ``2 delta / d``, and a median is at most the median of its terms' bounds."""
    reach = median(1 / (j - i) for i in range(window) for j in range(i + 1, window))
    return math.exp(math.log(growth) / (2 * reach * (window - 1)))


class DivergenceJudge:
    """Feed it every completed pass's max|e| per joint (``observe``); it returns the joints that
    have just started to diverge."""

    def __init__(self, n_axes: int, window: int = WINDOW, growth: float = GROWTH, jump: float = JUMP,
                 floor: float = FLOOR) -> None:
        if n_axes < 1 or window < 3 or not growth > 1 or not jump > 1 or not floor > 0:
            raise ValueError("divergence judge: n_axes >= 1, window >= 3, growth > 1, jump > 1 and floor > 0")
        self.window, self.log_growth, self.log_jump, self.floor = window, math.log(growth), math.log(jump), floor
        self._passes: list[deque[tuple[int, float]]] = [deque(maxlen=window) for _ in range(n_axes)]
        self._jumped = [False] * n_axes
        self._diverging = [False] * n_axes

    def observe(self, iteration: int, max_abs_error: Sequence[float | None]) -> list[Divergence]:
        """Judge each joint after pass ``iteration``; a value that is None or not finite (an
        aborted pass, a lost sample) is left out of that joint's trend."""
        found = []
        for j, value in enumerate(max_abs_error[: len(self._passes)]):
            if value is None or not math.isfinite(value):
                continue
            verdict = self._observe_joint(j, iteration, math.log(max(abs(value), self.floor)))
            if verdict is not None:
                found.append(Divergence(j, *verdict, value))
        return found

    def _observe_joint(self, j: int, iteration: int, log_value: float) -> tuple[int, int, float, float] | None:
        passes = self._passes[j]
        jumped = bool(passes) and log_value - passes[-1][1] > self.log_jump
        if jumped and not self._jumped[j]:
            passes.clear()  # an outside change: judge learning from here on
        self._jumped[j] = jumped
        passes.append((iteration, log_value))
        if len(passes) < self.window:
            self._diverging[j] = False
            return None
        slope = theil_sen_slope([y for _, y in passes])  # over the passes judged, in order (aborted ones left out)
        log_growth = slope * (len(passes) - 1)
        diverging = log_growth > self.log_growth
        started = diverging and not self._diverging[j]
        self._diverging[j] = diverging
        return (passes[0][0], passes[-1][0], math.exp(log_growth), math.exp(slope)) if started else None
