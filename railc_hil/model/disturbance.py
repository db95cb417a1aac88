"""The external disturbance f1 of eq. (28), switched on from a given iteration."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from railc_hil.model.manipulator import Vector


@dataclass(frozen=True)
class SinusoidalDisturbance:
    """f1(t) = A_j sin(omega t) on every joint from ``start_iteration`` on (the paper: the fifth).

    t is the time within the pass, which restarts at zero each pass (Assumption 2), so the
    disturbance repeats from pass to pass and learning can cancel it.
    """

    amplitude: Vector = (5.0, 5.0, 5.0)
    omega: float = 5.0
    start_iteration: int = 5
    phase: float = 0.0  # rad; a scenario draws a new one per pass to make f1 non-repeating

    def active(self, iteration: int) -> bool:
        return iteration >= self.start_iteration

    def force(self, t: float) -> Vector:
        s = math.sin(self.omega * t + self.phase)
        return tuple(a * s for a in self.amplitude)

    def subtract(self, u: Vector, times: Sequence[float]) -> list[list[float]]:
        """u - f1(t) for each t in ``times``: what the actuator input leaves after the disturbance
        acts against it (the integrator asks for its three stage times in one call)."""
        w, phase, amplitude = self.omega, self.phase, self.amplitude
        out = []
        for t in times:
            s = math.sin(w * t + phase)
            out.append([x - a * s for x, a in zip(u, amplitude)])
        return out
