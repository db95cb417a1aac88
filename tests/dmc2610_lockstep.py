"""The emulated DMC2610 and the controller in one process, in lockstep: the fast tests' runner.

The card is served by this process (sim_backend/dmc2610/host.py), and each watchdog edge of the
driver steps it in the driver's own call; the session, its emulator control and the driver are
the ones `railc-hil run` makes, so a run here equals one against `railc-hil sim-plant dmc2610`
in another process (tests/test_dmc2610_processes.py).

    python -m tests.dmc2610_lockstep [--config configs/dmc2610.toml] [--iterations N]

builds the library (make), runs the configured passes and prints the errors.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from railc_hil.app.assemble import make_law, make_plant_spec, make_reference, make_session
from railc_hil.app.config import Config, load_config
from railc_hil.data.metrics import IterationSummary
from railc_hil.runtime.session import Session
from sim_backend.dmc2610.control import CardFault, scratch_card_path
from sim_backend.dmc2610.host import CardModel, EmulatedCard, build_library


def with_library(config: Config, library: Path) -> Config:
    """The config with ``backend.options.library`` pointing at ``library``."""
    data = config.model_dump()
    data["backend"]["options"]["library"] = str(library)
    return Config.model_validate(data)


DEFAULT_MODEL = CardModel()


def card_for(config: Config, library: Path, model: CardModel = DEFAULT_MODEL) -> EmulatedCard:
    """A card served by this process, in lockstep, for ``config``'s [plant] and wiring."""
    return EmulatedCard(library, make_plant_spec(config), config.backend.options, config.timing.sample_time,
                        scratch_card_path(), lockstep=True, model=model)


def run(config: Config, library: Path, iterations: int | None = None, model: CardModel = DEFAULT_MODEL,
        faults: list[CardFault] | None = None) -> tuple[list[IterationSummary], EmulatedCard, Session]:
    """The configured passes on a card served by this process, in lockstep: the session, its
    emulator control (the card's side channel, found from the backend's options as a run finds
    it) and the driver are the ones ``railc-hil run`` makes. The card stays open for inspection
    until the next one."""
    config = with_library(config, library)
    card = card_for(config, library, model)
    for fault in faults or []:
        card.control.schedule(fault)
    reference = make_reference(config)
    session = make_session(config, reference, make_law(config, reference.n_samples, reference=reference))
    try:
        return session.run(iterations or config.run.iterations), card, session
    finally:
        if session.emulator is not None:
            session.emulator.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.dmc2610_lockstep", description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/dmc2610.toml"))
    parser.add_argument("--iterations", type=int)
    parser.add_argument("--build-dir", type=Path, default=Path("build"))
    args = parser.parse_args(argv)
    config = load_config(args.config)
    summaries, card, _ = run(config, build_library(args.build_dir), args.iterations)
    print(f"{'it':>3}  {'max|e1|':>9} {'max|e2|':>9} {'max|e3|':>9}   status")
    for s in summaries:
        e = " ".join(f"{x:9.2e}" if x is not None else f"{'-':>9}" for x in s.max_abs_error)
        print(f"{s.iteration:3d}  {e}   {s.status}{': ' + s.reason if s.reason else ''}")
    errors = card.control.api_errors()
    print(f"card API misuse: {errors}{' (' + card.control.last_error() + ')' if errors else ''}")
    card.close()
    return 0 if summaries[-1].status == "completed" else 3


if __name__ == "__main__":
    sys.exit(main())
