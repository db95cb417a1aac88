"""The installed learning laws (entry points ``railc_hil.laws``, railc_hil/control/law_spec.py)
and the config's ``[learning]`` section derived from them: the keys every law shares (which law,
H^0, the command mode the model models, the servo model, the guard), then each law's own
settings, as keys of [learning] or as its table [learning.<table>]. Laws that declare a key of
one name must declare it alike (one ``learning.alpha`` for RAILC and its variants)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, PositiveInt, create_model, field_validator

from railc_hil.app.config_types import NonNegative, Positive, Strict, per_joint_paths
from railc_hil.control.law_spec import LawSpec
from railc_hil.hal.registry import named_specs

GROUP = "railc_hil.laws"


def law_specs() -> dict[str, LawSpec]:
    return named_specs(GROUP, LawSpec)


def law_spec(name: str) -> LawSpec:
    """The installed law ``name`` (a validated config names one)."""
    return law_specs()[name]


class GuardSection(Strict):
    """The divergence guard (railc_hil/control/guard.py): on by default, so a robot left running
    cannot learn its way to its limits."""

    enabled: bool = True
    grow_passes: PositiveInt = 3  # passes of one joint's growth beyond the threshold before rolling back
    # a pass of growth counts when the joint's RMS error is above this factor times its RMS where
    # the growth began (a converged law wanders by tens of percent at its floor: not divergence)
    growth_threshold: Annotated[float, Field(ge=1, allow_inf_nan=False)] = 1.5
    shrink: Annotated[float, Field(gt=0, lt=1)] = 0.5  # alpha factor at each roll-back
    recover_aborts: bool = True  # a following-error / limit / non-finite trip rolls back and goes on


class ServoSection(Strict):
    """The position-mode drives behind a velocity command, as the model-based parts assume them
    (command_mode = "velocity"): PD tuned to ``bandwidth`` (rad/s) and ``damping`` on each
    joint's own inertia at q = 0, run every ``period`` s (docs/dmc2610.md)."""

    bandwidth: Positive = 100.0
    damping: NonNegative = 0.7
    period: Positive = 1e-3


class LearningBase(Strict):
    """The defaults are what lasts on a robot left running (docs/learning.md, "Lasting by default"):
    norm-optimal ILC from the model's inverse dynamics with the divergence guard on. The paper's
    RAILC (configs/sim.toml says so explicitly) drifts after about 20 passes."""

    law: str = "noilc"  # an installed law (railc_hil.laws)
    # H^0: zero (the paper), or the controller's model's inverse dynamics along the reference
    initial: Literal["zero", "inverse-dynamics"] = "inverse-dynamics"
    # the loop the model-based parts (a law that needs the model, initial = "inverse-dynamics")
    # model; the backend's must match
    command_mode: Literal["torque", "velocity"] = "torque"
    # the model those parts use: [model] as written, or re-fitted to the passes between passes (its
    # masses and friction, railc_hil/app/refit.py, docs/identification.md; torque mode only)
    model: Literal["nominal", "identified"] = "nominal"
    servo: ServoSection = ServoSection()
    guard: GuardSection = GuardSection()

    @field_validator("law")
    @classmethod
    def _installed(cls, name: str) -> str:
        if name not in law_specs():
            raise ValueError(f"no law {name!r}; installed: {', '.join(law_specs())}")
        return name

    @property
    def spec(self) -> LawSpec:
        return law_spec(self.law)

    @property
    def needs_model(self) -> bool:
        """Whether the controller's model of the loop is used: by the law, or for H^0."""
        return self.spec.needs_model or self.initial == "inverse-dynamics"

    def settings(self) -> Any:
        """The configured law's own settings, as its settings model."""
        spec = self.spec
        values = getattr(self, spec.table) if spec.table else self
        return spec.settings.model_validate(values.model_dump(include=set(spec.settings.model_fields)))


def _law_fields() -> dict[str, Any]:
    """Each law's settings as fields of [learning]; a key two laws declare differently is a bug
    of the one installed second, named here."""
    fields: dict[str, Any] = {}
    owner: dict[str, str] = {}
    for spec in law_specs().values():
        own = {spec.table: (spec.settings, spec.settings())} if spec.table else \
            {name: (info.annotation, info) for name, info in spec.settings.model_fields.items()}
        for key, field in own.items():
            if key in LearningBase.model_fields:
                raise RuntimeError(f"{GROUP}: law {spec.name!r} declares learning.{key}, a key every law shares")
            if key in fields and repr(fields[key]) != repr(field):
                raise RuntimeError(f"{GROUP}: laws {owner[key]!r} and {spec.name!r} declare learning.{key} differently")
            fields[key], owner[key] = field, spec.name
    return fields


LearningSection = create_model("LearningSection", __base__=LearningBase, __module__=__name__,
                               __doc__=LearningBase.__doc__, **_law_fields())
PER_JOINT_PATHS = [("learning", *path) for path in per_joint_paths(LearningSection)]
