"""Faults the serial plant emulator injects, from sample ``sample`` of pass ``iteration`` on,
until that pass ends.

On the reply to a request for ``axis`` (``count`` replies in a row, matching ``function``):
  bad-crc    the request is executed, the reply's CRC is corrupted
  no-reply   the request is executed, the reply is lost
  exception  the request is not executed, the reply is exception ``code``
  garbage    ``bytes`` random bytes precede the reply on the line (back to back with it)
On the drive, once:
  drive-fault  the drive trips with fault ``code`` (power off, fault bit set)
  vanish       the line of ``axis`` disappears (the pseudo-terminal is closed); its drives,
               losing their master, power off
"""

from __future__ import annotations

from collections import Counter
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

ON_REPLY = ("bad-crc", "no-reply", "exception", "garbage")


class Fault(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["bad-crc", "no-reply", "exception", "garbage", "drive-fault", "vanish"]
    iteration: int = Field(0, ge=0)
    sample: int = Field(0, ge=0)
    axis: int = Field(0, ge=0)
    count: int = Field(1, ge=1)  # replies affected (reply faults)
    function: Literal["read", "write", "any"] = "any"
    code: int = Field(4, ge=1, le=0xFFFF)  # exception code (exception) or fault code (drive-fault)
    bytes: int = Field(8, ge=1, le=256)  # garbage length


READS, WRITES = {3}, {6, 16}


class FaultPlan:
    """The configured faults and what has been injected so far."""

    def __init__(self, faults: list[Fault]) -> None:
        self.left = [f.count if f.kind in ON_REPLY else 1 for f in faults]
        self.faults = faults
        self.injected: Counter[str] = Counter()

    def _due(self, f: Fault, iteration: int, sample: int) -> bool:
        return iteration == f.iteration and sample >= f.sample

    def on_reply(self, iteration: int, sample: int, axis: int, function: int) -> Fault | None:
        """The reply fault that takes this reply, if any (used up one reply at a time)."""
        for k, f in enumerate(self.faults):
            if (f.kind in ON_REPLY and self.left[k] and f.axis == axis and self._due(f, iteration, sample)
                    and (f.function == "any" or function in (READS if f.function == "read" else WRITES))):
                self.left[k] -= 1
                self.injected[f.kind] += 1
                if f.kind == "garbage":
                    self.injected["garbage_bytes"] += f.bytes
                return f
        return None

    def end_pass(self, iteration: int) -> None:
        """Pass ``iteration`` has ended: what is left of its faults is dropped."""
        for k, f in enumerate(self.faults):
            if f.iteration == iteration:
                self.left[k] = 0

    def on_drive(self, iteration: int, sample: int) -> list[Fault]:
        """Drive faults and vanishing lines due now (each happens once)."""
        due = []
        for k, f in enumerate(self.faults):
            if f.kind not in ON_REPLY and self.left[k] and self._due(f, iteration, sample):
                self.left[k] = 0
                self.injected[f.kind] += 1
                due.append(f)
        return due
