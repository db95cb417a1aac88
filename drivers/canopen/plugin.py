"""What the CAN backend registers (entry point ``can`` of railc_hil.backends): how it is made
and which of its options name files. Light on purpose: python-can and canopen are imported when
the backend is made, not when a config that names it is read."""

from __future__ import annotations

from railc_hil.hal.axes import AxisGroup
from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.registry import Backend, PathKeys


def _create(info: HardwareInfo) -> AxisGroup:
    from drivers.canopen.cia402 import create

    return create(info)


BACKEND = Backend(_create, PathKeys(files=frozenset({"eds", "capture"})))
