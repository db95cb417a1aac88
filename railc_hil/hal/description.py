"""The robot description every backend is created from, as ros2_control's HardwareInfo: the joints
(name, kind, hence units) in order, the loop's period, the command limits, whether the loop runs
free against the wall clock, and the backend's own options (each backend validates them).

Nothing else in the project fixes the number of joints or their names: they come from the
config's ``[[joints]]``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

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


@dataclass(frozen=True)
class HardwareInfo:
    """What a backend factory (entry point ``railc_hil.backends``) or an emulator server
    (``railc_hil.emulators``) is given."""

    joints: tuple[Joint, ...]
    sample_time: float  # s, the loop period
    command_limits: tuple[float, ...]  # |u_j| max in the command mode's SI unit
    free_running: bool  # True: a real-time clock paces the loop; False: the loop steps lockstep emulators
    options: Mapping[str, Any] = field(default_factory=dict)  # [backend.options], the backend validates them
    # For emulators only: the plant to simulate (railc_hil.model.PlantSpec). hal does not import
    # the model, and a real driver never looks at it.
    plant: Any = None

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)
