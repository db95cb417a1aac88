"""What a learning law registers under the entry-point group ``railc_hil.laws``, by the name
``learning.law`` takes: its settings (a pydantic model of its keys in ``[learning]``, or of a
table ``[learning.<table>]`` of its own), what it needs (the controller's model of the sampled
loop; the gain schedule) and how it is built from a ``LawContext``.

The config's ``[learning]`` section is the union of the installed laws' settings
(railc_hil/app/laws.py), so a new law is one module with its class and its ``LawSpec`` (a
settings model beside it), and one entry point; nothing else names it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from railc_hil.control.laws import LearningLaw
from railc_hil.control.noilc import SampledLoop, SolutionCache
from railc_hil.control.schedule import Gains, GainSchedule
from railc_hil.control.trajectory import Reference

S = TypeVar("S", bound=BaseModel)


class PerJoint:
    """Marks a settings field as one value per joint (checked against [[joints]], and a single
    number stands for every joint): ``Annotated[list[float], PER_JOINT]``."""


PER_JOINT = PerJoint()
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Settings(BaseModel):
    """The base of every law's settings: unknown keys refused, frozen, like the config. Their
    validators are built when first used (the config's [learning] holds their fields, not them)."""

    model_config = ConfigDict(extra="forbid", frozen=True, defer_build=True)


@dataclass(frozen=True)
class LawContext(Generic[S]):
    """Everything a law may be built from. ``model_loop`` and ``cache`` are there for a law that
    ``needs_model`` (None otherwise): the controller's model of the sampled loop, in the
    configured command mode, and where solved gains are kept across restarts (the store)."""

    settings: S
    n_samples: int
    sample_time: float
    kp: Gains
    kd: Gains
    schedule: GainSchedule
    n_joints: int
    reference: Reference | None = None
    model_loop: Callable[[], SampledLoop] | None = None
    cache: SolutionCache | None = None


@dataclass(frozen=True)
class LawSpec(Generic[S]):
    name: str  # learning.law, the entry point's name and the name the store keeps
    settings: type[S]  # its keys: fields of [learning] itself, or of [learning.<table>]
    build: Callable[[LawContext[S]], LearningLaw]  # a ValueError is a config error under its settings
    table: str | None = None  # its settings are the table [learning.<table>]
    needs_model: bool = False  # built on the controller's model (learning.command_mode must be the backend's)
    scheduled: bool = True  # its gains follow [schedule] from pass to pass

    @property
    def settings_path(self) -> str:
        """Where its settings are in the config, for messages: ``learning`` or ``learning.<table>``."""
        return "learning" if self.table is None else f"learning.{self.table}"
