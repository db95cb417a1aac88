"""The emulated DCS303 drives of the serial plant: one holding-register file per axis over one
shared plant, laid out by the register map (configs/dcs303-modbus.toml) as read here, on the
emulator's side, independently of the driver's reading of the same file.

Lockstep: the plant advances one sample when every drive has received a new command, which a
drive recognises by the control word's toggle bit changing (a retried write repeats the toggle
and does not count twice). Free running by wall clock is not offered: a lockstep run is
deterministic and compares sample for sample with the in-process emulator (docs/serial.md).

The command timeout (the drives' communication watchdog) is the one thing measured on the wall
clock (monotonic), whatever the lockstep: an enabled drive given a non-zero timeout that receives
no command write (a write of the command or control register) for that long zeroes its command,
powers off and latches the map's watchdog fault code (DriveBank.expire, called by the serve loop).
"""

from __future__ import annotations

import math
import struct
import time
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from railc_hil.hal.registry import BackendError, problems
from sim_backend.plant import Plant

DIVERGED_CODE = 1  # the fault code an exploding integration reports (over-current, the first trip)
MAX_TIMEOUT_MS = 60_000  # the emulated firmware's range for the command timeout: larger values clip


class _Model(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)  # the driver's parts of the file are not ours


class Reg(_Model):
    address: int
    type: Literal["uint16", "int16", "int32"] = "uint16"

    @property
    def words(self) -> int:
        return 2 if self.type == "int32" else 1


class LineFormat(_Model):
    baudrate: int
    parity: Literal["N", "E", "O"]
    stopbits: Literal[1, 2]


class AxisEntry(_Model):
    name: str
    line: int
    slave: int
    position_scale: float
    velocity_scale: float
    command_scale: float


class DriveRegisters(_Model):
    word_order: Literal["high-first", "low-first"]
    status: Reg
    position: Reg
    velocity: Reg
    fault_code: Reg
    command: Reg
    control: Reg
    command_timeout: Reg | None = None  # ms, 0 = off; a map without it: drives without a watchdog


class WatchdogEntry(_Model):
    fault_code: int


class StatusBits(_Model):
    ready: int
    enabled: int
    fault: int


class ControlBits(_Model):
    enable: int
    fault_reset: int
    toggle: int


class Layout(_Model):
    command_mode: Literal["torque", "velocity"]
    line: LineFormat
    axis: list[AxisEntry]
    registers: DriveRegisters
    status_bits: StatusBits
    control_bits: ControlBits
    watchdog: WatchdogEntry | None = None

    @property
    def n_lines(self) -> int:
        return max(a.line for a in self.axis) + 1


def load_layout(path: Path) -> Layout:
    try:
        return Layout.model_validate(tomllib.loads(path.read_text()))
    except OSError as exc:
        raise BackendError(f"backend.options.map: cannot read {path}: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise BackendError(f"backend.options.map: {path}: not valid TOML: {exc}") from exc
    except ValidationError as exc:
        raise BackendError("; ".join(f"backend.options.map: {path}: {loc + ': ' if loc else ''}{msg}"
                                     for loc, msg in problems(exc))) from exc


class IllegalAddress(Exception):
    """Modbus exception 02: a register the drive does not have, or cannot write."""


def _to_words(value: int, reg: Reg, high_first: bool) -> list[int]:
    """Saturate to the register's range (as a drive's counter would clip) and split."""
    fmt = {"uint16": ">H", "int16": ">h", "int32": ">i"}[reg.type]
    lo, hi = {"uint16": (0, 65535), "int16": (-32768, 32767), "int32": (-(2**31), 2**31 - 1)}[reg.type]
    raw = struct.pack(fmt, min(hi, max(lo, value)))
    words = list(struct.unpack(f">{len(raw) // 2}H", raw))
    return words if high_first else words[::-1]


def _from_words(words: list[int], reg: Reg, high_first: bool) -> int:
    ordered = words if high_first else words[::-1]
    fmt = {"uint16": ">H", "int16": ">h", "int32": ">i"}[reg.type]
    return struct.unpack(fmt, struct.pack(f">{len(ordered)}H", *ordered))[0]


def _counts(x: float, scale: float) -> int:
    return round(x / scale) if math.isfinite(x) else 0


class Drive:
    """One drive's state: what the master wrote, whether it is enabled, its fault code."""

    def __init__(self, entry: AxisEntry) -> None:
        self.entry = entry
        self.held: dict[int, int] = {}  # the writable registers' words as the master wrote them
        self.command = 0  # raw counts
        self.control = 0
        self.enabled = False
        self.fault_code = 0
        self.timeout_ms = 0  # command timeout; 0 = off
        self.last_command = time.monotonic()  # wall time of the last command write
        self.tripped_after: float | None = None  # s of silence when the watchdog tripped

    def trip(self, code: int) -> None:
        self.fault_code, self.enabled = code, False

    @property
    def torque(self) -> float:
        return self.command * self.entry.command_scale if self.enabled else 0.0


class DriveBank:
    """The drives of the map around one plant, stepped in lockstep."""

    def __init__(self, layout: Layout, plant: Plant, sample_time: float, substeps: int) -> None:
        self.layout, self.plant, self.sample_time, self.substeps = layout, plant, sample_time, substeps
        self.drives = [Drive(a) for a in layout.axis]
        self._by_address = {(a.line, a.slave): j for j, a in enumerate(layout.axis)}
        self.high_first = layout.registers.word_order == "high-first"
        self.pass_index = 0
        self.sample = 0  # plant steps since the pass started
        self.steps = 0
        self._new = [False] * len(self.drives)  # new command (toggle changed) since the last step
        r = layout.registers
        self._measured = {"status": r.status, "position": r.position, "velocity": r.velocity,
                          "fault_code": r.fault_code}
        self._writable = {"command": r.command, "control": r.control}
        if r.command_timeout is not None:
            self._writable["command_timeout"] = r.command_timeout
        self.timeout_code = layout.watchdog.fault_code if layout.watchdog is not None else 0
        self.timeouts = 0  # watchdog trips
        self._write_at = {reg.address + k: name for name, reg in self._writable.items() for k in range(reg.words)}
        self._read_at = {reg.address + k: (name, k) for name, reg in (self._measured | self._writable).items()
                         for k in range(reg.words)}

    def find(self, line: int, slave: int) -> int | None:
        return self._by_address.get((line, slave))

    # -- registers -----------------------------------------------------------------------
    def read(self, j: int, start: int, count: int) -> list[int]:
        d, words, measured = self.drives[j], [], {}
        for a in range(start, start + count):
            if a not in self._read_at:
                raise IllegalAddress(f"register {a} is not readable")
            name, k = self._read_at[a]
            if name in self._writable:
                words.append(d.held.get(a, 0))
            else:
                if name not in measured:
                    measured[name] = _to_words(self._measure(j, name), self._measured[name], self.high_first)
                words.append(measured[name][k])
        return words

    def _measure(self, j: int, name: str) -> int:
        d, b = self.drives[j], self.layout.status_bits
        if name == "status":
            return (1 << b.ready) | ((1 << b.enabled) if d.enabled else 0) | ((1 << b.fault) if d.fault_code else 0)
        if name == "position":
            return _counts(self.plant.q[j], d.entry.position_scale)
        if name == "velocity":
            return _counts(self.plant.qdot[j], d.entry.velocity_scale)
        return d.fault_code

    def write(self, j: int, start: int, words: list[int]) -> None:
        addresses = range(start, start + len(words))
        if bad := [a for a in addresses if a not in self._write_at]:
            raise IllegalAddress(f"register {bad[0]} is not writable")
        d = self.drives[j]
        if "command_timeout" in (names := {self._write_at[a] for a in addresses}):
            reg = self._writable["command_timeout"]
            words = [min(w, MAX_TIMEOUT_MS) if self._write_at[a] == "command_timeout" else w
                     for a, w in zip(addresses, words)]  # a uint16 register (the map checks): clip it
            d.timeout_ms = min(_from_words([words[reg.address - start]], reg, self.high_first), MAX_TIMEOUT_MS)
        d.held.update(zip(addresses, words))
        if names & {"command", "control", "command_timeout"}:
            d.last_command = time.monotonic()
        if "command" in names:
            d.command = self._held(d, "command")
        if "control" in names:
            self._control(j, self._held(d, "control"))
        if all(self._new):
            self._step()

    # -- the watchdog --------------------------------------------------------------------
    def deadline(self) -> float | None:
        """The monotonic time the first armed watchdog expires (None: none armed)."""
        armed = [d.last_command + d.timeout_ms / 1e3 for d in self.drives if d.enabled and d.timeout_ms]
        return min(armed) if armed else None

    def expire(self, now: float) -> None:
        """Trip every enabled drive whose command timeout has passed without a command write."""
        for d in self.drives:
            if d.enabled and d.timeout_ms and now - d.last_command >= d.timeout_ms / 1e3:
                d.trip(self.timeout_code)
                d.command = 0
                reg = self._writable["command"]
                d.held.update({reg.address + k: 0 for k in range(reg.words)})
                d.tripped_after = now - d.last_command
                self.timeouts += 1

    def _held(self, d: Drive, name: str) -> int:
        reg = self._writable[name]
        return _from_words([d.held.get(reg.address + k, 0) for k in range(reg.words)], reg, self.high_first)

    def _control(self, j: int, word: int) -> None:
        d, b = self.drives[j], self.layout.control_bits
        if word & (1 << b.fault_reset) and not d.control & (1 << b.fault_reset):
            d.fault_code = 0
        d.enabled = bool(word & (1 << b.enable)) and d.fault_code == 0
        if (word ^ d.control) & (1 << b.toggle):
            self._new[j] = True
        d.control = word

    # -- what the emulator's control socket asks (SerialPlant) ------------------------------------
    def place(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> None:
        """The ideal reset: the plant at (q, qdot), in SI units, not quantised to counts (the
        drives' registers quantise what they report of it, as for any other state)."""
        if len(q) != len(self.drives) or len(qdot) != len(self.drives):
            raise ValueError(f"place: {len(self.drives)} axes, got q of {len(q)} and qdot of {len(qdot)}")
        self.plant.set_state(q, qdot, self.plant.t)

    def start_pass(self, index: int) -> None:
        self.pass_index = index
        self.plant.act_in_pass(index)
        self.plant.t = 0.0
        self.sample = 0
        self._new = [False] * len(self.drives)

    def _step(self) -> None:
        self._new = [False] * len(self.drives)
        tau = [d.torque for d in self.drives]
        try:
            self.plant.step(tau, self.sample_time, self.substeps)
        except (ValueError, OverflowError, ZeroDivisionError):
            nan = (float("nan"),) * len(self.drives)
            self.plant.set_state(nan, nan, self.plant.t)
        if not all(math.isfinite(x) for x in self.plant.q + self.plant.qdot):
            for d in self.drives:
                d.trip(DIVERGED_CODE)
        self.sample += 1
        self.steps += 1

    def report(self) -> list[dict]:
        return [{"axis": d.entry.name, "enabled": d.enabled, "command": d.command, "torque": d.torque,
                 "fault_code": d.fault_code, "command_timeout_ms": d.timeout_ms, "tripped_after": d.tripped_after}
                for d in self.drives]
