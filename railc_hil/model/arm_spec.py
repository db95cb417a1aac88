"""What an arm model registers under the entry-point group ``railc_hil.models``, by its
``[model] kind``: its parameter dataclass (fields with defaults and bounds, SI units), its joints
(default names and kinds, in order), its default friction and how the dynamics are made from
the parameters. The config's ``[model]`` section is derived from this (railc_hil/app/arms.py), so
a new arm is one module with its dynamics and its ``ArmSpec``, and one entry point."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator

P = TypeVar("P")


@dataclass(frozen=True)
class ArmSpec(Generic[P]):
    name: str  # the [model] kind, and the entry point's name
    parameters: type[P]  # a frozen dataclass: every field has a default, bounds in its annotation
    joints: tuple[tuple[str, str], ...]  # (default name, kind: "revolute" or "prismatic") per joint
    friction: ViscousCoulombFriction  # the default of [model.friction]
    build: Callable[[P], Manipulator]  # the dynamics of an arm with these parameters

    @property
    def joint_kinds(self) -> tuple[str, ...]:
        return tuple(kind for _, kind in self.joints)

    def arm(self, parameters: dict[str, Any]) -> Manipulator:
        """The dynamics for ``parameters`` (field name -> value; missing ones take their defaults)."""
        return self.build(self.parameters(**parameters))
