"""The robot description every backend is created from, as ros2_control's HardwareInfo: the joints
(name, kind, hence units) in order, the loop's period, the command limits, whether the loop runs
free against the wall clock, and the backend's own options (each backend validates them). An
emulator gets an ``EmulatorInfo``: that description, the plant it simulates and its own
settings, which no driver sees.

Nothing else in the project fixes the number of joints or their names: they come from the
config's ``[[joints]]``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Generic, Literal, TypeVar

import annotated_types as at

JointKind = Literal["revolute", "prismatic"]
_UNITS: dict[str, tuple[str, str, str]] = {"revolute": ("rad", "rad/s", "N·m"), "prismatic": ("m", "m/s", "N")}


@dataclass(frozen=True)
class Joint:
    """One joint; validated by pydantic as a ``[[joints]]`` entry (unknown keys refused)."""

    __pydantic_config__ = {"extra": "forbid"}

    name: Annotated[str, at.MinLen(1), at.MaxLen(32)]
    kind: JointKind = "revolute"

    @property
    def position_unit(self) -> str:
        return _UNITS[self.kind][0]

    @property
    def velocity_unit(self) -> str:
        return _UNITS[self.kind][1]

    @property
    def effort_unit(self) -> str:
        return _UNITS[self.kind][2]


class Jointed:
    """What a description of the joints answers from its ``joints`` (a tuple of Joint, in axis
    order): the robot description here, the run descriptor (railc_hil/data/descriptor.py)."""

    joints: tuple[Joint, ...]  # each dataclass that is one declares it as its field

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)


@dataclass(frozen=True)
class HardwareInfo(Jointed):
    """What a backend (entry point ``railc_hil.backends``) is created from."""

    joints: tuple[Joint, ...]
    sample_time: float  # s, the loop period
    command_limits: tuple[float, ...]  # |u_j| max in the command mode's SI unit
    free_running: bool  # True: a real-time clock paces the loop; False: the loop steps lockstep emulators
    options: Mapping[str, object] = field(default_factory=dict)  # [backend.options], the backend validates them


Plant = TypeVar("Plant")


@dataclass(frozen=True)
class EmulatorInfo(Generic[Plant]):
    """What a plant emulator (entry point ``railc_hil.emulators``) is given: the description of the
    backend whose wire it serves (its options are the wire's facts both sides share), the plant
    to simulate (railc_hil.model.PlantSpec: hal does not import the model) and its own
    ``[emulator]`` table, which it validates."""

    hardware: HardwareInfo
    plant: Plant
    settings: Mapping[str, object] = field(default_factory=dict)
