"""What the DMC2610 backend registers (entry point ``dmc2610`` of railc_hil.backends): how it is
made and which of its options name files (``library`` only with a folder part: ``DMC2610.dll``
is the dynamic loader's to find)."""

from __future__ import annotations

from railc_hil.hal.axes import AxisGroup
from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.registry import Backend, PathKeys


def _create(info: HardwareInfo) -> AxisGroup:
    from drivers.dmc2610.driver import create

    return create(info)


BACKEND = Backend(_create, PathKeys(named=frozenset({"library"})))
