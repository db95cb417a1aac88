"""What the Modbus RTU backend registers (entry point ``modbus`` of railc_hil.backends): how it
is made and which of its options name files (``ports`` only with a folder part: ``COM3`` is the
system's). pyserial and pymodbus are imported when the backend is made."""

from __future__ import annotations

from railc_hil.hal.axes import AxisGroup
from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.registry import Backend, PathKeys


def _create(info: HardwareInfo) -> AxisGroup:
    from drivers.modbus.rtu import create

    return create(info)


BACKEND = Backend(_create, PathKeys(files=frozenset({"map"}), named=frozenset({"ports"})))
