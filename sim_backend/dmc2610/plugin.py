"""What the emulated DMC2610 registers (entry point ``dmc2610`` of railc_hil.emulators):
`sim-plant dmc2610 [--wire PATH]` and the client of the card's side channel."""

from __future__ import annotations

from railc_hil.hal.description import EmulatorInfo
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.registry import Emulator
from railc_hil.model.plant_spec import PlantSpec


def _serve(info: EmulatorInfo[PlantSpec], wire: str | None) -> int:
    from sim_backend.dmc2610.serve import serve

    return serve(info, wire)


def _control(info: EmulatorInfo[PlantSpec]) -> EmulatorControl | None:
    from sim_backend.dmc2610.control import control

    return control(info)


EMULATOR = Emulator(serve=_serve, control=_control,
                    wire="PATH of the card's shared memory (default $DMC2610_EMU_SHM, else /dev/shm/railc-hil-dmc2610)")
