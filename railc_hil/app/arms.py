"""The installed arm models (entry points ``railc_hil.models``, railc_hil/model/arm_spec.py) and
the config's ``[model]`` section derived from them: one table per model, its ``kind`` the
model's name, its keys the fields of the model's parameter dataclass (defaults and bounds
included) and ``[model.friction]`` with the model's default friction."""

from __future__ import annotations

import dataclasses
import functools
import operator
import re
import typing
from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field, create_model, model_validator
from pydantic import Strict as PydanticStrict

from railc_hil.app.config_types import FrictionSection, NonNegative, Positive, Strict
from railc_hil.hal.registry import named_specs
from railc_hil.model.arm_spec import ArmSpec
from railc_hil.model.manipulator import Manipulator

GROUP = "railc_hil.models"
DEFAULT = "deicing-arm"  # the [model] kind of a config that names none: the paper's robot
ARM_SECTION_KEYS = {"kind", "friction", "mass_uncertainty"}  # [model] keys that are not the arm's parameters


def arm_specs() -> dict[str, ArmSpec]:
    return named_specs(GROUP, ArmSpec)


class ArmSection(Strict):
    """The base of each model's [model] table: its kind, its friction and how far the real arm's
    masses may be from the model's. The gain checks (`gain-bound`, `run`, `daemon`) hold the
    sampled loop stable with every mass independently scaled within ``mass_uncertainty`` = [lo,
    hi] (docs/gain-bound.md)."""

    spec: ClassVar[ArmSpec]
    kind: str
    friction: FrictionSection
    mass_uncertainty: Annotated[tuple[Positive, Positive], PydanticStrict(False)] = (0.7, 1.4)  # a TOML array

    @model_validator(mode="after")
    def _box_holds_the_model(self) -> ArmSection:
        lo, hi = self.mass_uncertainty
        if not lo <= 1.0 <= hi:
            raise ValueError(f"mass_uncertainty: [lo, hi] must hold the model's own masses (lo <= 1 <= hi), "
                             f"got [{lo:g}, {hi:g}]")
        return self

    def parameters(self) -> dict[str, float]:
        """The arm's parameters, by the parameter dataclass's field names."""
        return self.model_dump(exclude=ARM_SECTION_KEYS)

    def arm(self) -> Manipulator:
        """The dynamics of this arm."""
        return self.spec.arm(self.parameters())


def _section(spec: ArmSpec) -> type[ArmSection]:
    title = "".join(part.title() for part in re.split(r"[^A-Za-z0-9]", spec.name))  # DeicingArm
    hints = typing.get_type_hints(spec.parameters, include_extras=True)
    parameters: dict[str, Any] = {f.name: (Annotated[hints[f.name], Field(allow_inf_nan=False)], f.default)
                                  for f in dataclasses.fields(spec.parameters)}
    friction = create_model(f"{title}Friction", __base__=FrictionSection, __module__=__name__,
                            viscous=(list[NonNegative], list(spec.friction.viscous)),
                            coulomb=(list[NonNegative], list(spec.friction.coulomb)))
    section = create_model(f"{title}Section", __base__=ArmSection, __module__=__name__,
                           __doc__=f"[model] kind = {spec.name!r}: railc_hil.models entry {spec.name!r}",
                           kind=(Literal[spec.name], spec.name), friction=(friction, friction()), **parameters)
    section.spec = spec
    globals().update({friction.__name__: friction, section.__name__: section})  # so that they pickle (sweep)
    return section


SECTIONS = {name: _section(spec) for name, spec in arm_specs().items()}
# [model]: the nominal arm the controller uses (the gain bound, the reset's gravity compensation,
# model-based learning). A real robot has only this; the emulator's [plant] defaults to it.
ModelSection = Annotated[functools.reduce(operator.or_, SECTIONS.values()), Field(discriminator="kind")] \
    if len(SECTIONS) > 1 else next(iter(SECTIONS.values()))
