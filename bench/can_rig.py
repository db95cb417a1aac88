"""The CAN benchmarks' common set-up: the drive emulator on the config's virtual channel,
answering from its own thread, and the session the CLI would run against it."""

from __future__ import annotations

import logging

import can

from railc_hil.app.assemble import emulator_info, make_law, make_reference, make_session
from railc_hil.app.config import Config
from railc_hil.runtime.session import Session
from sim_backend.canopen.drives import DriveBus, create_emulator


def emulated_session(config: Config) -> tuple[DriveBus, Session]:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    reference = make_reference(config)
    bus = can.Bus(interface="virtual", channel=config.backend.options["channel"])
    emulator = create_emulator(emulator_info(config), bus).start()
    return emulator, make_session(config, reference, make_law(config, reference.n_samples))
