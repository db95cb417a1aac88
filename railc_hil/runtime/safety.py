"""Limits enforced by the loop, not by each driver: actuator saturation (counted per joint)
and the supervisor that stops a pass on any unsafe sample."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from railc_hil.hal.axes import AxisFault, AxisState


@mypyc_attr(allow_interpreted_subclasses=True)
class ActuatorLimits:
    """Symmetric per-joint command limits |u_j| <= u_max_j (N·m / N, or rad/s / m/s).

    Saturated samples are counted per joint so that a pass's summary says how often the
    actuator, not the law, decided the command; learning from a saturated pass is then
    learning from the plant's real input.
    """

    def __init__(self, maximum: tuple[float, ...], names: Sequence[str] | None = None) -> None:
        if any(not (m > 0) for m in maximum):
            raise ValueError(f"actuator limits must be > 0, got {maximum}")
        self.maximum = tuple(float(m) for m in maximum)
        # the joints' names ([[joints]]), so that a trip says which joint
        self.names = tuple(names) if names is not None else tuple(f"axis {j + 1}" for j in range(len(maximum)))
        self.saturated = [0] * len(maximum)

    def reset_counts(self) -> None:
        self.saturated = [0] * len(self.maximum)

    def clamp(self, u: Sequence[float]) -> Sequence[float]:
        """u limited to the actuator range; a non-finite command is a trip, never clamped."""
        for x, m in zip(u, self.maximum):
            if not -m <= x <= m:  # also true for NaN
                break
        else:
            return u  # the common case: nothing to clamp, nothing to copy
        out = list(u)
        for j, (x, m) in enumerate(zip(u, self.maximum)):
            if not math.isfinite(x):  # before the range tests: inf must trip, not saturate
                raise PassAborted(f"non-finite command on {self.names[j]}: {x}")
            if x > m:
                out[j] = m
                self.saturated[j] += 1
            elif x < -m:
                out[j] = -m
                self.saturated[j] += 1
        return out


class PassAborted(Exception):
    """A safety trip: the message is the reason stored with the aborted pass."""


@dataclass(frozen=True)
class SafetyLimits:
    """Per-axis limits the supervisor enforces (SI units)."""

    position_min: tuple[float, ...]
    position_max: tuple[float, ...]
    velocity_max: tuple[float, ...]
    following_error_max: tuple[float, ...]
    stale_cycles: int  # consecutive samples without fresh feedback that are tolerated


@mypyc_attr(allow_interpreted_subclasses=True)
class Supervisor:
    """Checks every sample and every command; a failed check raises PassAborted.

    The checks are written as range tests (lo <= x <= hi), which are False for NaN, so one
    comparison per value covers both "out of range" and "not finite"; the slow path that
    explains the trip runs only when one fails. A stop request (a signal) is honoured at the
    next tick, through the same abort path.
    """

    def __init__(self, limits: SafetyLimits, actuator: ActuatorLimits) -> None:
        self.limits = limits
        self.actuator = actuator
        self.names = actuator.names
        self._ranges = list(zip(limits.position_min, limits.position_max))
        # per axis (position min, max, velocity max, following error max): one zip per tick
        self._bounds = list(zip(limits.position_min, limits.position_max, limits.velocity_max,
                                limits.following_error_max))
        self._healthy = (AxisFault.NONE,) * len(limits.position_min)
        self.stop_reason: str | None = None
        self._stale = 0

    def request_stop(self, reason: str) -> None:
        self.stop_reason = reason

    def start_pass(self) -> None:
        self._stale = 0

    def check_feedback(self, state: AxisState, e: Sequence[float]) -> None:
        if self.stop_reason is not None:
            raise PassAborted(self.stop_reason)
        if state.faults != self._healthy:
            raise PassAborted(describe_faults(state.faults, self.names))
        if state.fresh:
            self._stale = 0
        else:
            self._stale += 1
            if self._stale > self.limits.stale_cycles:
                raise PassAborted(f"stale feedback for {self._stale} cycles (limit {self.limits.stale_cycles})")
        for x, v, err, (lo, hi, vm, em) in zip(state.q, state.qdot, e, self._bounds):
            if not (lo <= x <= hi and -vm <= v <= vm and -em <= err <= em):
                raise PassAborted(self._explain(state, e))

    def _explain(self, state: AxisState, e: Sequence[float]) -> str:
        """The slow path: which check failed first, on which axis, by how much."""
        lim = self.limits
        for j, (x, (lo, hi)) in enumerate(zip(state.q, self._ranges)):
            if not lo <= x <= hi:
                return _out_of("position", self.names[j], x, f"[{lo:g}, {hi:g}]")
        for j, (v, m) in enumerate(zip(state.qdot, lim.velocity_max)):
            if not -m <= v <= m:
                return _out_of("velocity", self.names[j], v, f"+-{m:g}")
        for j, (x, m) in enumerate(zip(e, lim.following_error_max)):
            if not -m <= x <= m:
                return _out_of("following error", self.names[j], x, f"+-{m:g}")
        return "supervisor check failed"


def _out_of(what: str, name: str, value: float, bound: str) -> str:
    if not math.isfinite(value):
        return f"non-finite {what} on {name}: {value}"
    return f"{what} limit on {name}: {value:.4g} outside {bound}"


def describe_faults(faults: tuple[AxisFault, ...], names: Sequence[str]) -> str:
    parts = [f"{names[j]}: {AxisFault(f).name}" for j, f in enumerate(faults) if f]
    return "drive fault (" + ", ".join(parts) + ")"
