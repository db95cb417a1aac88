"""One CiA 402 drive as canopen sees it, and the SDO / 402 steps of open, enable and disable.

Everything here runs outside the cycle, so it uses canopen as it is: SDO uploads and downloads,
PdoMap.save for the mapping, BaseNode402's state machine for the transitions. Every failure is
raised as an AxisError (railc_hil.hal.errors) that names the axis, the node and the object or
state involved: CommunicationLost when the drive does not answer, DriveMismatch when it refuses
or does not keep a setting (an SDO abort, a value that reads back otherwise), DriveFault when it
does not reach the state asked for.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.pdo.base import PdoMap
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.canopen.integrity import check_responses
from drivers.canopen.profile import (
    ABORT_CONNECTION,
    CONSUMER_HEARTBEAT,
    CONTROLWORD,
    CST,
    CST_SUPPORTED,
    CW_DISABLE_VOLTAGE,
    DEVICE_TYPE,
    ENCODER_RESOLUTION,
    FEED_CONSTANT,
    GEAR_RATIO,
    HEARTBEAT_BASE,
    INTERPOLATION_PERIOD,
    MAX_TORQUE,
    MODES_DISPLAY,
    MODES_OF_OPERATION,
    PRODUCER_HEARTBEAT,
    PROFILE_402,
    RATED_TORQUE,
    SDO_DOWNLOAD_2_BYTES,
    SDO_REQUEST_BASE,
    STATUSWORD,
    SUPPORTED_MODES,
    SW_OPERATION_ENABLED,
    TARGET_TORQUE,
)
from drivers.canopen.scale import AxisScale
from railc_hil.hal.errors import AxisError, CommunicationLost, DriveFault, DriveMismatch

log = logging.getLogger(__name__)


class Node402(BaseNode402):
    """BaseNode402 whose statusword polls go by SDO: our statusword PDO is event-driven and is
    decoded outside canopen's PDO machinery, so BaseNode402's wait for a periodic TPDO would
    never end, and its plain read would busy-spin on a value nobody refreshes."""

    def check_statusword(self, timeout: float | None = None) -> int:
        self.tpdo_values[STATUSWORD] = self.sdo[STATUSWORD].raw
        return self.tpdo_values[STATUSWORD]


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
        network.subscribe(HEARTBEAT_BASE + node_id, self._on_heartbeat)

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
            raise DriveMismatch(f"backend.options.eds: {self.label} needs exactly one enabled RPDO, has {len(enabled)}")
        return enabled[0]

    # -- SDO helpers ---------------------------------------------------------------------------
    def _sdo(self, what: str, action: Callable[[], Any]) -> Any:
        try:
            return action()
        except SdoAbortedError as exc:
            raise DriveMismatch(f"{self.label}: {what}: {exc}") from exc
        except (SdoCommunicationError, can.CanError) as exc:
            raise CommunicationLost(f"{self.label}: {what}: {exc}") from exc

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
        device = self.read(DEVICE_TYPE)
        if device & 0xFFFF != PROFILE_402:
            raise DriveMismatch(f"{self.label}: device type 0x1000 = 0x{device:08X} is not a CiA 402 drive")
        supported = self.read(SUPPORTED_MODES)
        if not supported & CST_SUPPORTED:
            raise DriveMismatch(f"{self.label}: 0x6502 supported drive modes 0x{supported:08X} lack cyclic "
                                "synchronous torque (bit 9)")

    def set_cycle(self, sample_time: float) -> None:
        value, index = encode_period(sample_time)
        self.write(INTERPOLATION_PERIOD, 1, value)
        self.write(INTERPOLATION_PERIOD, 2, index)
        back = (self.read(INTERPOLATION_PERIOD, 1), self.read(INTERPOLATION_PERIOD, 2))
        if back != (value, index):
            raise DriveMismatch(f"{self.label}: 0x60C2 interpolation period reads {back}, wrote {(value, index)}")

    def set_torque_mode(self) -> None:
        """0x6060 = 10, confirmed through 0x6061 (BaseNode402.op_mode only logs its timeouts)."""
        self.write(MODES_OF_OPERATION, None, CST)
        deadline = time.monotonic() + self.state_timeout
        while (shown := self.read(MODES_DISPLAY)) != CST:
            if time.monotonic() > deadline:
                raise DriveMismatch(f"{self.label}: modes of operation display 0x6061 is {shown}, not {CST} "
                                    f"(cyclic synchronous torque) {self.state_timeout:g} s after 0x6060 = {CST}")
            time.sleep(0.001)

    def write_mapping(self) -> None:
        """The EDS's PDO mapping, written to the drive (canopen's CiA 301 sequence: disable,
        clear, map, count, enable)."""
        for pdo in self.pdo_maps():
            self._sdo(f"writing the mapping of {pdo.name}", pdo.save)
        self._unsubscribe_pdo_machinery(self.node.network)

    def set_heartbeat(self, period: float) -> None:
        self.write(PRODUCER_HEARTBEAT, None, int(round(period * 1000)))

    def set_master_monitoring(self, consumer: int, abort_option: int) -> None:
        """Loss of master: 0x6007 abort connection option code first (the reaction is in place
        before monitoring starts), then 0x1016.1 consumer heartbeat time; each read back."""
        for index, sub, value, what in ((ABORT_CONNECTION, None, abort_option, "abort connection option code"),
                                        (CONSUMER_HEARTBEAT, 1, consumer, "consumer heartbeat time")):
            where = f"0x{index:04X}" + ("" if sub is None else f".{sub}")
            try:
                self.write(index, sub, value)
                back = self.read(index, sub)
            except AxisError as exc:
                raise type(exc)(f"{exc} (loss-of-master reaction: {what} {where})") from exc
            if back != value:
                raise DriveMismatch(f"{self.label}: {what} {where} reads 0x{back:X}, wrote 0x{value:X} "
                                    "(loss-of-master reaction)")

    def scale(self) -> AxisScale:
        try:
            return AxisScale.from_objects(
                self.label,
                (self.read(ENCODER_RESOLUTION, 1), self.read(ENCODER_RESOLUTION, 2)),
                (self.read(GEAR_RATIO, 1), self.read(GEAR_RATIO, 2)),
                (self.read(FEED_CONSTANT, 1), self.read(FEED_CONSTANT, 2)),
                self.read(RATED_TORQUE),
                self.read(MAX_TORQUE),
            )
        except ValueError as exc:
            raise DriveMismatch(str(exc)) from exc

    # -- enable / disable ----------------------------------------------------------------------
    def _go(self, target: str) -> None:
        try:
            self.node.state = target
        except RuntimeError as exc:  # BaseNode402: "Timeout when trying to change state"
            word = self.node.tpdo_values.get(STATUSWORD, 0)
            raise DriveFault(f"{self.label}: not {target} within {self.node.TIMEOUT_SWITCH_STATE_FINAL:g} s; "
                             f"the drive stays in {self.node.state} (statusword 0x{word:04X})") from exc
        except ValueError as exc:
            raise DriveFault(f"{self.label}: {exc}") from exc
        except SdoAbortedError as exc:
            raise DriveFault(f"{self.label}: on the way to {target}: {exc}") from exc
        except (SdoCommunicationError, can.CanError) as exc:
            raise CommunicationLost(f"{self.label}: on the way to {target}: {exc}") from exc

    def enable(self) -> None:
        """Target torque zero first (CST applies it as soon as operation is enabled)."""
        self.write(TARGET_TORQUE, None, 0)
        self._sdo("statusword", self.node.check_statusword)
        self._go("OPERATION ENABLED")

    def quick_stop_and_disable(self) -> bool:
        """Quick stop (from operation enabled), then disable voltage, each confirmed. Never
        raises: this is the abort path, and one silent drive must not keep the others waiting.
        A drive that does not answer still gets "disable voltage", unconfirmed: a drive whose
        transmitter died may still receive."""
        try:
            mask, enabled = SW_OPERATION_ENABLED
            if self._sdo("statusword", self.node.check_statusword) & mask == enabled:
                self._go("QUICK STOP ACTIVE")
            self._go("SWITCH ON DISABLED")
            return True
        except Exception as exc:  # an AxisError, or anything else: this path must not raise
            log.error("disable: %s; sending disable voltage unconfirmed", exc)
            try:  # expedited SDO download of 2 bytes: controlword 0x6040.0 = disable voltage
                request = bytes([SDO_DOWNLOAD_2_BYTES, *CONTROLWORD.to_bytes(2, "little"), 0,
                                 *CW_DISABLE_VOLTAGE.to_bytes(2, "little"), 0, 0])
                self.node.network.send_message(SDO_REQUEST_BASE + self.node_id, request)
            except Exception as send_exc:
                log.error("disable: unconfirmed disable voltage not sent either: %s", send_exc)
            return False
