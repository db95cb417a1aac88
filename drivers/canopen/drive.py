"""One CiA 402 drive as canopen sees it, and the SDO / 402 steps of open, enable and disable.

Everything here runs outside the cycle, so it uses canopen as it is: SDO uploads and downloads,
PdoMap.save for the mapping, BaseNode402's state machine for the transitions. Every failure is
raised as a BackendError that names the axis, the node and the object or state involved.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import canopen
from canopen.pdo.base import PdoMap
from canopen.profiles.p402 import BaseNode402, OperationMode
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.canopen.integrity import check_responses
from drivers.canopen.scale import AxisScale
from railc_hil.hal.registry import BackendError

log = logging.getLogger(__name__)

CST = 10  # modes of operation: cyclic synchronous torque
PROFILE_402 = 402  # low 16 bits of the device type 0x1000
EMULATOR_PASS, EMULATOR_STATE = 0x5000, 0x5001  # objects only the plant emulator has
SDO_ERRORS = (SdoAbortedError, SdoCommunicationError)


class Node402(BaseNode402):
    """BaseNode402 whose statusword polls go by SDO: our statusword PDO is event-driven and is
    decoded outside canopen's PDO machinery, so BaseNode402's wait for a periodic TPDO would
    never end, and its plain read would busy-spin on a value nobody refreshes."""

    def check_statusword(self, timeout: float | None = None) -> int:
        self.tpdo_values[0x6041] = self.sdo[0x6041].raw
        return self.tpdo_values[0x6041]


def encode_period(seconds: float) -> tuple[int, int]:
    """0x60C2 as (value, power of ten): the loop period exactly, e.g. 1 ms = (1, -3)."""
    for index in range(0, -10, -1):
        value = seconds / 10.0**index
        if abs(value - round(value)) < 1e-9 * max(1.0, value) and 1 <= round(value) <= 255:
            return int(round(value)), index
    raise ValueError(f"timing.sample_time: {seconds:g} s is not value x 10^index with value 1..255 (0x60C2)")


class Drive:
    """One axis: its node on the network, heartbeat bookkeeping and the open-time steps."""

    def __init__(self, name: str, node_id: int, eds: Path, network: canopen.Network, sdo_timeout: float,
                 state_timeout: float) -> None:
        self.name = name
        self.node = Node402(node_id, str(eds))
        self.label = f"{name} (node {node_id})"
        check_responses(self.node.sdo)  # only responses that answer the request in flight (integrity.py)
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout
        self.node.TIMEOUT_SWITCH_STATE_SINGLE = state_timeout
        self.node.TIMEOUT_SWITCH_STATE_FINAL = 3 * state_timeout
        self.state_timeout = state_timeout
        self.booted = threading.Event()
        self.last_heartbeat = 0.0  # time.monotonic() of the last heartbeat or boot-up
        self.node.tpdo.read(from_od=True)
        self.node.rpdo.read(from_od=True)
        self._unsubscribe_pdo_machinery(network)
        network.subscribe(0x700 + node_id, self._on_heartbeat)

    @property
    def node_id(self) -> int:
        return self.node.id

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 1:
            return
        self.last_heartbeat = time.monotonic()
        if data[0] == 0:
            self.booted.set()

    def _unsubscribe_pdo_machinery(self, network: canopen.Network) -> None:
        """PdoMap.read/save subscribe canopen's own per-frame handlers; ours replace them."""
        for pdo in self.pdo_maps():
            handlers = network.subscribers.get(pdo.cob_id, [])
            if pdo.on_message in handlers:
                network.unsubscribe(pdo.cob_id, pdo.on_message)

    def pdo_maps(self) -> list[PdoMap]:
        return [p for p in (*self.node.tpdo.values(), *self.node.rpdo.values()) if p.enabled]

    def tpdos(self) -> list[PdoMap]:
        return [p for p in self.node.tpdo.values() if p.enabled]

    def rpdo(self) -> PdoMap:
        enabled = [p for p in self.node.rpdo.values() if p.enabled]
        if len(enabled) != 1:
            raise BackendError(f"backend.options.eds: {self.label} needs exactly one enabled RPDO, has {len(enabled)}")
        return enabled[0]

    # -- SDO helpers ---------------------------------------------------------------------------
    def _sdo(self, what: str, action: Callable[[], Any]) -> Any:
        try:
            return action()
        except SDO_ERRORS as exc:
            raise BackendError(f"{self.label}: {what}: {exc}") from exc

    def read(self, index: int, sub: int | None = None) -> Any:
        obj = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
        where = f"0x{index:04X}" + ("" if sub is None else f".{sub}")
        return self._sdo(f"SDO read of {where}", lambda: obj.raw)

    def write(self, index: int, sub: int | None, value: Any) -> None:
        obj = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
        where = f"0x{index:04X}" + ("" if sub is None else f".{sub}")

        def action() -> None:
            obj.raw = value

        self._sdo(f"SDO write of {value!r} to {where}", action)

    # -- open ----------------------------------------------------------------------------------
    def check_profile(self) -> None:
        device = self.read(0x1000)
        if device & 0xFFFF != PROFILE_402:
            raise BackendError(f"{self.label}: device type 0x1000 = 0x{device:08X} is not a CiA 402 drive")
        supported = self.read(0x6502)
        if not supported & OperationMode.SUPPORTED["CYCLIC SYNCHRONOUS TORQUE"]:
            raise BackendError(f"{self.label}: 0x6502 supported drive modes 0x{supported:08X} lack cyclic "
                               "synchronous torque (bit 9)")

    def set_cycle(self, sample_time: float) -> None:
        value, index = encode_period(sample_time)
        self.write(0x60C2, 1, value)
        self.write(0x60C2, 2, index)
        back = (self.read(0x60C2, 1), self.read(0x60C2, 2))
        if back != (value, index):
            raise BackendError(f"{self.label}: 0x60C2 interpolation period reads {back}, wrote {(value, index)}")

    def set_torque_mode(self) -> None:
        """0x6060 = 10, confirmed through 0x6061 (BaseNode402.op_mode only logs its timeouts)."""
        self.write(0x6060, None, CST)
        deadline = time.monotonic() + self.state_timeout
        while (shown := self.read(0x6061)) != CST:
            if time.monotonic() > deadline:
                raise BackendError(f"{self.label}: modes of operation display 0x6061 is {shown}, not {CST} "
                                   f"(cyclic synchronous torque) {self.state_timeout:g} s after 0x6060 = {CST}")
            time.sleep(0.001)

    def write_mapping(self) -> None:
        """The EDS's PDO mapping, written to the drive (canopen's CiA 301 sequence: disable,
        clear, map, count, enable)."""
        for pdo in self.pdo_maps():
            self._sdo(f"writing the mapping of {pdo.name}", pdo.save)
        self._unsubscribe_pdo_machinery(self.node.network)

    def set_heartbeat(self, period: float) -> None:
        self.write(0x1017, None, int(round(period * 1000)))

    def set_master_monitoring(self, consumer: int, abort_option: int) -> None:
        """Loss of master: 0x6007 abort connection option code first (the reaction is in place
        before monitoring starts), then 0x1016.1 consumer heartbeat time; each read back."""
        for index, sub, value, what in ((0x6007, None, abort_option, "abort connection option code"),
                                        (0x1016, 1, consumer, "consumer heartbeat time")):
            where = f"0x{index:04X}" + ("" if sub is None else f".{sub}")
            try:
                self.write(index, sub, value)
                back = self.read(index, sub)
            except BackendError as exc:
                raise BackendError(f"{exc} (loss-of-master reaction: {what} {where})") from exc
            if back != value:
                raise BackendError(f"{self.label}: {what} {where} reads 0x{back:X}, wrote 0x{value:X} "
                                   "(loss-of-master reaction)")

    def scale(self) -> AxisScale:
        try:
            return AxisScale.from_objects(
                self.label,
                (self.read(0x608F, 1), self.read(0x608F, 2)),
                (self.read(0x6091, 1), self.read(0x6091, 2)),
                (self.read(0x6092, 1), self.read(0x6092, 2)),
                self.read(0x6076),
                self.read(0x6072),
            )
        except ValueError as exc:
            raise BackendError(str(exc)) from exc

    # -- enable / disable ----------------------------------------------------------------------
    def _go(self, target: str) -> None:
        try:
            self.node.state = target
        except RuntimeError as exc:  # BaseNode402: "Timeout when trying to change state"
            word = self.node.tpdo_values.get(0x6041, 0)
            raise BackendError(f"{self.label}: not {target} within {self.node.TIMEOUT_SWITCH_STATE_FINAL:g} s; "
                               f"the drive stays in {self.node.state} (statusword 0x{word:04X})") from exc
        except ValueError as exc:
            raise BackendError(f"{self.label}: {exc}") from exc
        except SDO_ERRORS as exc:
            raise BackendError(f"{self.label}: on the way to {target}: {exc}") from exc

    def enable(self) -> None:
        """Target torque zero first (CST applies it as soon as operation is enabled)."""
        self.write(0x6071, None, 0)
        self._sdo("statusword", self.node.check_statusword)
        self._go("OPERATION ENABLED")

    def quick_stop_and_disable(self) -> bool:
        """Quick stop (from operation enabled), then disable voltage, each confirmed. Never
        raises: this is the abort path, and one silent drive must not keep the others waiting.
        A drive that does not answer still gets "disable voltage", unconfirmed: a drive whose
        transmitter died may still receive."""
        try:
            if self._sdo("statusword", self.node.check_statusword) & 0x6F == 0x27:
                self._go("QUICK STOP ACTIVE")
            self._go("SWITCH ON DISABLED")
            return True
        except Exception as exc:  # BackendError, and can.CanError from a bus that refuses to send
            log.error("disable: %s; sending disable voltage unconfirmed", exc)
            try:  # expedited SDO download of 2 bytes: 0x6040.0 = 0x0000
                self.node.network.send_message(0x600 + self.node_id, bytes([0x2B, 0x40, 0x60, 0x00, 0, 0, 0, 0]))
            except Exception as send_exc:
                log.error("disable: unconfirmed disable voltage not sent either: %s", send_exc)
            return False

    # -- the plant emulator's objects (emulator_hooks) -------------------------------------------
    def emulator_pass(self, iteration: int) -> None:
        self._sdo("emulator pass index 0x5000",
                  lambda: self.node.sdo.download(EMULATOR_PASS, 0, iteration.to_bytes(4, "little")))

    def emulator_state(self, q: float, qdot: float) -> None:
        if not (math.isfinite(q) and math.isfinite(qdot)):
            raise ValueError(f"{self.label}: ideal reset to a non-finite state ({q}, {qdot})")
        self._sdo("emulator position 0x5001.1", lambda: self.node.sdo.download(EMULATOR_STATE, 1, struct.pack("<d", q)))
        self._sdo("emulator velocity 0x5001.2",
                  lambda: self.node.sdo.download(EMULATOR_STATE, 2, struct.pack("<d", qdot)))
