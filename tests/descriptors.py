"""Run descriptors for tests that record runs in a store without the run sequence that makes
them (railc_hil/app/run_descriptor.py): q1, q2, d3 for three joints, j1..jn otherwise."""

from __future__ import annotations

from railc_hil.data.descriptor import LawInfo, ModelInfo, ReferenceInfo, RunDescriptor
from railc_hil.data.store import RunInfo
from railc_hil.hal.description import Joint

DEICING = (Joint("q1"), Joint("q2"), Joint("d3", "prismatic"))


def descriptor(law: str = "railc", backend: str = "sim", n_axes: int = 3, sample_time: float = 1e-3,
               n_samples: int = 10, command_mode: str | None = "torque") -> RunDescriptor:
    joints = DEICING if n_axes == 3 else tuple(Joint(f"j{j + 1}") for j in range(n_axes))
    return RunDescriptor(joints, command_mode, sample_time, n_samples, backend, LawInfo(law, {"alpha": 0.8}),
                         ModelInfo("deicing-arm", {"m1": 3.0}), ReferenceInfo("sinusoid", "0" * 64))


def run_info(run_id: int, described: RunDescriptor) -> RunInfo:
    """A running run as the store would give it back, for hooks that need one without a store."""
    return RunInfo(run_id, "2026-01-01T00:00:00+00:00", described.law.name, described.backend, described.n_joints,
                   described.sample_time, described.n_samples, 0, "running", None, None, described)
