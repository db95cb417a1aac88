"""One emulated DCS303 on CAN: canopen's LocalNode (SDO server, NMT, heartbeat, EMCY) wearing
the EDS, plus what LocalNode lacks: the CiA 402 state machine, TPDOs on SYNC and on change,
RPDO reception, the loss-of-master reaction (0x1016 consumer heartbeat, 0x6007 abort connection
option code), and its sensors and power stage in the drive's own units.

The drive converts with the factor objects of its own object dictionary (commissioned at boot,
read-only on CAN), never with the driver's numbers: both sides convert independently.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import can
import canopen
from canopen.objectdictionary import ODVariable, datatypes
from canopen.sdo import SdoAbortedError

from sim_backend.canopen.profile import (
    ABORT_CONNECTION,
    ABORT_NO_OBJECT,
    ABORT_NOT_MAPPABLE,
    ABORT_PDO_TOO_LONG,
    ABORT_RANGE,
    COB_ID_INVALID,
    COB_ID_MASK,
    COMMUNICATION_ERROR_BIT,
    COMMUNICATION_PARAMETERS,
    CONSUMER_HEARTBEAT,
    CONTROLWORD,
    CST,
    ENCODER_RESOLUTION,
    ERROR_CODE,
    FEED_CONSTANT,
    GEAR_RATIO,
    GENERIC_ERROR,
    HEARTBEAT_BASE,
    HEARTBEAT_ERROR,
    INTERPOLATION_PERIOD,
    MAPPING_OBJECTS,
    MAX_TORQUE,
    MODES_DISPLAY,
    MODES_OF_OPERATION,
    NMT_ENTER_PRE_OPERATIONAL,
    NMT_RESET_COMMUNICATION,
    NMT_RESET_NODE,
    POSITION_ACTUAL,
    RATED_TORQUE,
    RPDO_COMMUNICATION,
    RPDO_MAPPING,
    SDO_REQUEST_BASE,
    STATUSWORD,
    SUPPORTED_MODES,
    TARGET_TORQUE,
    TORQUE_ACTUAL,
    TPDO_COMMUNICATION,
    TPDO_MAPPING,
    VELOCITY_ACTUAL,
)
from sim_backend.canopen.state402 import State, StateMachine402

log = logging.getLogger(__name__)

INT32 = (-(2**31), 2**31 - 1)
POSITION_VELOCITY = [POSITION_ACTUAL, VELOCITY_ACTUAL]


@dataclass
class EmulatorCounters:
    syncs: int = 0
    unknown_cob_id: int = 0
    wrong_dlc: int = 0
    pdo_before_operational: int = 0  # RPDOs received outside NMT Operational (ignored)
    dropped_catch_up: int = 0  # free running: samples not integrated after a long silence
    master_heartbeat_lost: int = 0  # 0x1016 consumer timeouts (one per drive and loss)


@dataclass
class PdoLayout:
    cob_id: int
    trans_type: int
    codec: struct.Struct
    indices: list[int]


class Transmitter:
    """The node's transmit path, which the ``silent`` fault cuts (reception still works)."""

    def __init__(self, network: canopen.Network) -> None:
        self.network = network
        self.silent = False

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if not self.silent:
            self.network.send_message(can_id, data, remote)

    def send_periodic(self, *args, **kwargs):  # the heartbeat producer
        return self.network.send_periodic(*args, **kwargs)

    def send_frame(self, msg: can.Message) -> None:
        if not self.silent:
            with self.network.send_lock:
                self.network.bus.send(msg)


class Plant402Hooks(Protocol):
    """What a drive needs from the bus that holds the plant (sim_backend.canopen.drives)."""

    q: Callable[[int], tuple[float, float]]  # axis -> (position, velocity), SI
    period_changed: Callable[[], None]  # 0x60C2 written
    heartbeat_consumed: Callable[[int], None]  # 0x1016 names a producer: its COB-ID is known traffic
    lock: threading.RLock


class EmulatedDrive:
    def __init__(self, axis: int, node_id: int, eds: Path, network: canopen.Network, hooks: Plant402Hooks,
                 counters: EmulatorCounters, parameters: dict[tuple[int, int], int]) -> None:
        self.axis = axis
        self.hooks = hooks
        self.counters = counters
        od = canopen.import_od(str(eds), node_id)
        self.node = canopen.LocalNode(node_id, od)
        network.add_node(self.node)
        self.tx = Transmitter(network)
        self.node.sdo.network = self.node.emcy.network = self.node.nmt.network = self.tx
        self.network = network
        for (index, sub), value in parameters.items():
            self._store(index, sub, value)
        self.machine = StateMachine402()
        self.mode = 0
        self.error_code = 0
        self.target = 0  # latched target torque, 0.1 % of rated
        self.pending: tuple[int | None, int | None] | None = None  # RPDO (controlword, target) for the next SYNC
        self.drop_tpdo = False
        self.delay_tpdo = 0.0
        self.early_pdo = False
        self.no_master_monitoring = False  # fault injection: firmware without 0x1016 / 0x6007
        self.consumer: tuple[int, float] | None = None  # 0x1016.1: producer node id, timeout (s)
        self.master_seen: float | None = None  # time.monotonic() of its last heartbeat; None: not armed
        self._master_handler: tuple[int, Callable] | None = None
        self.tpdos: list[PdoLayout] = []
        self.rpdos: list[PdoLayout] = []
        self._last_event: dict[int, bytes] = {}
        self._timers: list[threading.Timer] = []  # delay-tpdo fault: frames still to go out
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.subscribe(0, self._on_nmt)  # after LocalNode's own NMT handler
        network.subscribe(SDO_REQUEST_BASE + node_id, self._on_sdo_request)
        self._rpdo_handlers: dict[int, Callable] = {}
        self._scale()

    # -- object dictionary ------------------------------------------------------------------------
    def _store(self, index: int, sub: int, value: int) -> None:
        obj = self.node.object_dictionary[index]
        var = obj if isinstance(obj, ODVariable) else obj[sub]
        self.node.data_store.setdefault(index, {})[var.subindex] = var.encode_raw(value)

    def value(self, index: int, sub: int = 0) -> int:
        """An object's current value (stored, else the EDS default), through the node's own SDO server."""
        obj = self.node.sdo[index]
        return obj.raw if isinstance(self.node.object_dictionary[index], ODVariable) else obj[sub].raw

    def _scale(self) -> None:
        """Increments per SI unit and joint torque per 0.1 %, from this drive's own objects."""
        enc = self.value(ENCODER_RESOLUTION, 1) / self.value(ENCODER_RESOLUTION, 2)  # increments per motor rev
        gear = self.value(GEAR_RATIO, 1) / self.value(GEAR_RATIO, 2)  # motor revolutions per shaft revolution
        feed = self.value(FEED_CONSTANT, 1) / self.value(FEED_CONSTANT, 2) * 1e-6  # SI per shaft revolution
        self.increments_per_si = enc * gear / feed
        self.torque_per_permille = self.value(RATED_TORQUE) * 1e-6 * gear * 2 * math.pi / feed
        self.max_permille = self.value(MAX_TORQUE)

    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    def _on_read(self, index: int, subindex: int, od: ODVariable):
        if index == STATUSWORD:
            return self.machine.statusword
        if index == MODES_DISPLAY:
            return self.mode
        if index == ERROR_CODE:
            return self.error_code
        if index in POSITION_VELOCITY:
            return self.sensors()[POSITION_VELOCITY.index(index)]
        if index == TORQUE_ACTUAL:
            return self.torque_permille
        return None

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        with self.hooks.lock:
            if index == CONTROLWORD:
                self._command(od.decode_raw(data))
            elif index == MODES_OF_OPERATION:
                mode = od.decode_raw(data)
                if mode != CST or not self.value(SUPPORTED_MODES) & (1 << (CST - 1)):
                    raise SdoAbortedError(ABORT_RANGE)
                self.mode = mode
            elif index == TARGET_TORQUE:
                self.target = od.decode_raw(data)
            elif index == MAX_TORQUE:
                self.max_permille = od.decode_raw(data)
            elif index == INTERPOLATION_PERIOD:
                self.hooks.period_changed()
            elif index in (CONSUMER_HEARTBEAT, ABORT_CONNECTION) and self.no_master_monitoring:
                raise SdoAbortedError(ABORT_NO_OBJECT)
            elif index == CONSUMER_HEARTBEAT and subindex == 1:
                self._consume(od.decode_raw(data))
            elif index == ABORT_CONNECTION and not 0 <= od.decode_raw(data) <= 3:
                raise SdoAbortedError(ABORT_RANGE)
            elif any(index in objects for objects in MAPPING_OBJECTS):
                self._check_mapping(index, subindex, od.decode_raw(data))

    def _check_mapping(self, index: int, sub: int, value: int) -> None:
        """CiA 301: a mapping entry must name a mappable object with its own length, and a PDO
        holds 64 bits at most."""
        od = self.node.object_dictionary
        if sub == 0:
            bits = sum(self.value(index, s) & 0xFF for s in range(1, value + 1))
            if bits > 64:
                raise SdoAbortedError(ABORT_PDO_TOO_LONG)
            return
        if value == 0:
            return
        target, target_sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        try:
            obj = od[target]
            var = obj if isinstance(obj, ODVariable) else obj[target_sub]
        except KeyError:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE) from None
        if not var.pdo_mappable or len(var) != bits:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

    # -- loss of master (CiA 301 heartbeat consumer, CiA 402 0x6007) --------------------------------
    def _consume(self, entry: int) -> None:
        """0x1016.1 written: monitor node (entry >> 16) & 0xFF with a timeout of entry & 0xFFFF ms
        (either 0: not monitored). Monitoring starts with the first heartbeat received after."""
        if self._master_handler is not None:
            self.network.unsubscribe(*self._master_handler)
            self._master_handler = None
        producer, timeout_ms = (entry >> 16) & 0xFF, entry & 0xFFFF
        self.master_seen = None
        self.consumer = (producer, timeout_ms / 1000.0) if producer and timeout_ms else None
        if self.consumer is not None:
            self._master_handler = (HEARTBEAT_BASE + producer, self._on_master_heartbeat)
            self.hooks.heartbeat_consumed(HEARTBEAT_BASE + producer)
            self.network.subscribe(*self._master_handler)

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) == 1 and self.consumer is not None:
            self.master_seen = time.monotonic()

    def check_master(self, now: float) -> bool:
        """The consumer's timeout (called by the bus's monitor thread): True when it expired now."""
        seen, consumer = self.master_seen, self.consumer
        if seen is None or consumer is None or now - seen <= consumer[1]:
            return False
        with self.hooks.lock:
            if self.master_seen is None:  # reconfigured meanwhile
                return False
            self.master_seen = None  # one heartbeat event per loss; the next heartbeat re-arms
            self.master_lost()
        return True

    def master_lost(self) -> None:
        """Heartbeat event: EMCY 0x8130, and from Operation enabled the reaction of 0x6007
        (0 none, 1 fault, 2 disable voltage, 3 quick stop), torque zero, the latched RPDO dropped."""
        log.error("node %d: master heartbeat lost (0x1016: node %d, %g s)", self.node.id, *self.consumer or (0, 0))
        self.error_code = HEARTBEAT_ERROR
        self.node.emcy.send(HEARTBEAT_ERROR, COMMUNICATION_ERROR_BIT)
        if self.machine.state is not State.OPERATION_ENABLED:
            return
        option = self.value(ABORT_CONNECTION)
        if option == 1:
            self.machine.fault()
        elif option == 2:
            self.machine.state = State.SWITCH_ON_DISABLED
        elif option == 3:
            self.machine.state = State.QUICK_STOP_ACTIVE
        if self.machine.state is not State.OPERATION_ENABLED:
            self.target, self.pending = 0, None
            self.send_event_tpdos()

    # -- NMT -------------------------------------------------------------------------------------
    def boot(self) -> None:
        """Boot-up message, then pre-operational with the heartbeat of 0x1017 (CiA 301)."""
        self.node.nmt.send_command(NMT_RESET_NODE)  # state 0: sends the boot-up message
        self.node.nmt.send_command(NMT_ENTER_PRE_OPERATIONAL)  # starts the heartbeat
        self._listen_rpdos()

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.node.id):
            return
        with self.hooks.lock:
            if data[0] in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
                for index in [i for i in self.node.data_store if i in COMMUNICATION_PARAMETERS]:
                    del self.node.data_store[index]  # communication parameters back to the EDS
                self._consume(0)  # 0x1016 among them: no master monitored
                if data[0] == NMT_RESET_NODE:
                    refusing, self.machine = self.machine.refuse_enable, StateMachine402()
                    self.machine.refuse_enable = refusing
                self.boot()
            elif self.operational:
                self._start_pdos()

    def _start_pdos(self) -> None:
        """Entering Operational: the mapping as the master wrote it, event TPDOs sent once."""
        self.tpdos = self._layouts(TPDO_COMMUNICATION, TPDO_MAPPING)
        self._listen_rpdos()
        self._last_event.clear()
        self.send_event_tpdos()

    def _listen_rpdos(self) -> None:
        """RPDO handlers for the current mapping; they count and drop what comes outside Operational."""
        self.rpdos = self._layouts(RPDO_COMMUNICATION, RPDO_MAPPING)
        for cob_id, handler in self._rpdo_handlers.items():
            self.network.unsubscribe(cob_id, handler)
        self._rpdo_handlers = {p.cob_id: self._rpdo_handler(p) for p in self.rpdos}
        for cob_id, handler in self._rpdo_handlers.items():
            self.network.subscribe(cob_id, handler)

    def _layouts(self, comm_base: int, map_base: int) -> list[PdoLayout]:
        od, out = self.node.object_dictionary, []
        for n in range(512):
            if comm_base + n not in od:
                break
            cob_id = self.value(comm_base + n, 1)
            if cob_id & COB_ID_INVALID:
                continue
            codes, indices = ["<"], []
            for s in range(1, self.value(map_base + n, 0) + 1):
                entry = self.value(map_base + n, s)
                index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
                obj = od[index]
                var = obj if isinstance(obj, ODVariable) else obj[sub]
                code = {8: "b", 16: "h", 32: "i", 64: "q"}[bits]
                codes.append(code if var.data_type in datatypes.SIGNED_TYPES else code.upper())
                indices.append(index)
            out.append(PdoLayout(cob_id & COB_ID_MASK, self.value(comm_base + n, 2), struct.Struct("".join(codes)),
                                 indices))
        return out

    # -- RPDO ------------------------------------------------------------------------------------
    def _rpdo_handler(self, layout: PdoLayout) -> Callable[[int, bytearray, float], None]:
        size, unpack, indices = layout.codec.size, layout.codec.unpack, layout.indices
        cw_at = indices.index(CONTROLWORD) if CONTROLWORD in indices else None
        tt_at = indices.index(TARGET_TORQUE) if TARGET_TORQUE in indices else None
        synchronous = layout.trans_type <= 240

        def on_rpdo(can_id: int, data: bytearray, timestamp: float) -> None:
            if not self.operational:
                self.counters.pdo_before_operational += 1
                return
            if len(data) != size:
                self.counters.wrong_dlc += 1
                return
            values = unpack(data)
            latched = (values[cw_at] if cw_at is not None else None, values[tt_at] if tt_at is not None else None)
            if synchronous:
                self.pending = latched
            else:
                with self.hooks.lock:
                    self._apply(latched)

        return on_rpdo

    def apply_pending(self) -> None:
        """At SYNC: the RPDO received since the last SYNC takes effect."""
        if self.pending is not None:
            latched, self.pending = self.pending, None
            self._apply(latched)

    def _apply(self, latched: tuple[int | None, int | None]) -> None:
        controlword, target = latched
        if target is not None:
            self.target = target
        if controlword is not None:
            self._command(controlword)

    def _command(self, controlword: int) -> None:
        before = self.machine.state
        self.machine.controlword(controlword)
        if before is State.OPERATION_ENABLED and self.machine.state is not State.OPERATION_ENABLED:
            self.target = 0
        if self.machine.state is not before:
            self.send_event_tpdos()

    # -- power stage and sensors -----------------------------------------------------------------
    @property
    def torque_permille(self) -> int:
        if not (self.machine.producing_torque and self.mode == CST):
            return 0
        return max(-self.max_permille, min(self.max_permille, self.target))

    @property
    def torque(self) -> float:
        """Joint torque / force the power stage produces now, SI."""
        return self.torque_permille * self.torque_per_permille

    def sensors(self) -> tuple[int, int]:
        """Position and velocity actual, increments and increments/s (saturating at INT32)."""
        q, qdot = self.hooks.q(self.axis)
        k = self.increments_per_si
        try:
            position, velocity = round(q * k), round(qdot * k)
        except (ValueError, OverflowError):  # a plant that blew up
            return 0, 0
        if INT32[0] <= position <= INT32[1] and INT32[0] <= velocity <= INT32[1]:
            return position, velocity
        return _int32(position), _int32(velocity)

    def fault(self, code: int = 0) -> None:
        self.machine.fault()
        self.error_code = code or GENERIC_ERROR
        self.target = 0
        self.send_event_tpdos()

    # -- TPDO ------------------------------------------------------------------------------------
    def _values(self, position: int, velocity: int) -> dict[int, int]:
        return {POSITION_ACTUAL: position, VELOCITY_ACTUAL: velocity, STATUSWORD: self.machine.statusword,
                TORQUE_ACTUAL: self.torque_permille, MODES_DISPLAY: self.mode, ERROR_CODE: self.error_code,
                CONTROLWORD: 0, TARGET_TORQUE: self.target}

    def _encode(self, layout: PdoLayout, position: int, velocity: int) -> bytes:
        if layout.indices == POSITION_VELOCITY:  # the EDS's SYNC TPDO: no dictionary per cycle
            return layout.codec.pack(position, velocity)
        values = self._values(position, velocity)
        return layout.codec.pack(*(values.get(i, 0) for i in layout.indices))

    def frames(self, synchronous: bool) -> list[can.Message]:
        position, velocity = self.sensors()
        return [can.Message(arbitration_id=p.cob_id, data=self._encode(p, position, velocity), is_extended_id=False)
                for p in self.tpdos if (p.trans_type <= 240) == synchronous]

    def send_sync_tpdos(self) -> None:
        if self.drop_tpdo or not self.operational:
            return
        frames = self.frames(synchronous=True)
        if self.delay_tpdo > 0:
            timer = threading.Timer(self.delay_tpdo, lambda: [self.tx.send_frame(f) for f in frames])
            self._timers = [t for t in self._timers if t.is_alive()] + [timer]
            timer.start()
            return
        for frame in frames:
            self.tx.send_frame(frame)

    def cancel_delayed(self) -> None:
        for timer in self._timers:
            timer.cancel()
            timer.join()
        self._timers = []

    def send_event_tpdos(self) -> None:
        """Event-driven TPDOs (type 254 / 255) go out when the drive's state changed: they carry
        the statusword, and the position and velocity travel on SYNC."""
        if not self.operational:
            return
        for frame in self.frames(synchronous=False):
            data = bytes(frame.data)
            if self._last_event.get(frame.arbitration_id) != data:
                self._last_event[frame.arbitration_id] = data
                self.tx.send_frame(frame)

    def _on_sdo_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """early-pdo fault: firmware that transmits a PDO before it is configured and started."""
        if self.early_pdo and not self.operational:
            layouts = self.tpdos or self._layouts(TPDO_COMMUNICATION, TPDO_MAPPING)
            for p in layouts:
                self.tx.send_frame(can.Message(arbitration_id=p.cob_id, data=bytes(p.codec.size),
                                               is_extended_id=False))


def _int32(x: int) -> int:
    return max(INT32[0], min(INT32[1], x))
