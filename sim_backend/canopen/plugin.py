"""What the CAN plant emulator registers (entry point ``can`` of railc_hil.emulators, beside the
backend it emulates): `sim-plant can --wire INTERFACE:CHANNEL`, the client of its control
socket and which [emulator] keys name files. python-can and canopen are imported when used."""

from __future__ import annotations

from railc_hil.hal.description import EmulatorInfo
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.registry import Emulator, PathKeys
from railc_hil.model.plant_spec import PlantSpec


def _serve(info: EmulatorInfo[PlantSpec], wire: str | None) -> int:
    from sim_backend.canopen.drives import serve

    return serve(info, wire)


def _control(info: EmulatorInfo[PlantSpec]) -> EmulatorControl | None:
    from sim_backend.canopen.drives import control

    return control(info)


EMULATOR = Emulator(serve=_serve, control=_control, paths=PathKeys(files=frozenset({"control"})),
                    wire="INTERFACE:CHANNEL, e.g. socketcan:vcan0 or virtual:bus0")
