"""Sizes and growth a config asks for, checked before anything is allocated or run.

A pass holds its reference, profile, and recorded signals as (N, n) arrays plus per-tick Python
rows, N = duration / sample_time. A sample time typed as 1e-9 instead of 1e-3 asks for tens of
GiB; numpy then fails (or the machine swaps) deep inside start-up. So every array the run will
make is sized from the config first and refused above ``MEMORY_BUDGET``, with the field named.

Measured cost (bench/bench_fuzz.py prints it): about 400 B of Python heap per sample and axis
at the peak of a pass (tracemalloc) and about 1.4 KiB of resident memory; ``BYTES_PER_SAMPLE_AXIS``
rounds that up, so the budget of 2 GiB allows about 350 000 samples of a three-axis arm per
pass: almost six minutes at 1 kHz, where a de-icing pass takes seconds.

A gain schedule multiplies the gains every pass; an uncapped growing one overflows to inf
(and Python's float power raises OverflowError), a shrinking affine one turns the gains
negative (positive feedback). Both are refused for the passes the config plans.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from railc_hil.control.noilc import working_bytes

if TYPE_CHECKING:  # the config module calls in here from its validator
    from railc_hil.app.config import Config

MEMORY_BUDGET = 2 * 2**30  # bytes a pass may need
BYTES_PER_SAMPLE_AXIS = 2048
GAIN_CEILING = 1e150  # no physical gain is near it, and gain x any error the supervisor allows stays finite
EXACT_PASSES = 10**6  # schedules are followed pass by pass up to this count, beyond it by their trend


def max_samples(n_axes: int, law_bytes: int = 0) -> int:
    """The most samples per pass the memory budget allows for ``n_axes`` axes and a law that
    holds ``law_bytes`` a sample of its own (noilc's solution)."""
    return MEMORY_BUDGET // (max(n_axes, 1) * BYTES_PER_SAMPLE_AXIS + law_bytes)


def law_bytes(config: Config) -> int:
    """Bytes a sample the configured law holds beyond the loop's own: noilc's linearisation and
    Riccati solution, whose state is (q, qdot) in torque mode and (q, qdot, drive reference)
    behind velocity-mode drives."""
    if config.learning.law != "noilc":
        return 0
    n = config.n_joints
    return working_bytes((2 if config.learning.command_mode == "torque" else 3) * n, n)


def size_problem(field: str, what: str, n_samples: float, n_axes: int, law: int = 0) -> str | None:
    """A line naming ``field`` if ``n_samples`` samples of ``n_axes`` axes (and a law holding
    ``law`` bytes a sample) exceed the budget."""
    if n_samples <= max_samples(n_axes, law):
        return None
    need = n_samples * (n_axes * BYTES_PER_SAMPLE_AXIS + law)
    with_law = f", noilc's solution included ({law} B a sample)" if law else ""
    return (f"{field}: {what} makes {n_samples:.3g} samples per pass x {n_axes} axes, about {_bytes(need)}{with_law}, "
            f"above the memory budget of {_bytes(MEMORY_BUDGET)} ({max_samples(n_axes, law)} samples, "
            "railc_hil/app/limits_check.py)")


def _bytes(n: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def config_problems(config: Config, n_axes: int) -> list[str]:
    """Every size or growth problem of a config, one line each; [] if none."""
    ts, tf = config.timing.sample_time, config.timing.duration
    problems = [size_problem("timing.sample_time", f"timing.duration {tf:g} s / timing.sample_time {ts:g} s",
                             tf / ts, n_axes, law_bytes(config))]
    problems.append(size_problem("reset.settle_time", f"reset.settle_time {config.reset.settle_time:g} s",
                                 config.reset.settle_time / ts, n_axes))
    # a reset move's length depends on where the arm is: refused when it is known (railc_hil/runtime/reset.py)
    problems += schedule_problems(config)
    return [p for p in problems if p is not None]


def planned_passes(config: Config) -> float:
    """Passes a run of this config may make: run.iterations, or the daemon's service.passes
    (0: until stopped, so without end)."""
    if config.service.passes == 0:
        return math.inf
    return float(max(config.run.iterations, config.service.passes))


def schedule_problems(config: Config) -> list[str]:
    """Gains that turn negative or overflow within the planned passes (caps bound the growth)."""
    s, passes = config.schedule, planned_passes(config)
    if not config.learning.spec.scheduled:  # a law that keeps its gains
        return []
    if s.kind == "constant":
        field, growing, factor_at = "schedule.beta", s.beta > 1, lambda i: np.full_like(i, s.beta)
    elif s.kind == "affine":
        field, growing, factor_at = "schedule.slope", s.slope > 0 or (s.slope == 0 and s.beta > 1), \
            lambda i: s.beta + s.slope * i
        if s.slope < 0:
            first = math.ceil(-s.beta / s.slope)  # first pass whose factor beta + slope * i is <= 0
            if first < passes - 1:
                return [f"schedule.slope: the factor beta + slope * i is {s.beta + s.slope * first:g} at pass {first},"
                        f" within the {_count(passes)} planned passes: the gains would reach zero or turn negative"]
    else:
        field, growing = "schedule.ratio", s.ratio > 1 or (s.ratio == 1 and s.beta > 1)
        log_beta, log_ratio = math.log(s.beta), math.log(s.ratio)
        factor_at = None

    uncapped = [g for g, cap in ((config.gains.kp, s.kp_max), (config.gains.kd, s.kd_max)) if cap is None]
    start = max((max(g, default=0.0) for g in uncapped), default=0.0)
    if start == 0 or not growing:
        return []
    if passes > EXACT_PASSES:
        return [f"{field}: gains grow every pass without a cap (schedule.kp_max / schedule.kd_max) and the daemon "
                f"runs {_count(passes)} passes: they would overflow, set the caps"]
    i = np.arange(int(passes) - 1, dtype=float)
    if factor_at is None:
        log_gain = (i + 1) * log_beta + i * (i + 1) / 2 * log_ratio  # log prod_{j<=i} beta ratio^j
    else:
        log_gain = np.cumsum(np.log(factor_at(i)))
    top = math.log(GAIN_CEILING / start)
    over = np.flatnonzero(log_gain > top)
    if over.size:
        return [f"{field}: uncapped gains pass {GAIN_CEILING:g} at pass {int(over[0]) + 1} of the "
                f"{_count(passes)} planned: they would overflow, set schedule.kp_max / schedule.kd_max"]
    return []


def _count(passes: float) -> str:
    return "unlimited" if math.isinf(passes) else f"{int(passes)}"
