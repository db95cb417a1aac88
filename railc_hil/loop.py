"""The fixed-rate tick loop: read, law, limits, write, cycle. One loop for every backend.

Offline simulation, lockstep HIL tests and the daemon all run ``run_pass``; what differs is
the axis group behind it and the clock that paces it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from railc_hil.axes import AxisGroup
from railc_hil.control.laws import LearningLaw, PassRecord
from railc_hil.safety import ActuatorLimits
from railc_hil.trajectory import Reference


class Clock(Protocol):
    def start(self) -> None: ...

    def wait(self) -> None:
        """Block until the next tick is due (or return at once, for a stepped clock)."""
        ...


class SteppedClock:
    """Simulated time: one sample per tick, no waiting, fully deterministic."""

    def __init__(self, sample_time: float) -> None:
        self.sample_time = sample_time
        self.ticks = 0

    def start(self) -> None:
        self.ticks = 0

    def wait(self) -> None:
        self.ticks += 1


@dataclass(frozen=True)
class PassSignals:
    """Full-rate signals of one pass, (N, n) arrays in SI units, row k sampled at k*Ts."""

    q: np.ndarray
    qdot: np.ndarray
    e: np.ndarray
    edot: np.ndarray
    command: np.ndarray  # law output before limits
    applied: np.ndarray  # what was written to the axes
    saturated: tuple[int, ...]  # saturated samples per axis

    def record(self) -> PassRecord:
        return PassRecord(self.e, self.edot, self.command, self.applied)


def run_pass(
    axes: AxisGroup,
    law: LearningLaw,
    reference: Reference,
    limits: ActuatorLimits,
    clock: Clock,
) -> PassSignals:
    """One pass over the reference, axes already enabled and at q_d(0)."""
    n_samples = reference.n_samples
    q_d, qdot_d = reference.q_rows, reference.qdot_rows
    q_log: list[tuple[float, ...]] = [()] * n_samples
    v_log = list(q_log)
    u_log = list(q_log)
    a_log = list(q_log)
    limits.reset_counts()
    tick, clamp, read, write, cycle, wait = (
        law.tick,
        limits.clamp,
        axes.read,
        axes.write,
        axes.cycle,
        clock.wait,
    )
    clock.start()
    for k in range(n_samples):
        state = read()
        q, v = state.q, state.qdot
        e = [a - b for a, b in zip(q_d[k], q)]
        edot = [a - b for a, b in zip(qdot_d[k], v)]
        u = tick(k, e, edot)
        applied = clamp(u)
        write(applied)
        cycle()
        q_log[k], v_log[k], u_log[k], a_log[k] = q, v, u, applied
        wait()
    q_arr, v_arr = np.array(q_log), np.array(v_log)
    return PassSignals(
        q=q_arr,
        qdot=v_arr,
        e=reference.q - q_arr,
        edot=reference.qdot - v_arr,
        command=np.array(u_log),
        applied=np.array(a_log),
        saturated=tuple(limits.saturated),
    )
