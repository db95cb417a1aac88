"""The one place a run descriptor (railc_hil/data/descriptor.py) is made: from the config, the
reference the run follows, its law as it starts and the command mode of the backend it drives,
when the run is created (`run`, the daemon, each scenario of a sweep)."""

from __future__ import annotations

from railc_hil.app.config import Config
from railc_hil.control.laws import LearningLaw
from railc_hil.control.trajectory import Reference
from railc_hil.data.descriptor import LawInfo, ModelInfo, ReferenceInfo, RunDescriptor, reference_digest
from railc_hil.hal.axes import CommandMode


def describe_run(config: Config, reference: Reference, law: LearningLaw, command_mode: CommandMode) -> RunDescriptor:
    lc, model = config.learning, config.model
    friction = model.friction.model_dump(exclude={"enabled"}) if model.friction.enabled else None
    return RunDescriptor(
        joints=tuple(config.joints),
        command_mode=command_mode.value,
        sample_time=reference.sample_time,
        n_samples=reference.n_samples,
        backend=config.backend.name,
        law=LawInfo(law.name, lc.settings().model_dump(mode="json"), lc.initial, law.learning_gain),
        model=ModelInfo(model.kind, model.parameters(), friction),
        reference=ReferenceInfo(config.reference.kind, reference_digest(reference.q, reference.qdot, reference.qddot)),
    )
