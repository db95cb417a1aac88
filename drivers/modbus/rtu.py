"""Entry point ``modbus``: DCS303 drives over Modbus RTU serial lines, as an AxisGroup.

Per cycle each axis costs one FC03 (status, position, velocity) in ``read`` and one FC16
(command, control) in ``write``: the fewest transactions the register map allows. Axes on
different lines are exchanged in parallel (all requests of a round go out, then the replies are
collected), so a cycle costs its busiest line. The loop rate the lines carry is computed from the
map at start (drivers/modbus/timing.py), and a faster ``timing.sample_time`` is refused there.

A failed attempt (no reply, CRC error, exception reply, malformed reply) is retried, up to
``retries`` times and, with a real-time clock, only while one more transaction still ends within
the tick's period; then it is CommunicationLost (an AxisError), so the session's abort path
zeroes the command and disables the drives with the reason stored. With a stepped clock (lockstep
against the emulator) wall time is not loop time, and only the count bounds the retries.

Each new command flips the control word's toggle bit: a repeated write (a retry after a lost
reply) carries the same toggle, so a drive, and the lockstep emulator, can tell it from the next
cycle's command.

The drives' command timeout (their communication watchdog, docs/serial.md) is written at open and
read back. Inside a pass the cyclic FC16 is what keeps it from expiring; between passes (learning,
the store's commit, a daemon's wait, the collection before a pass) nothing cyclic runs, so a
keeper thread repeats the last command write (same toggle: not a new cycle) every quarter of the
timeout, from the end of enable() and hold() until the next transaction of the session's own
thread, which stops it first. (After a reset by a move, the move's last write and the pass's first
read are one garbage collection apart, milliseconds, well inside the timeout.) A killed process
takes the keeper with it, and the drives power off within the timeout.

The map describes drives only: a plant emulator's pass index and ideal reset go over its own
side channel (sim_backend/control.py), never through these registers.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, NonNegativeFloat, PositiveFloat

from drivers.modbus.frames import (
    READ_HOLDING,
    WRITE_MULTIPLE,
    WRITE_REPLY_LENGTH,
    BadCrc,
    ExceptionReply,
    NoReply,
    ReplyError,
    check_write_echo,
    decode,
    encode,
    read_reply_length,
    read_request,
    read_words,
    write_request,
)
from drivers.modbus.link import Link, LinkError, LinkStats
from drivers.modbus.map import Axis, MapError, Register, RegisterMap, load_register_map
from drivers.modbus.timing import cycle_budget, line_timing
from railc_hil.hal.axes import AxisFault, AxisGroup, AxisState, AxisStatus, CommandMode, Phase
from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.devices import device_file
from railc_hil.hal.errors import CommunicationLost, DriveFault, DriveMismatch
from railc_hil.hal.registry import BackendError, validated_options

log = logging.getLogger(__name__)


class ModbusOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    ports: list[str] = Field(min_length=1)  # one serial device per line of the map, in line order
    map: Path = device_file("dcs303-modbus.toml")  # relative in a config: from the config file's folder
    reply_timeout: PositiveFloat = 0.02  # s from sending a request to its complete reply
    retries: int = Field(2, ge=0)  # further attempts after a failed one, within the cycle budget
    enforce_gaps: bool = True  # keep the 3.5-character silence before each request (off: pty lockstep)
    # s the drives wait for a command write before they power off by themselves (0: off; None:
    # default_command_timeout(), a few sample times)
    command_timeout: NonNegativeFloat | None = None


MAX_COMMAND_TIMEOUT = 0xFFFF / 1000  # s: the register holds ms in 16 bits


def default_command_timeout(options: ModbusOptions, sample_time: float, realtime: bool) -> float:
    """max(250 ms, 10 Ts): ten lost cycles in a row are not a healthy line, and a Python controller
    on a loaded host (and its keeper thread, which waits for the GIL) misses 50 ms now and then,
    which would power the arm off in a healthy run. With a stepped clock a
    cycle's wall time is not bounded by Ts: a read retried ``retries`` times and a write retried
    as often can each wait ``reply_timeout`` per attempt before the next command write arrives,
    so that much more (with a real-time clock the retries must fit in the cycle, and do)."""
    timeout = max(0.25, 10 * sample_time)
    if not realtime:
        timeout += (2 * options.retries + 1) * options.reply_timeout
    return timeout


@dataclass(frozen=True)
class Job:
    """One transaction with one axis's drive: the request and how to read its reply."""

    axis: int
    what: str
    request: bytes
    function: int
    reply_length: int
    parse: Callable[[bytes], Any]


class ModbusAxes(AxisGroup):
    def __init__(self, regmap: RegisterMap, options: ModbusOptions, sample_time: float, realtime: bool) -> None:
        super().__init__()
        self.map, self.options, self.sample_time, self.realtime = regmap, options, sample_time, realtime
        self.axes: list[Axis] = list(regmap.axes)
        self.n_axes = len(self.axes)
        self.command_mode = CommandMode(regmap.command_mode)
        self.timing = line_timing(regmap)
        self.stats = LinkStats()
        self.links: list[Link] = []
        regs = regmap.registers
        self._high_first = regs.word_order == "high-first"
        self._read_start, self._read_count = regs.read_block
        self._write_start = regs.write_block[0]
        self._transaction = self.timing.transaction_time((8, read_reply_length(self._read_count)))
        sb, cb = regmap.status_bits, regmap.control_bits
        self._ready, self._enabled, self._fault = 1 << sb.ready, 1 << sb.enabled, 1 << sb.fault
        self._enable_bit, self._toggle_bit = 1 << cb.enable, 1 << cb.toggle
        self._toggle = 0
        self._budget_end = math.inf
        self._write_failure: CommunicationLost | None = None
        self._faulted = [False] * self.n_axes
        timeout = options.command_timeout
        if timeout is None:
            timeout = default_command_timeout(options, sample_time, realtime)
        self.command_timeout_ms = min(0xFFFF, math.ceil(round(timeout * 1e3, 6)))
        self._last_command: list[Job] = []  # the last command write, which the keeper repeats
        self._keeper: threading.Thread | None = None
        self._keeper_stop = threading.Event()

    # -- lifecycle -----------------------------------------------------------------------
    def _open(self) -> None:
        try:
            for path in self.options.ports:
                self.links.append(Link(path, self.map.line, self.timing, self.options.enforce_gaps, self.stats))
        except LinkError as exc:
            failed = len(self.links)  # before _close() empties the list
            self._close()
            raise CommunicationLost(f"backend.options.ports[{failed}]: {exc}") from exc
        try:
            status = self._status_words()
        except CommunicationLost as exc:
            self._close()
            raise CommunicationLost(f"backend: the drives do not answer: {exc}") from exc
        if missing := [ax.name for ax, w in zip(self.axes, status) if not w & self._ready]:
            self._close()
            raise DriveFault(f"backend: drives not ready: {', '.join(missing)}")
        self._set_command_timeout()

    def _set_command_timeout(self) -> None:
        """Write the command timeout to every drive and read it back: a drive that clips it to
        its range, or ignores it, would otherwise keep a watchdog the run does not expect."""
        reg, ms = self.map.registers.command_timeout, self.command_timeout_ms
        try:
            self._exchange([self._write_job(j, "writing the command timeout", reg.address, [ms])
                            for j in range(self.n_axes)])
            back = [w[0] for w in self._exchange([self._read_job(j, reg.address, 1) for j in range(self.n_axes)])]
        except CommunicationLost as exc:
            self._close()
            raise CommunicationLost(f"backend: setting the drives' command timeout failed: {exc}") from exc
        if wrong := [f"{ax.name} reads back {w} ms" for ax, w in zip(self.axes, back) if w != ms]:
            self._close()
            raise DriveMismatch(f"backend: the command timeout (register {reg.address}) was written as {ms} ms, "
                                f"but {', '.join(wrong)}")

    def _enable(self) -> None:
        """Enable every drive or none: on failure the ones that did enable are disabled again,
        since the lifecycle's disable() only acts on an enabled group."""
        self._budget_end = math.inf
        try:
            self._exchange([self._command_job(j, 0, self._enable_bit) for j in range(self.n_axes)])
            status = self._status_words()
        except CommunicationLost as exc:
            self._disable()
            raise CommunicationLost(f"backend: enabling the drives failed: {exc}") from exc
        refused = [f"{ax.name} ({self._describe_status(j, w)})" for j, (ax, w) in enumerate(zip(self.axes, status))
                   if not w & self._enabled]
        if refused:
            self._disable()
            raise DriveFault(f"backend: drives did not enable: {'; '.join(refused)}")
        self._write_failure = None
        self._faulted = [False] * self.n_axes
        self._last_command = [self._command_job(j, 0, self._enable_bit) for j in range(self.n_axes)]
        self._start_keeper()

    def _disable(self) -> None:
        """Zero command and power off on every drive it can reach, one drive at a time so that a
        dead line does not keep the others powered; never raises, because this is the abort
        path's last word (failures are logged)."""
        if self._write_failure is not None:
            log.error("the last command write failed: %s", self._write_failure)
            self._write_failure = None
        self._budget_end = math.inf
        for j, ax in enumerate(self.axes):
            try:
                self._exchange([self._command_job(j, 0, 0)])
            except CommunicationLost as exc:
                log.error("modbus: could not disable %s: %s", ax.name, exc)

    def _close(self) -> None:
        self._stop_keeper()
        for link in self.links:
            link.close()
        self.links = []

    # -- cyclic --------------------------------------------------------------------------
    def _read(self) -> AxisState:
        if self._keeper is not None:  # the first read of a pass: stopped before its budget starts
            self._stop_keeper()
        now = time.monotonic()
        self._budget_end = now + self.sample_time if self.realtime else math.inf
        words = self._exchange([self._read_job(j) for j in range(self.n_axes)])
        regs, s, hf = self.map.registers, self._read_start, self._high_first
        q, v, faults, status = [], [], [], []
        for j, (ax, w) in enumerate(zip(self.axes, words)):
            q.append(decode(w, regs.position.address - s, regs.position, hf) * ax.position_scale)
            v.append(decode(w, regs.velocity.address - s, regs.velocity, hf) * ax.velocity_scale)
            sw = w[regs.status.address - s]
            faulted = bool(sw & self._fault) or (self.phase is Phase.ENABLED and not sw & self._enabled)
            if faulted and not self._faulted[j]:
                log.error("modbus: %s reports a fault: %s", ax.name, self._describe_status(j, sw))
            self._faulted[j] = faulted
            faults.append(AxisFault.DRIVE if faulted else AxisFault.NONE)
            status.append((AxisStatus.READY if sw & self._ready else AxisStatus.NONE)
                          | (AxisStatus.ENABLED if sw & self._enabled else AxisStatus.NONE))
        return AxisState(now, tuple(q), tuple(v), tuple(faults), tuple(status))

    def _write(self, command: tuple[float, ...]) -> None:
        """Send the command; a failure is raised by cycle(), so that disable(), which writes a
        zero command before powering off, always gets to power off."""
        self._toggle ^= 1
        jobs = [self._command_job(j, round(u / ax.command_scale), self._enable_bit)
                for j, (ax, u) in enumerate(zip(self.axes, command))]
        self._last_command = jobs
        try:
            self._exchange(jobs)
        except CommunicationLost as exc:
            self._write_failure = exc

    def _cycle(self) -> None:
        if self._write_failure is not None:
            failure, self._write_failure = self._write_failure, None
            raise failure

    def bus_counters(self) -> dict[str, int]:
        return asdict(self.stats)

    # -- between passes ------------------------------------------------------------------
    def _hold(self) -> None:
        """The pass is over; until the next commands the keeper holds the drives' command timeout
        off (the session's thread is learning and storing now, not writing)."""
        self._start_keeper()

    # -- the keeper between passes -------------------------------------------------------
    def _start_keeper(self) -> None:
        if self.command_timeout_ms == 0 or self._keeper is not None or not self._last_command:
            return
        self._budget_end = math.inf
        self._keeper_stop.clear()
        self._keeper = threading.Thread(target=self._keep, args=(list(self._last_command),), daemon=True,
                                        name="modbus-keeper")
        self._keeper.start()

    def _stop_keeper(self) -> None:
        if self._keeper is not None:
            self._keeper_stop.set()
            self._keeper.join()
            self._keeper = None

    def _keep(self, jobs: list[Job]) -> None:
        period = self.command_timeout_ms / 4e3
        while not self._keeper_stop.wait(period):
            try:
                self._transact(jobs)
            except CommunicationLost as exc:  # the drives will time out; the next read reports their fault
                log.error("modbus: repeating the command between passes failed: %s", exc)
                return

    # -- transactions --------------------------------------------------------------------
    def _read_job(self, j: int, start: int | None = None, count: int | None = None) -> Job:
        start = self._read_start if start is None else start
        count = self._read_count if count is None else count
        return Job(j, f"reading {count} registers from {start} (FC03)", read_request(self.axes[j].slave, start, count),
                   READ_HOLDING, read_reply_length(count), lambda frame: read_words(frame, count))

    def _write_job(self, j: int, what: str, start: int, words: list[int]) -> Job:
        count = len(words)
        return Job(j, f"{what} (FC16)", write_request(self.axes[j].slave, start, words), WRITE_MULTIPLE,
                   WRITE_REPLY_LENGTH, lambda frame: check_write_echo(frame, start, count))

    def _command_job(self, j: int, raw: int, flags: int) -> Job:
        regs, hf = self.map.registers, self._high_first
        values = {regs.command.address: encode(raw, regs.command, hf),
                  regs.control.address: encode(flags | (self._toggle_bit if self._toggle else 0), regs.control, hf)}
        words = [w for address in sorted(values) for w in values[address]]
        return self._write_job(j, "writing command and control", self._write_start, words)

    def _status_words(self) -> list[int]:
        status = self.map.registers.status
        words = self._exchange([self._read_job(j, status.address, 1) for j in range(self.n_axes)])
        return [w[0] for w in words]

    def _describe_status(self, j: int, word: int) -> str:
        text = f"status {word:#06x}"
        if word & self._fault:
            try:
                (code,) = self._exchange([self._read_job(j, self.map.registers.fault_code.address, 1)])[0]
            except CommunicationLost as exc:
                return f"{text}, fault code unreadable: {exc}"
            text += f", fault code {code} ({self.map.fault_codes.get(code, 'not in the map')})"
        return text

    def _exchange(self, jobs: list[Job]) -> list[Any]:
        """Run the jobs on the session's thread: the keeper, if running, stops first."""
        if self._keeper is not None:
            self._stop_keeper()
        return self._transact(jobs)

    def _transact(self, jobs: list[Job]) -> list[Any]:
        """Run the jobs, one per line per round (lines in parallel), retrying failures."""
        results: list[Any] = [None] * len(jobs)
        errors: list[list[str]] = [[] for _ in jobs]
        pending = list(range(len(jobs)))
        while pending:
            round_: dict[int, int] = {}
            for i in pending:
                round_.setdefault(self.axes[jobs[i].axis].line, i)
            try:
                for line, i in round_.items():
                    self.links[line].send(jobs[i].request)
                for line, i in round_.items():
                    job = jobs[i]
                    try:
                        frame = self.links[line].receive(self.axes[job.axis].slave, job.function, job.reply_length,
                                                         self.options.reply_timeout)
                        results[i] = job.parse(frame)
                        pending.remove(i)
                    except ReplyError as exc:
                        self._count(exc)
                        errors[i].append(str(exc))
                        self._retry_or_fail(job, errors[i])
            except LinkError as exc:
                raise CommunicationLost(f"modbus: {exc}") from exc
        return results

    def _count(self, exc: ReplyError) -> None:
        s = self.stats
        if isinstance(exc, NoReply):
            s.no_reply += 1
        elif isinstance(exc, BadCrc):
            s.bad_crc += 1
        elif isinstance(exc, ExceptionReply):
            s.exceptions += 1
        else:
            s.bad_reply += 1

    def _retry_or_fail(self, job: Job, errors: list[str]) -> None:
        ax = self.axes[job.axis]
        where = f"{ax.name} (line {ax.line} {self.options.ports[ax.line]}, slave {ax.slave})"
        if len(errors) > self.options.retries:
            raise CommunicationLost(f"modbus: {where}: {job.what} failed {len(errors)} times: {'; '.join(errors)}")
        if time.monotonic() + self._transaction > self._budget_end:
            raise CommunicationLost(f"modbus: {where}: {job.what} failed ({'; '.join(errors)}) and a retry does not "
                                    f"fit in the {self.sample_time * 1e3:g} ms cycle")
        self.stats.retries += 1


def _check_command_range(info: HardwareInfo, regmap: RegisterMap) -> None:
    """The loop clamps commands to limits.command; those must fit the command register."""
    reg: Register = regmap.registers.command
    top = 0x7FFF if reg.type == "int16" else 2**31 - 1
    for ax, limit in zip(regmap.axes, info.command_limits):
        if limit / ax.command_scale > top:
            raise BackendError(f"limits.command: {limit:g} on {ax.name} is {limit / ax.command_scale:.0f} counts at "
                               f"command_scale {ax.command_scale:g}, beyond the {reg.type} command register ({top})")


def create(info: HardwareInfo) -> ModbusAxes:
    """Entry point ``modbus``: the axes of the register map ``backend.options.map`` on the
    serial ports ``backend.options.ports`` (one per line); nothing is opened until open()."""
    options = validated_options(ModbusOptions, info)
    try:
        regmap = load_register_map(options.map)
    except MapError as exc:
        raise BackendError(f"backend.options.map: {exc}") from exc
    if len(regmap.axes) != info.n_joints:
        raise BackendError(f"backend.options.map: {options.map} describes {len(regmap.axes)} axes, "
                           f"the robot has {info.n_joints} joints")
    if len(options.ports) != regmap.n_lines:
        raise BackendError(f"backend.options.ports: {options.map} uses {regmap.n_lines} line(s), "
                           f"so {regmap.n_lines} port(s) are needed; got {len(options.ports)}")
    if refusal := cycle_budget(regmap).refusal(info.sample_time):
        raise BackendError(refusal)
    _check_command_range(info, regmap)
    timeout, ts = options.command_timeout, info.sample_time
    if timeout is not None and timeout > MAX_COMMAND_TIMEOUT:
        raise BackendError(f"backend.options.command_timeout: {timeout:g} s is more than the 16-bit ms register "
                           f"holds ({MAX_COMMAND_TIMEOUT:g} s)")
    if timeout is not None and 0 < timeout < 2 * ts:
        raise BackendError(f"backend.options.command_timeout: {timeout * 1e3:g} ms is shorter than two cycles "
                           f"({2 * ts * 1e3:g} ms): the drives would power off in a healthy run (0 turns it off)")
    return ModbusAxes(regmap, options, info.sample_time, info.free_running)
