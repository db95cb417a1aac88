"""Per-pass summary metrics, the numbers of the per-iteration table and of Table I."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from railc_hil.data.signals import PassSignals
from railc_hil.data.states import PassStatus


@dataclass(frozen=True)
class IterationSummary:
    iteration: int
    law: str
    status: PassStatus
    max_abs_error: list[float]  # per axis, rad / m
    rms_error: list[float]
    peak_torque: list[float]  # peak |applied command| per axis, N·m / N
    saturated_samples: list[int]
    kp: list[float]  # gains the pass ran with
    kd: list[float]
    reason: str | None = None  # why an aborted pass was aborted
    timing: dict | None = None  # loop timing statistics of the pass (railc_hil.runtime.loop.TimingStats)
    reset_error: list[float] | None = None  # |q - q_d(0)| per axis when the pass started
    guard: str | None = None  # what the divergence guard did after this pass, if anything
    bus: dict[str, int] | None = None  # the backend's bus counters over this pass (AxisGroup.bus_counters)

    def to_json(self) -> dict:
        return asdict(self)


def summarize(
    signals: PassSignals, iteration: int, law: str, kp: tuple[float, ...], kd: tuple[float, ...]
) -> IterationSummary:
    e = signals.e
    return IterationSummary(
        iteration=iteration,
        law=law,
        status=PassStatus.COMPLETED,
        max_abs_error=np.max(np.abs(e), axis=0).tolist(),
        rms_error=np.sqrt(np.mean(e * e, axis=0)).tolist(),
        peak_torque=np.max(np.abs(signals.applied), axis=0).tolist(),
        saturated_samples=list(signals.saturated),
        kp=list(kp),
        kd=list(kd),
    )
