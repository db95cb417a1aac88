"""Emulator ``modbus``: the plant behind Modbus RTU slaves on pseudo-terminals, its own process.

``railc-hil sim-plant modbus [--wire TTY,...] --config F`` serves the drives of F's register map
(``backend.options.map``) with F's plant, one pseudo-terminal per line of the map (os.openpty;
the driver opens the slave side by its path, a real tty), and prints each line's tty path on
stdout, one per line, in line order. Given paths: an existing tty is served as it is (a real
port), a path that does not exist becomes a symlink to a new pseudo-terminal (removed at exit).
It runs until SIGTERM / SIGINT and then prints one JSON line: the drives' final state, the
requests served and the faults injected (``[emulator] faults``, sim_backend/modbus/faults.py).

The pass index and the ideal reset are not registers (a real drive has none): with
``[emulator] control`` set, the emulator answers them on its own control socket
(sim_backend/control.py), served from the same select loop as the lines, so a call is ordered
with the requests around it. ``control(info)`` is the session's client for it.

Requests are framed by length from the function code, which is how a pty delivers them (all at
once, with no line timing). With ``emulator.line_timing`` each reply is held back until the wire
time of request and reply at the map's baud rate and the 3.5-character gap have passed, so the
driver sees a line's pace (docs/serial.md, the benchmark). The CRC here is pymodbus's, so the
driver's own framing is checked against an implementation it does not share.
"""

from __future__ import annotations

import json
import os
import random
import select
import signal
import struct
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import serial
from pydantic import BaseModel, ConfigDict
from pymodbus.framer.rtu import FramerRTU

from railc_hil.hal.description import EmulatorInfo
from railc_hil.hal.devices import device_file
from railc_hil.hal.registry import BackendError, validated_options, validated_settings
from railc_hil.model.plant_spec import PlantSpec
from sim_backend.control import ControlClient, ControlServer, connect
from sim_backend.modbus.drives import DriveBank, IllegalAddress, Layout, load_layout
from sim_backend.modbus.faults import Fault, FaultPlan
from sim_backend.native_plant import plant_for

GAP_ABOVE_19200 = 1.75e-3
SPIN = 2e-4  # s before a line-timed reply is due spent busy-waiting


class EmulatorOptions(BaseModel):
    """``[emulator]`` of the Modbus emulator."""

    model_config = ConfigDict(extra="forbid")
    faults: list[Fault] = []
    line_timing: bool = False  # hold replies back by the wire time at the map's baud rate
    seed: int = 0  # garbage bytes
    control: Path | None = None  # the control socket (pass index, ideal reset); unset: none


class SlaveOptions(BaseModel):
    """The key of [backend.options] the emulator shares with the driver: the register map."""

    model_config = ConfigDict(extra="ignore")  # the driver's options (ports, retries, ...) are not ours
    map: Path = device_file("dcs303-modbus.toml")


def crc(body: bytes) -> bytes:
    return FramerRTU.compute_CRC(body).to_bytes(2, "big")  # pymodbus returns it byte-swapped for the wire


def crc_ok(frame: bytes) -> bool:
    return len(frame) >= 4 and crc(frame[:-2]) == frame[-2:]


def request_length(buf: bytearray) -> int | None:
    """Length of the request at the start of ``buf`` by its function code; None: not known yet;
    0: a function this slave does not implement (the rest of the buffer is taken as the frame)."""
    if len(buf) < 2:
        return None
    if buf[1] in (3, 6):
        return 8
    if buf[1] == 16:
        if len(buf) < 7:
            return None
        return 9 + buf[6] if buf[6] <= 2 * 123 else 0  # an impossible byte count: take what came as the frame
    return 0


def _exception(slave: int, function: int, code: int) -> bytes:
    return bytes((slave, function | 0x80, code))


def execute(bank: DriveBank, j: int, frame: bytes) -> bytes:
    """The reply body (no CRC) to a CRC-checked request for drive ``j``."""
    slave, fc = frame[0], frame[1]
    try:
        if fc == 3:
            start, count = struct.unpack_from(">HH", frame, 2)
            if not 1 <= count <= 125:
                return _exception(slave, fc, 3)
            return struct.pack(f">BBB{count}H", slave, fc, 2 * count, *bank.read(j, start, count))
        if fc == 6:
            address, value = struct.unpack_from(">HH", frame, 2)
            bank.write(j, address, [value])
            return frame[:6]
        if fc == 16:
            start, count, n_bytes = struct.unpack_from(">HHB", frame, 2)
            if not 1 <= count <= 123 or n_bytes != 2 * count:
                return _exception(slave, fc, 3)
            bank.write(j, start, list(struct.unpack_from(f">{count}H", frame, 7)))
            return frame[:6]
    except IllegalAddress:
        return _exception(slave, fc, 2)
    return _exception(slave, fc, 1)


@dataclass
class Port:
    """One line's end of the emulator: the pty master (or a real port) and its traffic."""

    line: int
    fd: int
    path: str
    closers: list[Callable[[], None]]  # what closes it (pty master and slave, or the Serial)
    symlink: str | None = None
    rx: bytearray = field(default_factory=bytearray)
    arrival: float = 0.0  # when the request in rx began to arrive
    outbox: list[tuple[float, bytes]] = field(default_factory=list)  # (due, bytes)

    def close(self) -> None:
        for close in self.closers:
            close()
        self.fd = -1


def open_ports(layout: Layout, endpoint: str | None) -> list[Port]:
    paths = endpoint.split(",") if endpoint else [""] * layout.n_lines
    if len(paths) != layout.n_lines:
        raise BackendError(f"--wire: the register map has {layout.n_lines} line(s), got {len(paths)} path(s)")
    ports = []
    try:
        for line, path in enumerate(paths):
            ports.append(_open_port(line, path, layout))
    except (OSError, serial.SerialException) as exc:
        for p in ports:
            p.close()
        raise BackendError(f"--wire: line {len(ports)}: {exc}") from exc
    return ports


def _open_port(line: int, path: str, layout: Layout) -> Port:
    if path and os.path.exists(path):
        lf = layout.line
        port = serial.Serial(path, lf.baudrate, parity=lf.parity, stopbits=lf.stopbits, timeout=0, exclusive=True)
        return Port(line, port.fd, path, [port.close])
    master, slave = os.openpty()  # the slave end stays open here too, so the line lives between drivers
    tty.setraw(slave)
    real = os.ttyname(slave)
    closers = [lambda: os.close(slave), lambda: os.close(master)]
    if not path:
        return Port(line, master, real, closers)
    if os.path.islink(path):  # dangling, left by a run that was killed
        os.unlink(path)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    os.symlink(real, path)
    return Port(line, master, path, closers, symlink=path)


class SerialPlant:
    """The select loop over the lines: frame requests, execute them, inject faults, reply; and
    the emulator's EmulatorControl, answered on ``control`` from the same loop."""

    def __init__(self, bank: DriveBank, ports: list[Port], options: EmulatorOptions, layout: Layout) -> None:
        self.bank, self.ports, self.options = bank, ports, options
        self.control: ControlServer | None = None
        self.plan = FaultPlan(options.faults)
        self.rng = random.Random(options.seed)
        lf = layout.line
        self.char_time = (1 + 8 + (lf.parity != "N") + lf.stopbits) / lf.baudrate
        self.gap = GAP_ABOVE_19200 if lf.baudrate > 19200 else 3.5 * self.char_time
        self.requests = 0
        self.bad_requests = 0

    def run(self, wake: int) -> None:
        while True:
            live = [p for p in self.ports if p.fd >= 0]
            dues = [due - SPIN for p in live for due, _ in p.outbox]
            if (deadline := self.bank.deadline()) is not None:  # the drives' command timeout
                dues.append(deadline)
            timeout = max(0.0, min(dues) - time.monotonic()) if dues else None
            control = [self.control.fileno()] if self.control is not None else []
            ready, _, _ = select.select([wake, *control] + [p.fd for p in live], [], [], timeout)
            if wake in ready:
                return
            if control and control[0] in ready:
                self.control.answer()
            for p in live:
                if p.fd in ready:
                    self._receive(p)
            self._flush(live)
            self.bank.expire(time.monotonic())

    def _receive(self, p: Port) -> None:
        data = os.read(p.fd, 4096)
        if not p.rx:
            p.arrival = time.monotonic()
        p.rx += data
        while (size := request_length(p.rx)) is not None and len(p.rx) >= size:
            size = size or len(p.rx)
            frame, p.rx[:] = bytes(p.rx[:size]), p.rx[size:]
            if not crc_ok(frame):
                self.bad_requests += 1
                p.rx.clear()  # framing is lost; the master will time out and retry
                return
            j = self.bank.find(p.line, frame[0])
            if j is not None:
                self.requests += 1
                self._answer(p, j, frame)
            self._drive_faults()

    def _answer(self, p: Port, j: int, frame: bytes) -> None:
        bank = self.bank
        fault = self.plan.on_reply(bank.pass_index, bank.sample, j, frame[1])
        if fault is not None and fault.kind == "exception":
            body = _exception(frame[0], frame[1], fault.code)
        else:
            body = execute(bank, j, frame)
        reply = body + crc(body)
        if fault is None or fault.kind == "exception":
            self._send(p, frame, reply)
        elif fault.kind == "bad-crc":
            self._send(p, frame, reply[:-2] + bytes(b ^ 0xFF for b in reply[-2:]))
        elif fault.kind == "garbage":
            self._send(p, frame, self.rng.randbytes(fault.bytes) + reply)
        # no-reply: executed, nothing sent

    def _send(self, p: Port, request: bytes, data: bytes) -> None:
        due = time.monotonic()
        if self.options.line_timing:
            due = p.arrival + (len(request) + len(data)) * self.char_time + self.gap
        p.outbox.append((due, data))

    def _flush(self, live: list[Port]) -> None:
        """Send what is due, busy-waiting for replies due within SPIN: select() and sleep() wake
        up as much as the kernel's 50 us timer slack late, which a line-timed reply must not be."""
        for p in live:
            while p.outbox and p.fd >= 0 and p.outbox[0][0] <= time.monotonic() + SPIN:
                due, data = p.outbox.pop(0)
                while time.monotonic() < due:
                    pass
                os.write(p.fd, data)

    def _drive_faults(self) -> None:
        bank = self.bank
        for f in self.plan.on_drive(bank.pass_index, bank.sample):
            if f.kind == "drive-fault":
                bank.drives[f.axis].trip(f.code)
                continue
            line = bank.drives[f.axis].entry.line
            for d in bank.drives:
                if d.entry.line == line:
                    d.enabled = False
            port = self.ports[line]
            port.outbox.clear()
            port.close()

    # -- EmulatorControl ---------------------------------------------------------------------
    def start_pass(self, iteration: int) -> None:
        self.bank.start_pass(iteration)

    def end_pass(self) -> None:
        self.plan.end_pass(self.bank.pass_index)

    def place(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> bool:
        self.bank.place(q, qdot)
        return True

    def report(self) -> dict:
        return {"drives": self.bank.report(), "steps": self.bank.steps, "timeouts": self.bank.timeouts,
                "requests": self.requests, "control_calls": self.control.calls if self.control is not None else 0,
                "bad_requests": self.bad_requests, "injected": dict(self.plan.injected)}


def _settings(info: EmulatorInfo[PlantSpec], n_axes: int) -> EmulatorOptions:
    settings = validated_settings(EmulatorOptions, info)
    for f in settings.faults:
        if f.axis >= n_axes:
            raise BackendError(f"emulator.faults: axis {f.axis} does not exist ({n_axes} axes)")
    return settings


def control(info: EmulatorInfo[PlantSpec]) -> ControlClient | None:
    """The client of ``[emulator] control``, None when it names none."""
    return connect(validated_settings(EmulatorOptions, info).control)


def serve(info: EmulatorInfo[PlantSpec], endpoint: str | None) -> int:
    """`sim-plant modbus`: serve until SIGTERM / SIGINT; exit status 0."""
    spec = info.plant
    plant = plant_for(spec)
    settings = _settings(info, plant.model.n)
    options = validated_options(SlaveOptions, info.hardware)
    layout = load_layout(options.map)
    if len(layout.axis) != plant.model.n:
        raise BackendError(f"backend.options.map: {options.map} has {len(layout.axis)} axes, the plant {plant.model.n}")
    if layout.command_mode != "torque":
        raise BackendError(f"backend.options.map: command_mode {layout.command_mode!r}: the emulated drives take "
                           "torque (the plant has no velocity loop)")
    bank = DriveBank(layout, plant, info.hardware.sample_time, spec.substeps)
    ports = open_ports(layout, endpoint)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    previous = {s: signal.signal(s, lambda *_: None) for s in (signal.SIGTERM, signal.SIGINT)}
    old_wakeup = signal.set_wakeup_fd(wake_w)
    emulator = SerialPlant(bank, ports, settings, layout)
    try:
        if settings.control is not None:
            emulator.control = ControlServer(settings.control, emulator)
        for p in ports:
            print(p.path, flush=True)
        emulator.run(wake_r)
    finally:
        if emulator.control is not None:
            emulator.control.close()
        signal.set_wakeup_fd(old_wakeup)
        for s, handler in previous.items():
            signal.signal(s, handler)
        for p in ports:
            if p.fd >= 0:
                p.close()
            if p.symlink:
                os.unlink(p.symlink)
        os.close(wake_r)
        os.close(wake_w)
    print(json.dumps(emulator.report()), flush=True)
    return 0

