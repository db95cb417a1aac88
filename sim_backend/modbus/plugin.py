"""What the Modbus plant emulator registers (entry point ``modbus`` of railc_hil.emulators):
`sim-plant modbus [--wire TTY,...]`, the client of its control socket and which [emulator] keys
name files. pyserial and pymodbus are imported when used."""

from __future__ import annotations

from railc_hil.hal.description import EmulatorInfo
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.registry import Emulator, PathKeys
from railc_hil.model.plant_spec import PlantSpec


def _serve(info: EmulatorInfo[PlantSpec], wire: str | None) -> int:
    from sim_backend.modbus.slave import serve

    return serve(info, wire)


def _control(info: EmulatorInfo[PlantSpec]) -> EmulatorControl | None:
    from sim_backend.modbus.slave import control

    return control(info)


EMULATOR = Emulator(serve=_serve, control=_control, paths=PathKeys(files=frozenset({"control"})),
                    wire="TTY[,TTY...], one per line of the register map (default: a new pseudo-terminal each; a "
                         "path that does not exist becomes a symlink to one)")
