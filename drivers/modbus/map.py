"""The Modbus register map as data (configs/dcs303-modbus.toml), validated by pydantic.

The map, not the code, says which slave on which line is which axis, where each value lives,
how wide it is, which word comes first and what a count is worth in SI units, so a different
firmware needs a new file. It describes drives only (a plant emulator's pass index and ideal
reset are its own side channel's). Everything the cyclic exchange relies on is checked here once:
registers do not overlap, the per-cycle read and write are each one contiguous block (one FC03,
one FC16), and (line, slave) pairs are unique.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from railc_hil.hal.registry import problems

Bit = Annotated[int, Field(ge=0, le=15)]
Scale = Annotated[float, Field(gt=0, allow_inf_nan=False)]
MAX_READ = 125  # registers per FC03 (Modbus application protocol 6.3)
MAX_WRITE = 123  # registers per FC16 (6.12)


class MapError(ValueError):
    """A register map that cannot be used; one ``<file>: <toml.path>: <message>`` per problem."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Register(Strict):
    address: Annotated[int, Field(ge=0, le=0xFFFF)]
    type: Literal["uint16", "int16", "int32"] = "uint16"

    @property
    def size(self) -> int:
        return 2 if self.type == "int32" else 1

    @property
    def end(self) -> int:
        return self.address + self.size


class Line(Strict):
    baudrate: Annotated[int, Field(ge=1200, le=4_000_000)]
    parity: Literal["N", "E", "O"]
    stopbits: Literal[1, 2]

    @property
    def bits_per_char(self) -> int:
        """Start bit, 8 data bits, the parity bit if any, stop bits."""
        return 1 + 8 + (self.parity != "N") + self.stopbits


class Axis(Strict):
    name: str
    line: Annotated[int, Field(ge=0)]
    slave: Annotated[int, Field(ge=1, le=247)]  # 0 is broadcast, 248-255 reserved
    position_scale: Scale  # rad or m per count
    velocity_scale: Scale  # rad/s or m/s per count
    command_scale: Scale  # N·m / N (torque) or rad/s / m/s (velocity) per count


def _numeric(name: str, reg: Register) -> None:
    if reg.type == "uint16":
        raise ValueError(f"{name}.type: a signed value needs type int16 or int32, not uint16")


def _word(name: str, reg: Register, what: str = "a bit field or code") -> None:
    if reg.type != "uint16":
        raise ValueError(f"{name}.type: {what} is one uint16 register, not {reg.type}")


def _block(names: list[str], regs: list[Register], what: str, limit: int) -> tuple[int, int]:
    """(start, count) of registers that must form one gap-free block."""
    order = sorted(zip(regs, names), key=lambda rn: rn[0].address)
    for (a, na), (b, nb) in zip(order, order[1:]):
        if a.end != b.address:
            raise ValueError(f"{nb}: {what} must be one contiguous block (one request); {na} ends at {a.end}, "
                             f"{nb} starts at {b.address}")
    start, count = order[0][0].address, order[-1][0].end - order[0][0].address
    if count > limit:
        raise ValueError(f"{what}: {count} registers, more than one request carries ({limit})")
    return start, count


class Registers(Strict):
    word_order: Literal["high-first", "low-first"]
    status: Register
    position: Register
    velocity: Register
    fault_code: Register
    command: Register
    control: Register
    command_timeout: Register  # ms, 0 = off: the drive's communication watchdog, written at open

    @model_validator(mode="after")
    def _layout(self) -> Registers:
        for name in ("position", "velocity", "command"):
            _numeric(name, getattr(self, name))
        for name in ("status", "fault_code", "control"):
            _word(name, getattr(self, name))
        _word("command_timeout", self.command_timeout, "a timeout in ms")
        _block(["command", "control"], [self.command, self.control], "command and control", MAX_WRITE)
        return self

    @property
    def read_block(self) -> tuple[int, int]:
        """(start, count) of the per-cycle FC03: status, position, velocity and whatever lies
        between them (the map's layout decides the frame size, and the line arithmetic uses it)."""
        regs = (self.status, self.position, self.velocity)
        start = min(r.address for r in regs)
        return start, max(r.end for r in regs) - start

    @property
    def write_block(self) -> tuple[int, int]:
        """(start, count) of the per-cycle FC16: command and control, adjacent (checked above)."""
        start = min(self.command.address, self.control.address)
        return start, self.command.size + self.control.size


class StatusBits(Strict):
    ready: Bit
    enabled: Bit
    fault: Bit


class ControlBits(Strict):
    enable: Bit
    fault_reset: Bit
    toggle: Bit


class Watchdog(Strict):
    fault_code: Annotated[int, Field(ge=1, le=0xFFFF)]  # latched when the command timeout expires


class RegisterMap(Strict):
    command_mode: Literal["torque", "velocity"]
    line: Line
    axes: list[Axis] = Field(alias="axis", min_length=1)
    registers: Registers
    status_bits: StatusBits
    control_bits: ControlBits
    fault_codes: dict[Annotated[int, Field(ge=1, le=0xFFFF)], str] = {}
    watchdog: Watchdog

    @model_validator(mode="after")
    def _consistent(self) -> RegisterMap:
        problems = []
        seen: dict[tuple[int, int], str] = {}
        for ax in self.axes:
            if (ax.line, ax.slave) in seen:
                problems.append(f"axis: {ax.name} and {seen[ax.line, ax.slave]} are both slave {ax.slave} "
                                f"on line {ax.line}")
            seen[ax.line, ax.slave] = ax.name
        if (used := sorted({ax.line for ax in self.axes})) != list(range(len(used))):
            problems.append(f"axis: lines must be numbered 0, 1, ... without holes, got {used}")
        start, count = self.registers.read_block
        if count > MAX_READ:
            problems.append(f"registers: status..velocity spans {count} registers from {start}, more than "
                            f"one FC03 reads ({MAX_READ})")
        regs = self._all_registers()
        covered = {a for r in regs.values() for a in range(r.address, r.end)}
        if holes := [a for a in range(start, start + count) if a not in covered]:
            problems.append(f"registers: the per-cycle FC03 reads {start}..{start + count - 1}, but {holes} are not "
                            "in the map (a drive may refuse them): put status, position and velocity together")
        problems += _overlaps(regs)
        if self.watchdog.fault_code not in self.fault_codes:
            problems.append(f"watchdog.fault_code: {self.watchdog.fault_code} is not one of fault_codes "
                            f"{sorted(self.fault_codes)}")
        for bits, name in ((self.status_bits, "status_bits"), (self.control_bits, "control_bits")):
            values = list(bits.model_dump().values())
            if len(set(values)) != len(values):
                problems.append(f"{name}: two flags share a bit: {bits.model_dump()}")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _all_registers(self) -> dict[str, Register]:
        return {f"registers.{k}": v for k, v in self.registers if isinstance(v, Register)}

    @property
    def n_lines(self) -> int:
        return max(ax.line for ax in self.axes) + 1


def _overlaps(regs: dict[str, Register]) -> list[str]:
    order = sorted(regs.items(), key=lambda nr: nr[1].address)
    return [f"{nb}: overlaps {na} (address {b.address} < {a.end})"
            for (na, a), (nb, b) in zip(order, order[1:]) if b.address < a.end]


def load_register_map(path: Path) -> RegisterMap:
    """The validated map, or MapError with one line per problem, each naming file and key."""
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise MapError(f"{path}: cannot read register map: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise MapError(f"{path}: not valid TOML: {exc}") from exc
    try:
        return RegisterMap.model_validate(data)
    except ValidationError as exc:
        raise MapError("\n".join(f"{path}: {loc + ': ' if loc else ''}{part}"
                                 for loc, msg in problems(exc) for part in msg.split("; "))) from exc
