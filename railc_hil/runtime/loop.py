"""The fixed-rate tick loop and its clocks. One loop for every backend.

Offline simulation, lockstep HIL tests and the daemon all run ``run_pass``; what differs is
the axis group behind it and the clock that paces it: ``SteppedClock`` (simulated time, no
waiting) or ``RealTimeClock`` (absolute deadlines on CLOCK_MONOTONIC).
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from mypy_extensions import mypyc_attr

from railc_hil.control.laws import LearningLaw
from railc_hil.control.trajectory import Reference
from railc_hil.data.signals import PassSignals
from railc_hil.hal.axes import AxisGroup, CommandMode
from railc_hil.hal.errors import AxisError
from railc_hil.runtime.safety import ActuatorLimits, PassAborted, Supervisor


class OverrunAbort(PassAborted):
    """Too many consecutive ticks started after their deadline."""


@dataclass(frozen=True)
class TimingStats:
    """Wake-up lateness (s) over a pass and the count of overruns (ticks begun late)."""

    ticks: int
    lateness_median: float
    lateness_p99: float
    lateness_p999: float
    lateness_max: float
    overruns: int

    @staticmethod
    def of(lateness: np.ndarray, overruns: int) -> TimingStats:
        if lateness.size == 0:
            return TimingStats(0, 0.0, 0.0, 0.0, 0.0, overruns)
        med, p99, p999 = np.percentile(lateness, [50, 99, 99.9])
        return TimingStats(
            int(lateness.size), float(med), float(p99), float(p999), float(lateness.max()), overruns
        )


class SampleHook(Protocol):
    """Receives decimated live samples (tick, t, q, qdot, e, command) from inside the loop."""

    every: int  # ticks between samples

    def __call__(
        self, k: int, t: float, q: Sequence[float], qdot: Sequence[float], e: Sequence[float], u: Sequence[float]
    ) -> None: ...


class Clock(Protocol):
    def start(self) -> None: ...

    def wait(self) -> None:
        """Block until the next tick is due (or return at once, for a stepped clock)."""
        ...

    def stats(self) -> TimingStats: ...


@mypyc_attr(allow_interpreted_subclasses=True)
class SteppedClock:
    """Simulated time: one sample per tick, no waiting, fully deterministic."""

    def __init__(self, sample_time: float) -> None:
        self.sample_time = sample_time
        self.ticks = 0

    def start(self) -> None:
        self.ticks = 0

    def wait(self) -> None:
        self.ticks += 1

    def stats(self) -> TimingStats:
        return TimingStats(self.ticks, 0.0, 0.0, 0.0, 0.0, 0)


@mypyc_attr(allow_interpreted_subclasses=True)
class RealTimeClock:
    """Absolute deadlines t0 + k Ts on the monotonic clock: sleep until ``spin`` before the
    deadline, then busy-wait, because a sleep alone wakes up tens of microseconds late.

    A tick whose deadline has already passed when ``wait`` is called is an overrun; it runs at
    once (the schedule does not drift, the sample index stays the time index the learned
    profile needs), and ``max_consecutive_overruns`` in a row abort the pass.
    """

    def __init__(self, sample_time: float, spin: float = 200e-6, max_consecutive_overruns: int = 10) -> None:
        if sample_time <= 0 or spin < 0:
            raise ValueError("RealTimeClock: sample_time must be > 0 and spin >= 0")
        self.sample_time = sample_time
        self.spin = spin
        self.max_consecutive = max_consecutive_overruns
        self.start()

    def start(self) -> None:
        """The first tick is due one period from now: tick 0 has no earlier work to overrun."""
        self._next = time.monotonic() + self.sample_time
        self._lateness: list[float] = []
        self.overruns = 0
        self._consecutive = 0

    def wait(self) -> None:
        deadline = self._next
        self._next = deadline + self.sample_time
        now = time.monotonic()
        if now > deadline:
            self.overruns += 1
            self._consecutive += 1
            self._lateness.append(now - deadline)
            if self._consecutive > self.max_consecutive:
                raise OverrunAbort(
                    f"{self._consecutive} consecutive overruns (limit {self.max_consecutive}), "
                    f"last one {1e6 * (now - deadline):.0f} us late"
                )
            return
        self._consecutive = 0
        remaining = deadline - now - self.spin
        if remaining > 0:
            time.sleep(remaining)
        monotonic = time.monotonic
        while (now := monotonic()) < deadline:
            pass
        self._lateness.append(now - deadline)

    def stats(self) -> TimingStats:
        return TimingStats.of(np.asarray(self._lateness), self.overruns)


class PassInterrupted(Exception):
    """A pass ended early; carries the reason and the signals recorded up to then."""

    def __init__(self, reason: str, signals: PassSignals) -> None:
        super().__init__(reason)
        self.reason = reason
        self.signals = signals


def run_pass(
    axes: AxisGroup,
    law: LearningLaw,
    reference: Reference,
    limits: ActuatorLimits,
    supervisor: Supervisor,
    clock: Clock,
    keepalive: Callable[[], None] | None = None,
    on_sample: SampleHook | None = None,
) -> PassSignals:
    """One pass over the reference, axes already enabled and at q_d(0).

    Per tick: wait for the deadline, read, check the feedback, law, limits (a non-finite command
    trips there), write, cycle. In velocity mode the command is qdot_d + the law's output
    (reference adjustment: the law learns a velocity correction, in rad/s and m/s).

    A safety trip or a fault of the axes (AxisError) raises PassInterrupted with what was
    recorded; the caller (the session) owns the abort path. ``keepalive`` (the systemd watchdog)
    is called every 50 ms of loop time (it rate-limits itself), so a hung loop stops kicking it.
    ``on_sample`` (live telemetry) sees every ``on_sample.every``-th tick and must return at once
    (it only enqueues).
    """
    n_samples = reference.n_samples
    q_d, qdot_d = reference.q_rows, reference.qdot_rows
    # one flat array of doubles per signal, a tick's values appended at its end: the pass's
    # arrays are then views of them, where converting lists of tuples cost 7 ms a pass
    q_log, v_log, u_log, a_log = array("d"), array("d"), array("d"), array("d")
    limits.reset_counts()
    supervisor.start_pass()
    read, write, cycle = axes.cyclic()
    tick, clamp, wait = law.tick, limits.clamp, clock.wait
    check_feedback = supervisor.check_feedback
    kick = max(1, int(0.05 / reference.sample_time))
    velocity_mode = axes.command_mode is CommandMode.VELOCITY
    sample_every = on_sample.every if on_sample is not None else 0
    k = 0
    clock.start()
    try:
        for k in range(n_samples):
            wait()
            state = read()
            q, v = state.q, state.qdot
            e = [a - b for a, b in zip(q_d[k], q)]
            edot = [a - b for a, b in zip(qdot_d[k], v)]
            check_feedback(state, e)
            u = tick(k, e, edot)
            if velocity_mode:
                u = [a + b for a, b in zip(u, qdot_d[k])]
            applied = clamp(u)
            write(applied)
            cycle()
            q_log.extend(q)
            v_log.extend(v)
            u_log.extend(u)
            a_log.extend(applied)
            if keepalive is not None and k % kick == 0:
                keepalive()
            if sample_every and on_sample is not None and k % sample_every == 0:
                on_sample(k, state.t, q, v, e, applied)
    except (PassAborted, AxisError) as exc:
        signals = _signals(reference, law, limits, q_log, v_log, u_log, a_log, k, velocity_mode)  # 0..k-1 done
        raise PassInterrupted(str(exc), signals) from exc
    return _signals(reference, law, limits, q_log, v_log, u_log, a_log, n_samples, velocity_mode)


def _rows(log: array, done: int, n: int) -> np.ndarray:
    """The first ``done`` logged rows as a (done, n) array: a view of the log, no copy."""
    return np.frombuffer(log, dtype=float, count=done * n).reshape(done, n)


def _signals(reference: Reference, law: LearningLaw, limits: ActuatorLimits, q_log: array, v_log: array,
             u_log: array, a_log: array, done: int, velocity_mode: bool) -> PassSignals:
    n = reference.n_axes
    q_arr, v_arr = _rows(q_log, done, n), _rows(v_log, done, n)
    return PassSignals(
        q=q_arr,
        qdot=v_arr,
        q_d=reference.q[:done],
        e=reference.q[:done] - q_arr,
        edot=reference.qdot[:done] - v_arr,
        command=_rows(u_log, done, n),
        applied=_rows(a_log, done, n),
        feedforward=law.feedforward[:done],
        saturated=tuple(limits.saturated),
        reference_feedforward=reference.qdot[:done] if velocity_mode else None,
    )
