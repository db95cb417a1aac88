"""The reset between passes: bring the axes to q_d(0) and record how close they got.

Assumption 2 of the paper (q(0) = q_d(0), qdot(0) = qdot_d(0) in every pass) is an
assumption: a real reset ends at rest, near q_d(0). The move is a quintic to q_d(0) run
through the same loop (run_pass, with the supervisor and the clock of the passes) under a
PID whose integral holds gravity, followed by hold windows until the axes settle or the
timeout expires. The residual error is stored with the pass.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Literal, Protocol

import numpy as np

from railc_hil.control.laws import LearningLaw, PassRecord
from railc_hil.control.trajectory import Reference, move
from railc_hil.hal.axes import AxisGroup
from railc_hil.runtime.loop import Clock, run_pass
from railc_hil.runtime.safety import ActuatorLimits, PassAborted, Supervisor


class ResetFailed(PassAborted):
    pass


class ResetSettings(Protocol):
    """What a reset needs to know ([reset] of the config, railc_hil.app.config.ResetSection):
    per-axis PID gains and peak speed, the settle tolerances and the time-out."""

    mode: Literal["auto", "ideal", "move"]
    kp: Sequence[float]
    kd: Sequence[float]
    ki: Sequence[float]
    max_velocity: Sequence[float]
    settle_position: float
    settle_velocity: float
    settle_time: float
    timeout: float


Gravity = Callable[[Sequence[float]], Sequence[float]]


class ResetController(LearningLaw):
    """PID on the move's error plus, in torque mode, gravity of the nominal model at the move's
    setpoint: without it the integral alone must hold 25 N on d3 and hunts against Coulomb
    friction for seconds. The integral is clamped so that ki * integral alone never exceeds the
    actuator limit (anti-windup)."""

    name = "reset"

    def __init__(
        self,
        reference: Reference,
        cfg: ResetSettings,
        limit: tuple[float, ...],
        gravity: Gravity | None = None,
    ) -> None:
        super().__init__(reference.n_samples, tuple(cfg.kp), tuple(cfg.kd))
        self.cfg, self.limit, self.reference, self.gravity = cfg, limit, reference, gravity
        sample_time = reference.sample_time
        self.ki = tuple(cfg.ki)
        self.sample_time = sample_time
        self.integral_max = tuple(m / k if k > 0 else 0.0 for m, k in zip(limit, self.ki))
        self.integral = [0.0] * len(self.ki)
        self._zero = [0.0] * len(self.ki)

    def tick(self, k: int, e: Sequence[float], edot: Sequence[float]) -> list[float]:
        ts = self.sample_time
        self.integral = [max(-c, min(c, i + x * ts)) for i, x, c in zip(self.integral, e, self.integral_max)]
        hold = self.gravity(self.reference.q_rows[k]) if self.gravity is not None else self._zero
        return [
            p * a + d * b + g * i + h
            for p, d, g, a, b, i, h in zip(self.kp, self.kd, self.ki, e, edot, self.integral, hold)
        ]

    def continued(self, reference: Reference) -> ResetController:
        """The same controller for a further hold window, integral carried over."""
        nxt = ResetController(reference, self.cfg, self.limit, self.gravity)
        nxt.integral = self.integral
        return nxt

    def _next_profile(self, record: PassRecord) -> np.ndarray:
        raise TypeError("a reset move does not learn")


def move_to_start(
    axes: AxisGroup,
    target: list[float],
    cfg: ResetSettings,
    limits: ActuatorLimits,
    supervisor: Supervisor,
    clock: Clock,
    sample_time: float,
    gravity: Gravity | None = None,
    keepalive: Callable[[], None] | None = None,
    max_samples: int | None = None,
) -> list[float]:
    """Move to ``target`` at rest and settle; returns the residual q - target per axis. A move
    of more than ``max_samples`` samples (at reset.max_velocity) is refused before it is built."""
    start = list(axes.read().q)
    _check_inside(supervisor, start, "the arm is at")
    _check_inside(supervisor, target, "the reset's target is")
    span = np.abs(np.subtract(target, start))
    duration = max(0.05, float(np.max(15 / 8 * span / np.asarray(cfg.max_velocity))))
    samples = (duration + max(cfg.settle_time, sample_time)) / sample_time
    if max_samples is not None and samples > max_samples:
        raise ResetFailed(f"the reset move would take {duration:.3g} s at reset.max_velocity, {samples:.3g} samples, "
                          f"more than a pass may hold ({max_samples}): not moving")
    reference = move(start, target, sample_time, duration, hold=max(cfg.settle_time, sample_time))
    controller = ResetController(reference, cfg, limits.maximum, gravity)
    signals = run_pass(axes, controller, reference, limits, supervisor, clock, keepalive)
    hold = move(target, target, sample_time, sample_time, hold=max(cfg.settle_time, sample_time))
    window = max(1, int(round(cfg.settle_time / sample_time)))
    waited = 0.0
    while not _settled(signals.e[-window:], signals.qdot[-window:], cfg):
        if waited >= cfg.timeout:
            residual = np.abs(signals.e[-1])
            raise ResetFailed(
                f"reset did not settle within {cfg.timeout:g} s: |q - q_d(0)| = "
                + ", ".join(f"{x:.3g}" for x in residual)
                + f" (tolerance {cfg.settle_position:g})"
            )
        controller = controller.continued(hold)
        signals = run_pass(axes, controller, hold, limits, supervisor, clock, keepalive)
        waited += hold.n_samples * sample_time
    return (np.asarray(axes.read().q) - np.asarray(target)).tolist()


def _check_inside(supervisor: Supervisor, q: Sequence[float], what: str) -> None:
    """A move only between points inside the [safety] position box: the straight quintic path
    between two such points stays inside it, and its duration stays within what the config's
    size check allowed (railc_hil/app/limits_check.py)."""
    lim = supervisor.limits
    for j, (x, lo, hi) in enumerate(zip(q, lim.position_min, lim.position_max)):
        if not lo <= x <= hi:
            raise ResetFailed(f"{what} {x:.6g} on axis {j + 1}, outside the position limits [{lo:g}, {hi:g}]: "
                              "not moving")


def _settled(e: np.ndarray, qdot: np.ndarray, cfg: ResetSettings) -> bool:
    return bool(np.all(np.abs(e) <= cfg.settle_position) and np.all(np.abs(qdot) <= cfg.settle_velocity))
