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
quick stop to all (RPDO and SYNC), then disable voltage to each (SDO, confirmed). Between passes
(``hold``) nothing is sent: in cyclic synchronous torque a drive keeps its last target torque.
A bus that refuses a frame is CommunicationLost; open and enable fail with the AxisError of
drivers/canopen/drive.py. Nothing here knows of a plant emulator: it has its own side channel.
"""

from __future__ import annotations

import logging
import threading
import time

import can
import canopen
from canopen.profiles.p402 import State402

from drivers.canopen import integrity
from drivers.canopen.bus import log_bus_load, open_bus, resolve_channel
from drivers.canopen.capture import BusCapture
from drivers.canopen.drive import Drive
from drivers.canopen.options import CanOptions, parse_options
from drivers.canopen.pdo import CommandPdo, Counters, CyclicFeedback, is_sync
from drivers.canopen.profile import (
    CW_ENABLE_OPERATION,
    CW_QUICK_STOP,
    EMCY_BASE,
    HEARTBEAT_BASE,
    HEARTBEAT_OPERATIONAL,
    LSS_IDS,
    NMT_ID,
    NMT_PRE_OPERATIONAL,
    NMT_RESET_COMMUNICATION,
    NMT_START,
    SDO_REQUEST_BASE,
    SDO_RESPONSE_BASE,
    STATUSWORD,
    SW_FAULT_BIT,
    SW_OPERATION_ENABLED,
    SYNC_ID,
)
from drivers.canopen.scale import AxisScale
from railc_hil.hal.axes import AxisFault, AxisGroup, AxisState, AxisStatus, CommandMode
from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.errors import CommunicationLost, DriveMismatch

log = logging.getLogger(__name__)

READY, ENABLED = AxisStatus.READY, AxisStatus.READY | AxisStatus.ENABLED
FIRST_FEEDBACK_TIMEOUT = 1.0  # s for the TPDOs of the SYNC at open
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

    def __init__(self, info: HardwareInfo, options: CanOptions) -> None:
        super().__init__()
        self.n_axes = len(options.node_ids)
        self.names = info.joint_names
        self.options = options
        self.settings = resolve_channel(options)
        self.sample_time = info.sample_time
        self.deadline = options.deadline(info)
        self.command_limits = info.command_limits
        self.counters = Counters()  # over the group's life, across re-opens
        self.feedback = CyclicFeedback(self.n_axes, self.counters, self._on_statusword)
        self.network: canopen.Network | None = None
        self._heartbeat: can.broadcastmanager.CyclicSendTaskABC | None = None
        self.drives: list[Drive] = []
        self.scales: list[AxisScale] = []
        self._faults_lock = threading.Lock()
        self.capture = BusCapture(options.capture) if options.capture is not None else None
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
        self.drives[axis].node.tpdo_values[STATUSWORD] = word
        enabled = word & SW_OPERATION_ENABLED[0] == SW_OPERATION_ENABLED[1]
        self._status[axis] = ENABLED if enabled else READY
        self._status_tuple = tuple(self._status)
        if word & SW_FAULT_BIT:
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
        # a capture needs our own frames back in bus order (the heartbeat is the kernel's on SocketCAN)
        settings = self.settings if self.capture is None else {**self.settings, "receive_own_messages": True}
        bus = open_bus(settings)
        self._echo = integrity.echoes_own_frames(settings)  # our own SYNCs come back too
        network = canopen.Network(bus)
        network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
        account = TrafficAccount(self.feedback)
        network.listeners.append(account)
        if self.capture is not None:
            log.info("capturing CAN traffic to %s", self.capture.start())
            network.listeners.append(self.capture)
        self.network, self._account = network, account
        try:
            self.drives = [Drive(name, nid, self.options.eds, network, self.options.sdo_timeout,
                                 self.options.state_timeout) for name, nid in zip(self.names, self.options.node_ids)]
            self._expect_traffic(account)
            network.connect()
            self._boot()
            self._configure_drives()
            self._start(network)
        except can.CanError as exc:
            self._shutdown_network()
            raise CommunicationLost(f"CAN {self.settings['interface']}:{self.settings['channel']}: {exc}") from exc
        except BaseException:
            self._shutdown_network()
            raise

    def _expect_traffic(self, account: TrafficAccount) -> None:
        """The COB-IDs of this network, including our own (udp_multicast echoes them back)."""
        for cid in (NMT_ID, SYNC_ID, *LSS_IDS):
            account.expect(cid, None)
        account.expect(HEARTBEAT_BASE + self.options.master_node_id, 1)  # our heartbeat
        for d in self.drives:
            nid = d.node_id
            account.expect(EMCY_BASE + nid, 8)
            account.expect(HEARTBEAT_BASE + nid, 1)  # heartbeat / boot-up
            account.expect(SDO_RESPONSE_BASE + nid, 8)
            account.expect(SDO_REQUEST_BASE + nid, 8)  # ours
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
                where = f"{self.settings['interface']}:{self.settings['channel']}"
                raise CommunicationLost(f"{d.label}: no boot-up message within {self.options.boot_timeout:g} s of NMT "
                                        f"reset communication on {where}")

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
                raise DriveMismatch(f"limits.command: {exc}") from exc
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
            self._on_statusword(axis, d.read(STATUSWORD))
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
            raise CommunicationLost("no TPDOs after the first SYNC following NMT start (check node ids, the PDO "
                                    f"mapping and the bus): {self.counters.summary()}")

    def _start_heartbeat(self, bus: can.BusABC) -> None:
        """Our heartbeat, which the drives' 0x1016 consumers watch: a periodic task of python-can
        (SocketCAN: the kernel's broadcast manager, bound to our socket; else a thread of this
        process), so it stops when this process dies or the bus is shut down, and every drive
        then takes its 0x6007 reaction within master_heartbeat_timeout."""
        beat = can.Message(arbitration_id=HEARTBEAT_BASE + self.options.master_node_id,
                           data=bytes([HEARTBEAT_OPERATIONAL]), is_extended_id=False)
        try:
            self._heartbeat = bus.send_periodic(beat, self.options.master_heartbeat_period)
        except can.CanError as exc:
            raise CommunicationLost(f"cannot start the master heartbeat (COB-ID 0x{beat.arbitration_id:03X}): "
                                    f"{exc}") from exc

    def _stop_heartbeat(self) -> None:
        task, self._heartbeat = self._heartbeat, None
        if task is not None:
            try:
                task.stop()
            except can.CanError as exc:
                log.error("close: master heartbeat not stopped cleanly: %s", exc)

    def _sync_and_wait(self) -> bool:
        """A SYNC outside the loop (at open), with time to answer."""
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
                self._on_statusword(axis, d.node.tpdo_values[STATUSWORD])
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
        except CommunicationLost as exc:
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
        if self.capture is not None:
            self.capture.stop()

    # -- integrity (drivers/canopen/integrity.py) ------------------------------------------------
    def _foreign_syncs(self) -> int:
        c = self.counters
        return max(0, c.syncs_seen - (c.syncs_sent if self._echo else 0))

    def _suspect(self) -> int:
        return self.counters.duplicate_pdos + self._foreign_syncs()

    def _check_watched(self, then: str) -> None:
        changed = [c for d, before in zip(self.drives, self._watched) for c in integrity.changes(d, before)]
        if changed:
            raise DriveMismatch(f"CAN integrity: {'; '.join(changed)} since the drives were configured: {then}")

    def bus_counters(self) -> dict[str, int]:
        found = {k: v for k, v in vars(self.counters).items()}
        found["foreign_syncs"] = self._foreign_syncs()
        found["stray_sdo_responses"] = sum(d.node.sdo.stray for d in self.drives)
        if self.network is not None:
            found |= {f"frames_{kind}": n for kind, n in self._account.frames.items()}
        return found


    # -- cyclic --------------------------------------------------------------------------------
    def _cycle(self) -> None:
        self.feedback.start_cycle()
        self._sync_time = time.monotonic()
        self.counters.syncs_sent += 1  # before it leaves: on a bus that echoes it, the echo may come back first
        try:
            with self._send_lock:
                self._bus_send(self._sync)
        except can.CanError as exc:
            raise CommunicationLost(f"SYNC not sent: {exc}") from exc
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
            raise CommunicationLost(f"CAN integrity: {suspect} suspect frames this pass (duplicate TPDOs "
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
        try:
            with self._send_lock:
                for msg, data in zip(self._frames, payloads):
                    msg.data = bytearray(data)
                    msg.dlc = len(data)
                    self._bus_send(msg)
        except can.CanError as exc:
            raise CommunicationLost(f"RPDO not sent: {exc}") from exc

    def _hold(self) -> None:
        """Nothing to send: without SYNCs each drive keeps its last target torque. The pass just
        completed is trusted only if the watched objects are as configured (else it is aborted
        and nothing is learned from it); the next pass counts its suspect frames afresh."""
        self._check_watched("the pass is not trusted")
        self._suspect_base = self._suspect()


    # -- inspection (railc-hil probe) -----------------------------------------------------------
    def identify(self) -> list[dict]:
        """Each drive's device type (0x1000), identity (0x1018) and CiA 402 state (0x6041), over SDO."""
        found = super().identify()
        for entry, drive in zip(found, self.drives):
            vendor, product, revision, serial = (drive.read(0x1018, sub) for sub in range(1, 5))
            word = drive.read(0x6041)
            state = next((name for name, (mask, value) in State402.SW_MASK.items() if word & mask == value), "?")
            entry.update(name=drive.name, node_id=drive.node.id, device_type=f"0x{drive.read(0x1000):08X}",
                         vendor_id=f"0x{vendor:08X}", product_code=f"0x{product:08X}", revision=f"0x{revision:08X}",
                         serial_number=f"0x{serial:08X}", statusword=f"0x{word:04X}", state=state)
        return found


def create(info: HardwareInfo) -> Cia402Axes:
    return Cia402Axes(info, parse_options(info))
