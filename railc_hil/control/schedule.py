"""Gain switching, eq. (4): K^{i+1} = beta(i) K^i, with a cap.

The paper contradicts itself about beta (it states beta(i) > 1 and increasing, prints
"K^{i+1} = 2i K^i" and also "beta = 0.75"), so the schedule is configuration:

    constant   beta(i) = beta
    affine     beta(i) = beta + slope * i
    geometric  beta(i) = beta * ratio**i

and every kind is capped per joint, because the gain a sampled loop tolerates is bounded
(about 2 lambda_min(D) / Ts, see docs/gain-bound.md) and actuator torque is limited.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

Gains = tuple[float, ...]


@dataclass(frozen=True)
class GainSchedule:
    kind: Literal["constant", "affine", "geometric"] = "constant"
    beta: float = 1.0
    slope: float = 0.0
    ratio: float = 1.0
    kp_max: Gains | None = None
    kd_max: Gains | None = None

    def factor(self, iteration: int) -> float:
        if self.kind == "constant":
            return self.beta
        if self.kind == "affine":
            return self.beta + self.slope * iteration
        try:
            return self.beta * self.ratio**iteration
        except OverflowError:  # ratio**i past the float range: capped gains stay at their caps
            return math.inf

    def next_gains(self, iteration: int, kp: Gains, kd: Gains) -> tuple[Gains, Gains]:
        """Gains for pass iteration+1 from those of pass ``iteration``."""
        b = self.factor(iteration)
        # a zero gain stays zero (inf * 0 would be NaN); the config refuses uncapped overflow
        return _capped([b * k if k else 0.0 for k in kp], self.kp_max), _capped([b * k if k else 0.0 for k in kd],
                                                                                self.kd_max)


def _capped(gains: list[float], cap: Gains | None) -> Gains:
    if cap is None:
        return tuple(gains)
    return tuple(min(g, c) for g, c in zip(gains, cap))
