"""`railc-hil sim-plant dmc2610 [--wire PATH]`: the emulated DMC2610, its drives and the arm as a
process of their own (emulator entry point ``dmc2610``, sim_backend/dmc2610/plugin.py).

It serves the card at PATH (default: $DMC2610_EMU_SHM, else /dev/shm/railc-hil-dmc2610), the file
that the controller's copy of the emulated vendor library (``backend.options.library``) maps at
d2610_board_init; so `railc-hil run` and `railc-hil daemon` drive it through the DMC2610 driver
exactly as they drive the card on the robot. Lockstep with a stepped clock (one controller sample
per edge of the watchdog feed), free running with a real-time one (the card follows the wall
clock, a drive period at a time), as the config's ``clock.kind`` says.

The library is built first (make) into the folder ``backend.options.library`` names, so both
processes load the same build.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import threading
from collections.abc import Mapping
from pathlib import Path

from railc_hil.hal.description import EmulatorInfo
from railc_hil.hal.errors import BackendError
from railc_hil.hal.registry import validated_settings
from railc_hil.model.plant_spec import PlantSpec
from sim_backend.dmc2610.control import DEFAULT_PATH, ENV_PATH, LIBRARY_NAME, CardSettings, EmulatorError
from sim_backend.dmc2610.host import CardModel, EmulatedCard, build_library

log = logging.getLogger(__name__)

SERVE_SLICE = 0.2  # s the card is served between two looks at the stop flag


def card_path(endpoint: str | None) -> Path:
    """Where the card is served: the command line's PATH, else the variable the library reads."""
    return Path(endpoint or os.environ.get(ENV_PATH) or DEFAULT_PATH)


def emulator_library(options: Mapping[str, object]) -> Path:
    """The configured library, built from source if it is this emulator's."""
    library = Path(str(options.get("library", "")))
    if library.name != LIBRARY_NAME:
        raise BackendError(f"backend.options.library: {str(library)!r} is not the emulated card ({LIBRARY_NAME})")
    try:
        return build_library(library.parent)
    except EmulatorError as exc:
        raise BackendError(str(exc)) from exc


def serve(info: EmulatorInfo[PlantSpec], endpoint: str | None) -> int:
    """Serve the card until SIGTERM / SIGINT."""
    validated_settings(CardSettings, info)
    hardware = info.hardware
    library, path = emulator_library(hardware.options), card_path(endpoint)
    lockstep = not hardware.free_running
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        card = EmulatedCard(library, info.plant, hardware.options, hardware.sample_time, path, lockstep, CardModel())
    except EmulatorError as exc:
        raise BackendError(str(exc)) from exc
    gc.collect()
    gc.freeze()
    gc.disable()  # no collector pause between two drive periods: stepping the arm makes no cycles
    with card:
        mode = "lockstep" if lockstep else "free running"
        print(f"sim-plant: emulated DMC2610 at {path} ({mode}); the controller finds it with {ENV_PATH}={path}",
              flush=True)
        while not stop.is_set():
            card.serve(SERVE_SLICE)
        control = card.control
        relay, lag = control.relay(), control.lag()
        summary = (f"card time {control.time():.3f} s, relay drop-outs cutting servo-on {relay.trips}, longest "
                   f"pause of the watchdog feed {relay.longest_gap * 1e3:.1f} ms, card API misuse "
                   f"{control.api_errors()}{' (' + control.last_error() + ')' if control.api_errors() else ''}")
        if not lockstep:
            summary += (f", encoder reads {lag.reads} of which over two drive periods late {lag.late} (lag mean "
                        f"{lag.mean * 1e6:.0f} us, max {lag.max * 1e6:.0f} us), latest wake-up "
                        f"{lag.wake_max * 1e6:.0f} us, periods skipped {card.skipped_periods()}")
    log.warning("sim-plant stopped: %s", summary)
    return 0
