"""Entry point ``can``: three CiA 402 drives in cyclic synchronous torque over one CAN bus.

Open: NMT reset communication and boot-up of every node, SDO checks and settings (device type,
0x6502 includes CST, 0x60C2 = the loop period, 0x6060 = 10 confirmed by 0x6061, the EDS's PDO
mapping, heartbeat producer time, and the loss-of-master reaction: 0x6007 abort connection option
and 0x1016 consumer heartbeat time, read back), the conversion factors read from each drive, the
bus load of the cycle logged, our own heartbeat started (python-can's periodic send, so it dies
with this process or its bus), NMT start, and a first SYNC that must bring every TPDO back. Enable: the 402
state machine to Operation enabled. Per cycle: ``cycle`` sends SYNC; ``read`` waits for the SYNC
TPDOs of all axes up to a deadline (else the sample is not fresh, which the supervisor turns
into a stale-feedback abort); ``write`` sends one RPDO per axis. EMCY, a lost heartbeat and the
statusword's fault bit (or leaving Operation enabled) become per-axis faults; disable sends a
quick stop to all (RPDO and SYNC), then disable voltage to each (SDO, confirmed).
"""

from __future__ import annotations

import logging
import threading
import time

import can
import canopen

from drivers.canopen import integrity
from drivers.canopen.bus import log_bus_load, open_bus, resolve_channel
from drivers.canopen.drive import Drive
from drivers.canopen.options import CanOptions, parse_options
from drivers.canopen.pdo import CommandPdo, Counters, CyclicFeedback, is_sync
from drivers.canopen.scale import AxisScale
from railc_hil.app.config import Config
from railc_hil.hal.axes import AxisFault, AxisGroup, AxisState, AxisStatus, CommandMode, Phase
from railc_hil.hal.registry import BackendError
from railc_hil.runtime.safety import AXES, PassAborted

log = logging.getLogger(__name__)

SYNC_ID, NMT_ID = 0x080, 0x000
CW_ENABLE_OPERATION, CW_QUICK_STOP = 0x0F, 0x02
NMT_START, NMT_PRE_OPERATIONAL, NMT_RESET_COMMUNICATION = 0x01, 0x80, 0x82
MASTER_OPERATIONAL = 0x05  # the NMT state our heartbeat reports
OPERATION_ENABLED = (0x6F, 0x27)  # statusword mask, value
FAULT_BIT = 0x08
READY, ENABLED = AxisStatus.READY, AxisStatus.READY | AxisStatus.ENABLED
FIRST_FEEDBACK_TIMEOUT = 1.0  # s for the TPDOs of a SYNC outside the loop (open, ideal reset)
NOTIFIER_CYCLE = 0.1  # s the receive thread blocks at most, hence the longest wait for it at close


# CANopen function codes (COB-ID bits 7-10) as counter names; 0x080 is SYNC, 0x081-0x0FF EMCY
FRAME_KINDS = ("nmt", "sync_emcy", "time", "tpdo", "rpdo", "tpdo", "rpdo", "tpdo", "rpdo", "tpdo", "rpdo",
               "sdo_response", "sdo_request", "other", "heartbeat", "other")


class TrafficAccount(can.Listener):
    """Every received frame is either expected (by COB-ID, with its length) or counted, so
    malformed traffic is survived and visible rather than silently mixed in."""

    def __init__(self, feedback: CyclicFeedback) -> None:
        self.feedback = feedback
        self.counters = feedback.counters
        self.lengths: dict[int, int | None] = {}  # COB-ID -> expected DLC (None: any)
        self.tpdo_ids: set[int] = set()
        self.frames = dict.fromkeys(FRAME_KINDS, 0)  # received frames by CANopen function code

    def expect(self, cob_id: int, dlc: int | None) -> None:
        self.lengths[cob_id] = dlc

    def on_message_received(self, msg: can.Message) -> None:
        cid = msg.arbitration_id
        self.frames[FRAME_KINDS[cid >> 7 & 0xF]] += 1
        if cid == SYNC_ID:
            self.counters.syncs_seen += 1
        if msg.is_extended_id or msg.is_error_frame or cid not in self.lengths:
            self.counters.unknown_cob_id += 1
        elif cid in self.tpdo_ids and not self.feedback.armed:
            self.counters.pdo_before_configuration += 1
        elif (dlc := self.lengths[cid]) is not None and msg.dlc != dlc:
            self.counters.wrong_dlc += 1


class Cia402Axes(AxisGroup):
    command_mode = CommandMode.TORQUE

    def __init__(self, config: Config, options: CanOptions) -> None:
        super().__init__()
        self.n_axes = len(options.node_ids)
        self.names = AXES[: self.n_axes]
        self.options = options
        self.settings = resolve_channel(options)
        self.sample_time = config.timing.sample_time
        self.deadline = options.deadline(config)
        self.command_limits = tuple(config.limits.command)
        self.counters = Counters()  # over the group's life, across re-opens
        self.feedback = CyclicFeedback(self.n_axes, self.counters, self._on_statusword)
        self.network: canopen.Network | None = None
        self._heartbeat: can.broadcastmanager.CyclicSendTaskABC | None = None
        self.drives: list[Drive] = []
        self.scales: list[AxisScale] = []
        self._faults_lock = threading.Lock()
        self._reset_faults()
        self._watched: list[integrity.Snapshot] = []
        self._echo, self._suspect_base = False, 0

    # -- faults and status, updated from the receive thread ------------------------------------
    def _reset_faults(self) -> None:
        self._fault_bits = [0] * self.n_axes
        self._faults = (AxisFault.NONE,) * self.n_axes
        self._status = [AxisStatus.NONE] * self.n_axes
        self._status_tuple = tuple(self._status)
        self._enabled = False

    def _raise_fault(self, axis: int, flag: AxisFault, why: str) -> None:
        with self._faults_lock:
            if self._fault_bits[axis] & flag:
                return
            self._fault_bits[axis] |= flag
            self._faults = tuple(AxisFault(b) for b in self._fault_bits)
        log.error("%s: %s", self.drives[axis].label, why)

    def _on_statusword(self, axis: int, word: int) -> None:
        self.drives[axis].node.tpdo_values[0x6041] = word
        enabled = word & OPERATION_ENABLED[0] == OPERATION_ENABLED[1]
        self._status[axis] = ENABLED if enabled else READY
        self._status_tuple = tuple(self._status)
        if word & FAULT_BIT:
            self._raise_fault(axis, AxisFault.DRIVE, f"statusword 0x{word:04X} reports a fault")
        elif self._enabled and not enabled:
            self._raise_fault(axis, AxisFault.DRIVE, f"statusword 0x{word:04X}: left Operation enabled")

    def _on_emcy(self, axis: int, error: canopen.emcy.EmcyError) -> None:
        if error.code & 0xFF00 == 0:  # error reset / no error
            return
        self.counters.emergencies += 1
        self._raise_fault(axis, AxisFault.EMERGENCY, f"EMCY {error}")

    # -- lifecycle -----------------------------------------------------------------------------
    def _open(self) -> None:
        self._reset_faults()
        self.feedback = CyclicFeedback(self.n_axes, self.counters, self._on_statusword)
        bus = open_bus(self.settings)
        network = canopen.Network(bus)
        network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
        account = TrafficAccount(self.feedback)
        network.listeners.append(account)
        self.network, self._account = network, account
        self._echo = integrity.echoes_own_frames(self.settings)
        try:
            self.drives = [Drive(name, nid, self.options.eds, network, self.options.sdo_timeout,
                                 self.options.state_timeout) for name, nid in zip(self.names, self.options.node_ids)]
            self._expect_traffic(account)
            network.connect()
            self._boot()
            self._configure_drives()
            self._start(network)
        except BaseException:
            self._shutdown_network()
            raise

    def _expect_traffic(self, account: TrafficAccount) -> None:
        """The COB-IDs of this network, including our own (udp_multicast echoes them back)."""
        for cid in (NMT_ID, SYNC_ID, 0x7E4, 0x7E5):  # NMT, SYNC, LSS
            account.expect(cid, None)
        account.expect(0x700 + self.options.master_node_id, 1)  # our heartbeat
        for d in self.drives:
            nid = d.node_id
            account.expect(0x080 + nid, 8)  # EMCY
            account.expect(0x700 + nid, 1)  # heartbeat / boot-up
            account.expect(0x580 + nid, 8)  # SDO response
            account.expect(0x600 + nid, 8)  # SDO request (ours)
            for pdo in d.tpdos():
                account.expect(pdo.cob_id, len(pdo.data))
                account.tpdo_ids.add(pdo.cob_id)
            account.expect(d.rpdo().cob_id, len(d.rpdo().data))

    def _boot(self) -> None:
        assert self.network is not None
        for d in self.drives:
            d.booted.clear()
        self.network.send_message(NMT_ID, bytes([NMT_RESET_COMMUNICATION, 0]))
        deadline = time.monotonic() + self.options.boot_timeout
        for d in self.drives:
            if not d.booted.wait(max(0.0, deadline - time.monotonic())):
                raise BackendError(f"{d.label}: no boot-up message within {self.options.boot_timeout:g} s of NMT "
                                   f"reset communication on {self.settings['interface']}:{self.settings['channel']}")

    def _configure_drives(self) -> None:
        for d in self.drives:
            d.check_profile()
            d.set_cycle(self.sample_time)
            d.set_torque_mode()
            d.write_mapping()
            d.set_heartbeat(self.options.heartbeat_period)
            d.set_master_monitoring(self.options.consumer_heartbeat(), self.options.abort_connection_option)
        self.scales = [d.scale() for d in self.drives]
        for d, scale, limit in zip(self.drives, self.scales, self.command_limits):
            try:
                needed = abs(scale.permille(d.label, limit))
            except ValueError as exc:
                raise BackendError(f"limits.command: {exc}") from exc
            if needed > scale.max_permille:
                log.warning("%s: limits.command %g needs %d x 0.1 %% of rated torque, above the drive's max torque "
                            "0x6072 = %d: the drive saturates first", d.label, limit, needed, scale.max_permille)
        self._watched = [integrity.snapshot(d) for d in self.drives]  # compared before enable and after passes
        self._si = [s.si_per_increment for s in self.scales]
        self._commands = [CommandPdo(d.rpdo()) for d in self.drives]
        dlcs = [0] + [len(d.rpdo().data) for d in self.drives]
        dlcs += [len(p.data) for d in self.drives for p in d.tpdos() if is_sync(p)]
        self.load = log_bus_load(dlcs, 1.0 / self.sample_time, self.settings)

    def _start(self, network: canopen.Network) -> None:
        for axis, d in enumerate(self.drives):
            for pdo in d.tpdos():
                network.subscribe(pdo.cob_id, self.feedback.handler(axis, pdo))
            d.node.emcy.add_callback(lambda error, axis=axis: self._on_emcy(axis, error))
            self._on_statusword(axis, d.read(0x6041))
        self._frames = [can.Message(arbitration_id=c.cob_id, data=c.encode(CW_ENABLE_OPERATION, 0),
                                    is_extended_id=False) for c in self._commands]
        self._sync = can.Message(arbitration_id=SYNC_ID, data=b"", is_extended_id=False)
        self._bus_send = network.bus.send
        self._send_lock = network.send_lock
        self._start_heartbeat(network.bus)
        self.feedback.armed = True
        network.send_message(NMT_ID, bytes([NMT_START, 0]))
        now = time.monotonic()
        for d in self.drives:
            d.last_heartbeat = max(d.last_heartbeat, now)
        self._t0 = now
        if not self._sync_and_wait():
            raise BackendError("no TPDOs after the first SYNC following NMT start (check node ids, the PDO "
                               f"mapping and the bus): {self.counters.summary()}")

    def _start_heartbeat(self, bus: can.BusABC) -> None:
        """Our heartbeat, which the drives' 0x1016 consumers watch: a periodic task of python-can
        (SocketCAN: the kernel's broadcast manager, bound to our socket; else a thread of this
        process), so it stops when this process dies or the bus is shut down, and every drive
        then takes its 0x6007 reaction within master_heartbeat_timeout."""
        beat = can.Message(arbitration_id=0x700 + self.options.master_node_id, data=bytes([MASTER_OPERATIONAL]),
                           is_extended_id=False)
        try:
            self._heartbeat = bus.send_periodic(beat, self.options.master_heartbeat_period)
        except can.CanError as exc:
            raise BackendError(f"cannot start the master heartbeat (COB-ID 0x{beat.arbitration_id:03X}): "
                               f"{exc}") from exc

    def _stop_heartbeat(self) -> None:
        task, self._heartbeat = self._heartbeat, None
        if task is not None:
            try:
                task.stop()
            except can.CanError as exc:
                log.error("close: master heartbeat not stopped cleanly: %s", exc)

    def _sync_and_wait(self) -> bool:
        """A SYNC outside the loop (at open, after an ideal reset), with time to answer."""
        self._cycle()
        self._awaiting = False
        return self.feedback.wait_until(self._sync_time + max(self.deadline, FIRST_FEEDBACK_TIMEOUT))

    def _enable(self) -> None:
        self._check_watched("not enabling")
        self._suspect_base = self._suspect()
        try:
            self._reset_faults()
            for axis, d in enumerate(self.drives):
                d.enable()
                self._on_statusword(axis, d.node.tpdo_values[0x6041])
        except BaseException:
            # every drive, not only those that got there: the one that timed out may have
            # reached SWITCHED ON or OPERATION ENABLED just after its deadline
            for d in self.drives:
                d.quick_stop_and_disable()
            raise
        self._enabled = True

    def _disable(self) -> None:
        self._enabled = False
        if self.network is None:
            return
        try:  # quick stop on every drive at once: RPDO, made effective by one more SYNC
            self._send_frames([c.encode(CW_QUICK_STOP, 0) for c in self._commands])
            self._cycle()
        except can.CanError as exc:
            log.error("disable: quick-stop RPDOs not sent: %s", exc)
        for d in self.drives:
            d.quick_stop_and_disable()

    def _close(self) -> None:
        if self.network is not None:
            try:
                self.network.send_message(NMT_ID, bytes([NMT_PRE_OPERATIONAL, 0]))
            except can.CanError as exc:
                log.error("close: NMT pre-operational not sent: %s", exc)
            log.info("CAN traffic: %s", self.counters.summary())
        self._shutdown_network()

    def _shutdown_network(self) -> None:
        self.feedback.armed = False
        self._stop_heartbeat()
        if self.network is not None:
            network, self.network = self.network, None
            network.disconnect()

    # -- integrity (drivers/canopen/integrity.py) ------------------------------------------------
    def _foreign_syncs(self) -> int:
        c = self.counters
        return max(0, c.syncs_seen - (c.syncs_sent if self._echo else 0))

    def _suspect(self) -> int:
        return self.counters.duplicate_pdos + self._foreign_syncs()

    def _check_watched(self, then: str) -> None:
        changed = [c for d, before in zip(self.drives, self._watched) for c in integrity.changes(d, before)]
        if changed:
            raise BackendError(f"CAN integrity: {'; '.join(changed)} since the drives were configured: {then}")

    def bus_counters(self) -> dict[str, int]:
        found = {k: v for k, v in vars(self.counters).items()}
        found["foreign_syncs"] = self._foreign_syncs()
        found["stray_sdo_responses"] = sum(d.node.sdo.stray for d in self.drives)
        if self.network is not None:
            found |= {f"frames_{kind}": n for kind, n in self._account.frames.items()}
        return found

    def end_pass(self) -> None:
        """After a pass that ran (not on the abort path, which has disabled first): the watched
        objects must be as configured, else the pass is aborted and nothing learned from it."""
        if self.phase is Phase.ENABLED:
            try:
                self._check_watched("the pass is not trusted")
            except BackendError as exc:
                raise PassAborted(str(exc)) from exc
        self._suspect_base = self._suspect()

    # -- cyclic --------------------------------------------------------------------------------
    def _cycle(self) -> None:
        self.feedback.start_cycle()
        self._sync_time = time.monotonic()
        self.counters.syncs_sent += 1  # before it leaves: on a bus that echoes it, the echo may come back first
        with self._send_lock:
            self._bus_send(self._sync)
        self._awaiting = True

    def _read(self) -> AxisState:
        fb = self.feedback
        fresh = True
        if self._awaiting:
            self._awaiting = False
            fresh = fb.wait_until(self._sync_time + self.deadline)
            if not fresh:
                self.counters.stale_cycles += 1
        if self._enabled and (suspect := self._suspect() - self._suspect_base) > self.options.suspect_frames:
            raise PassAborted(f"CAN integrity: {suspect} suspect frames this pass (duplicate TPDOs "
                              f"{self.counters.duplicate_pdos}, foreign SYNCs {self._foreign_syncs()} in all), more "
                              f"than backend.options.suspect_frames = {self.options.suspect_frames}: the feedback "
                              "can no longer be trusted")
        now = time.monotonic()
        for axis, d in enumerate(self.drives):
            if now - d.last_heartbeat > self.options.heartbeat_timeout:
                self._raise_fault(axis, AxisFault.COMMUNICATION,
                                  f"no heartbeat for {now - d.last_heartbeat:.3f} s "
                                  f"(timeout {self.options.heartbeat_timeout:g} s)")
        si = self._si
        return AxisState(
            self._sync_time - self._t0,
            tuple([p * s for p, s in zip(fb.position, si)]),
            tuple([v * s for v, s in zip(fb.velocity, si)]),
            self._faults,
            self._status_tuple,
            fresh,
        )

    def _write(self, command: tuple[float, ...]) -> None:
        frames = []
        for name, c, scale, u in zip(self.names, self._commands, self.scales, command):
            frames.append(c.encode(CW_ENABLE_OPERATION, scale.permille(name, u)))
        self._send_frames(frames)

    def _send_frames(self, payloads: list[bytes]) -> None:
        with self._send_lock:
            for msg, data in zip(self._frames, payloads):
                msg.data = bytearray(data)
                msg.dlc = len(data)
                self._bus_send(msg)

    # -- the plant emulator's hooks ------------------------------------------------------------
    def prepare_pass(self, iteration: int) -> None:
        if self.options.emulator_hooks:
            for d in self.drives:
                d.emulator_pass(iteration)

    def ideal_reset(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> bool:
        """With emulator_hooks: place the emulated plant at (q, qdot), then one SYNC, which the
        emulator answers with the new state without stepping (so tick 0 reads it)."""
        if not self.options.emulator_hooks:
            return False
        for d, x, v in zip(self.drives, q, qdot):
            d.emulator_state(x, v)
        if not self._sync_and_wait():
            raise PassAborted(f"ideal reset: no feedback within {FIRST_FEEDBACK_TIMEOUT:g} s of the SYNC after it")
        return True


def create(config: Config) -> Cia402Axes:
    return Cia402Axes(config, parse_options(config))
