"""The plant emulator as CANopen drives: one emulated DCS303 (CiA 402) per joint on one bus,
around one Plant. Emulator entry point ``can`` (sim_backend/canopen/plugin.py):
``railc-hil sim-plant can --wire INTERFACE:CHANNEL``.

SYNC is the plant's clock. Lockstep: each SYNC ends one sample, integrated with the torque of
the RPDO received since the previous SYNC, and the TPDOs report the state at its end (so a SYNC
loop reproduces the in-process emulator's read / write / step order exactly). Free running: the
plant follows the wall clock; at each SYNC it is integrated over the time since the previous
one with the torque latched then, and the RPDO received in between is latched now (CiA 301
synchronous RPDO semantics, one cycle of actuation delay as on real drives). A monitor thread
checks each drive's 0x1016 consumer heartbeat (loss of master): not the SYNC, which stops with
the master.

The pass index and the ideal reset are not on the bus (a real drive has no such objects): the
emulator serves them on its own control socket (sim_backend/control.py), and the first SYNC
after a placement reports the placed state without stepping. ``control(info)`` is the
session's client for that socket.

It imports nothing from drivers/: the two sides share the EDS and the wire.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable

import can
import canopen

from railc_hil.hal.description import EmulatorInfo
from railc_hil.hal.registry import BackendError
from railc_hil.model.plant_spec import PlantSpec
from sim_backend.canopen.node import EmulatedDrive, EmulatorCounters
from sim_backend.canopen.options import FROM_BOOT, BusView, CanFault, EmulatorOptions, parse_bus_view
from sim_backend.canopen.profile import (
    COB_ID_MASK,
    EMCY_BASE,
    GENERIC_ERROR_BIT,
    HEARTBEAT_BASE,
    INTERPOLATION_PERIOD,
    LSS_IDS,
    NMT_ID,
    RPDO_COMMUNICATION,
    SDO_REQUEST_BASE,
    SDO_RESPONSE_BASE,
    SYNC_ID,
    TPDO_MAPPING,
)
from sim_backend.control import ControlClient, ControlServer, connect
from sim_backend.native_plant import plant_for
from sim_backend.plant import Plant

log = logging.getLogger(__name__)

MAX_CATCH_UP = 1.0  # s of plant time integrated at most in one SYNC (free running)
NOTIFIER_CYCLE = 0.1  # s the receive thread blocks at most, hence the longest wait for it at stop
MONITOR_CYCLE = 0.005  # s between two checks of the consumer heartbeats


class TrafficAccount(can.Listener):
    """Counts frames of COB-IDs that no emulated node uses (a babbling node, a foreign network)."""

    def __init__(self, known: set[int], counters: EmulatorCounters) -> None:
        self.known, self.counters = known, counters

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_error_frame or msg.arbitration_id not in self.known:
            self.counters.unknown_cob_id += 1


class DriveBus:
    """The emulated drives and the plant they share; its EmulatorControl (served on the control
    socket when [emulator] names one) and the fault-injection API."""

    def __init__(self, plant: Plant, bus: can.BusABC, view: BusView, settings: EmulatorOptions, lockstep: bool,
                 substeps: int = 1, clock: Callable[[], float] = time.monotonic) -> None:
        self.plant = plant
        self.lockstep = lockstep
        self.substeps = substeps
        self.clock = clock
        self.lock = threading.RLock()
        self.counters = EmulatorCounters()
        self.faults = list(settings.faults)
        self.control_path = settings.control
        self.control: ControlServer | None = None
        self._scheduled: list[CanFault] = []
        self._samples = 0
        self._dt: float | None = None
        self._hold = True  # the next SYNC reports without stepping
        self._last_sync: float | None = None
        self._carry = 0.0
        parameters = {d.node_id: d.objects() for d in settings.drives}
        self._known: set[int] = set()
        self._monitor: threading.Thread | None = None
        self._monitor_stop = threading.Event()
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
        self.drives = [EmulatedDrive(axis, nid, view.eds, self.network, self, self.counters, parameters.get(nid, {}))
                       for axis, nid in enumerate(view.node_ids)]
        self._known |= self._known_ids()
        self.network.listeners.append(TrafficAccount(self._known, self.counters))
        for fault in self.faults:
            if fault.kind in FROM_BOOT:
                self.inject(fault)

    def _known_ids(self) -> set[int]:
        known = {NMT_ID, SYNC_ID, *LSS_IDS}
        for d in self.drives:
            nid = d.node.id
            known |= {EMCY_BASE + nid, SDO_RESPONSE_BASE + nid, SDO_REQUEST_BASE + nid, HEARTBEAT_BASE + nid}
            od = d.node.object_dictionary  # the PDOs' COB-IDs: the communication objects 0x1400..0x19FF
            known |= {od[i][1].default & COB_ID_MASK for i in range(RPDO_COMMUNICATION, TPDO_MAPPING)
                      if i in od and 1 in od[i]}
        return known

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self) -> DriveBus:
        if self.control_path is not None:
            self.control = ControlServer(self.control_path, self).serve_in_thread()
        self.network.connect()
        self.network.subscribe(SYNC_ID, self._on_sync)
        for d in self.drives:
            d.boot()
        self._monitor_stop.clear()
        self._monitor = threading.Thread(target=self._watch_masters, name="can-heartbeat-consumer", daemon=True)
        self._monitor.start()
        return self

    def _watch_masters(self) -> None:
        while not self._monitor_stop.wait(MONITOR_CYCLE):
            now = time.monotonic()
            for d in self.drives:
                if d.check_master(now):
                    self.counters.master_heartbeat_lost += 1

    def stop(self) -> None:
        if self.control is not None:
            self.control.close()
            self.control = None
        if self._monitor is not None:
            self._monitor_stop.set()
            self._monitor.join()
            self._monitor = None
        for d in self.drives:
            d.node.nmt.stop_heartbeat()
            d.cancel_delayed()
        self.network.disconnect()

    def __enter__(self) -> DriveBus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- hooks the drives call (Plant402Hooks) ------------------------------------------------------
    def q(self, axis: int) -> tuple[float, float]:
        return self.plant.q[axis], self.plant.qdot[axis]

    # -- EmulatorControl (the control socket) ------------------------------------------------
    def start_pass(self, iteration: int) -> None:
        """Pass ``iteration`` starts: pass time 0, the disturbance by pass index, its faults armed."""
        with self.lock:
            self.plant.act_in_pass(iteration)
            self.plant.t = 0.0
            self._samples = 0
            self._scheduled = [f for f in self.faults if f.iteration == iteration and f.kind not in FROM_BOOT]

    def end_pass(self) -> None:
        """The pass's faults not yet due never come; those injected last to the end of the run
        (a drive gone silent or in Fault stays so)."""
        with self.lock:
            self._scheduled = []

    def place(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> bool:
        """The ideal reset: the plant at (q, qdot), reported by the next SYNC without a step."""
        if len(q) != len(self.drives) or len(qdot) != len(self.drives):
            raise ValueError(f"place: {len(self.drives)} axes, got q of {len(q)} and qdot of {len(qdot)}")
        with self.lock:
            self.plant.set_state(q, qdot, 0.0)
            self._hold = True
        return True

    def period_changed(self) -> None:
        self._dt = None

    def heartbeat_consumed(self, cob_id: int) -> None:
        self._known.add(cob_id)  # the master's heartbeat is traffic of this network

    def inject(self, fault: CanFault) -> None:
        """Activate a fault now (the control API; scheduled faults from the config come here too)."""
        with self.lock:
            d = self.drives[fault.axis]
            if fault.kind == "drop-tpdo":
                d.drop_tpdo = True
            elif fault.kind == "delay-tpdo":
                d.delay_tpdo = fault.delay
            elif fault.kind == "emcy":
                d.error_code = fault.code
                d.node.emcy.send(fault.code, GENERIC_ERROR_BIT)
            elif fault.kind == "drive-fault":
                d.fault(fault.code)
            elif fault.kind in ("silent", "no-heartbeat"):
                d.node.nmt.stop_heartbeat()
                d.tx.silent = fault.kind == "silent"
            elif fault.kind == "refuse-enable":
                d.machine.refuse_enable = True
            elif fault.kind == "early-pdo":
                d.early_pdo = True
            elif fault.kind == "no-master-monitoring":
                d.no_master_monitoring = True
            log.info("fault injected on node %d: %s", d.node.id, fault.kind)

    # -- SYNC ------------------------------------------------------------------------------------
    def sample_time(self) -> float:
        """The drives' interpolation period 0x60C2 as the master set it (all must agree)."""
        if self._dt is None:
            periods = [d.value(INTERPOLATION_PERIOD, 1) * 10.0 ** d.value(INTERPOLATION_PERIOD, 2)
                       for d in self.drives]
            if len(set(periods)) != 1:
                log.error("drives disagree on 0x60C2 (%s); using the first", sorted(set(periods)))
            self._dt = periods[0]
        return self._dt

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) > 1:
            self.counters.wrong_dlc += 1
            return
        with self.lock:
            self.counters.syncs += 1
            if self.lockstep:
                for d in self.drives:
                    d.apply_pending()
                if self._hold:
                    self._hold = False
                else:
                    self._step(1)
            else:
                self._follow_wall_clock()
                for d in self.drives:
                    d.apply_pending()
            if self._scheduled:
                due = [f for f in self._scheduled if f.sample <= self._samples]
                self._scheduled = [f for f in self._scheduled if f not in due]
                for f in due:
                    self.inject(f)
            self._samples += 1
            for d in self.drives:
                d.send_sync_tpdos()

    def _follow_wall_clock(self) -> None:
        now = self.clock()
        if self._hold or self._last_sync is None:
            self._hold, self._last_sync, self._carry = False, now, 0.0
            return
        dt = self.sample_time()
        elapsed = now - self._last_sync + self._carry
        n = int(elapsed / dt + 1e-9)  # 2.5 ms + 0.5 ms carried is 3 samples, not 2.9999...
        self._carry, self._last_sync = elapsed - n * dt, now
        limit = int(MAX_CATCH_UP / dt)
        if n > limit:
            self.counters.dropped_catch_up += n - limit
            n = limit
        self._step(n)

    def _step(self, samples: int) -> None:
        dt = self.sample_time()
        tau = tuple(d.torque for d in self.drives)
        try:
            for _ in range(samples):
                self.plant.step(tau, dt, self.substeps)
        except (ValueError, OverflowError, ZeroDivisionError):
            # an unstable loop drove the state to inf: a real drive trips long before
            nan = (float("nan"),) * len(self.drives)
            self.plant.set_state(nan, nan, self.plant.t)
            for d in self.drives:
                d.fault()


def create_emulator(info: EmulatorInfo[PlantSpec], bus: can.BusABC,
                    clock: Callable[[], float] = time.monotonic) -> DriveBus:
    """The emulated drives for the description's plant on ``bus`` (not started)."""
    view, settings = parse_bus_view(info)
    spec = info.plant
    if not spec.scenario.is_ideal:
        log.warning("plant.scenario is not modelled by the CAN emulator: the wire's quantisation is its imperfection")
    plant = plant_for(spec)
    return DriveBus(plant, bus, view, settings, settings.lockstep(info.hardware), spec.substeps, clock)


def control(info: EmulatorInfo[PlantSpec]) -> ControlClient | None:
    """The client of ``[emulator] control``, None when it names none."""
    return connect(parse_bus_view(info)[1].control)


def serve(info: EmulatorInfo[PlantSpec], endpoint: str | None) -> int:
    """``railc-hil sim-plant can --wire INTERFACE:CHANNEL``: serve until SIGTERM / SIGINT."""
    interface, sep, channel = (endpoint or "").partition(":")
    if not (sep and interface and channel):
        raise BackendError(f"--wire: expected INTERFACE:CHANNEL (e.g. socketcan:vcan0), got {endpoint!r}")
    view, settings = parse_bus_view(info)
    kwargs = {"interface": interface, "channel": channel}
    if view.bitrate is not None:
        kwargs["bitrate"] = view.bitrate
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        raise BackendError(f"--wire: cannot open {endpoint}: {exc}") from exc
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    emulator = create_emulator(info, bus)
    with emulator:
        mode = "lockstep" if emulator.lockstep else "free running"
        control = f", control {settings.control}" if settings.control is not None else ""
        print(f"sim-plant: CiA 402 drives, nodes {', '.join(map(str, view.node_ids))}, on {endpoint} "
              f"({mode}{control})", flush=True)
        while not stop.wait(0.5):
            pass
    states = ", ".join(f"node {d.node.id} {d.machine.state.name}" for d in emulator.drives)
    log.warning("sim-plant stopped: %s; drives: %s", emulator.counters, states)
    return 0
