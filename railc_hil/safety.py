"""Limits enforced by the loop, not by each driver: actuator saturation, counted per joint."""

from __future__ import annotations

from collections.abc import Sequence


class ActuatorLimits:
    """Symmetric per-joint command limits |u_j| <= u_max_j (N·m / N, or rad/s / m/s).

    Saturated samples are counted per joint so that a pass's summary says how often the
    actuator, not the law, decided the command; learning from a saturated pass is then
    learning from the plant's real input.
    """

    def __init__(self, maximum: tuple[float, ...]) -> None:
        if any(not (m > 0) for m in maximum):
            raise ValueError(f"actuator limits must be > 0, got {maximum}")
        self.maximum = tuple(float(m) for m in maximum)
        self.saturated = [0] * len(maximum)

    def reset_counts(self) -> None:
        self.saturated = [0] * len(self.maximum)

    def clamp(self, u: Sequence[float]) -> Sequence[float]:
        for x, m in zip(u, self.maximum):
            if x > m or x < -m:
                break
        else:
            return u  # the common case: nothing to clamp, nothing to copy
        out = list(u)
        for j, (x, m) in enumerate(zip(u, self.maximum)):
            if x > m:
                out[j] = m
                self.saturated[j] += 1
            elif x < -m:
                out[j] = -m
                self.saturated[j] += 1
        return out
