"""How fast Modbus RTU lines can cycle, from the baud rate, the frame sizes and the frame gaps.

Modbus over Serial Line v1.02, 2.5.1.1: frames are separated by at least 3.5 character times of
silence, fixed at 1.75 ms above 19200 baud. A transaction is request, gap, reply, gap; a slave
answers only after the gap that ends the request. Each line carries its axes one after another;
different lines run in parallel, so a cycle takes as long as its busiest line. The drive's own
processing time is not in this sum (real drives add it; the emulator answers at once).
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.modbus.map import RegisterMap

GAP_ABOVE_19200 = 1.75e-3  # s


def read_frames(count: int) -> tuple[int, int]:
    """Bytes of an FC03 request and its reply for ``count`` registers."""
    return 8, 5 + 2 * count  # id fc addr(2) n(2) crc(2) | id fc bytes data crc(2)


def write_frames(count: int) -> tuple[int, int]:
    """Bytes of an FC16 request and its reply for ``count`` registers."""
    return 9 + 2 * count, 8  # id fc addr(2) n(2) bytes data crc(2) | id fc addr(2) n(2) crc(2)


@dataclass(frozen=True)
class LineTiming:
    baudrate: int
    bits_per_char: int

    @property
    def char_time(self) -> float:
        return self.bits_per_char / self.baudrate

    @property
    def gap(self) -> float:
        """t3.5, the silence that ends a frame."""
        return GAP_ABOVE_19200 if self.baudrate > 19200 else 3.5 * self.char_time

    def wire_time(self, n_bytes: int) -> float:
        return n_bytes * self.char_time

    def transaction_time(self, frames: tuple[int, int]) -> float:
        return self.wire_time(sum(frames)) + 2 * self.gap


@dataclass(frozen=True)
class CycleBudget:
    """The minimum cycle time of a map's lines, and the arithmetic behind it."""

    period: float  # s, the busiest line's time per cycle
    lines: tuple[str, ...]  # one explanation per line

    @property
    def rate(self) -> float:
        return 1.0 / self.period

    def refusal(self, sample_time: float) -> str | None:
        """Why ``sample_time`` is too short for these lines, or None when they carry it."""
        if sample_time >= self.period:
            return None
        return (f"timing.sample_time = {sample_time * 1e3:g} ms is faster than the serial lines carry: "
                + "; ".join(self.lines)
                + f". The busiest line needs {self.period * 1e3:.3f} ms per cycle, so sample_time must be "
                f">= {self.period * 1e3:.3f} ms ({self.rate:.2f} Hz at most)")


def line_timing(regmap: RegisterMap) -> LineTiming:
    return LineTiming(regmap.line.baudrate, regmap.line.bits_per_char)


def cycle_budget(regmap: RegisterMap) -> CycleBudget:
    """Per cycle each axis costs one FC03 of the status..velocity block and one FC16 of the
    command..control block (the fewest transactions the map allows)."""
    timing = line_timing(regmap)
    reads, writes = read_frames(regmap.registers.read_block[1]), write_frames(regmap.registers.write_block[1])
    per_axis_bytes = sum(reads) + sum(writes)
    per_axis = timing.transaction_time(reads) + timing.transaction_time(writes)
    explained, worst = [], 0.0
    for line in range(regmap.n_lines):
        names = [ax.name for ax in regmap.axes if ax.line == line]
        total = per_axis * len(names)
        worst = max(worst, total)
        explained.append(
            f"line {line} ({', '.join(names)}; {timing.baudrate} baud, {timing.bits_per_char}-bit characters of "
            f"{timing.char_time * 1e6:.2f} us): per axis FC03 of {regmap.registers.read_block[1]} registers "
            f"({reads[0]} + {reads[1]} bytes) and FC16 of {regmap.registers.write_block[1]} registers "
            f"({writes[0]} + {writes[1]} bytes) = {per_axis_bytes} bytes = "
            f"{timing.wire_time(per_axis_bytes) * 1e3:.3f} ms, plus 4 frame gaps of {timing.gap * 1e3:.3f} ms "
            f"= {per_axis * 1e3:.3f} ms per axis x {len(names)} = {total * 1e3:.3f} ms"
        )
    return CycleBudget(worst, tuple(explained))
