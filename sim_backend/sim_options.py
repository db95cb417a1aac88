"""The sim backend's [emulator] settings: faults to inject. Kept apart from plant.py, which mypyc
compiles (railc_hil/compiled.py) and which pydantic's models would keep from compiling."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class Fault(BaseModel):
    """A fault the emulator injects from sample ``sample`` of pass ``iteration`` on.

    nan-feedback: axis reads NaN; stale-feedback: samples are marked not fresh; drive-fault:
    the axis reports a drive fault; push: an external force ``value`` (N·m / N) acts on the axis.
    """

    model_config = ConfigDict(extra="forbid")
    kind: Literal["nan-feedback", "stale-feedback", "drive-fault", "push"]
    iteration: int = Field(ge=0)
    sample: int = Field(ge=0)
    axis: int = Field(ge=0, default=0)
    value: float = 0.0


class SimSettings(BaseModel):
    """``[emulator]`` of the in-process plant: the faults it injects."""

    model_config = ConfigDict(extra="forbid")
    faults: list[Fault] = []
