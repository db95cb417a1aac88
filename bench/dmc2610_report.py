"""Per-iteration max errors of RAILC in velocity mode on the emulated DMC2610, beside torque mode.

    .venv/bin/python bench/dmc2610_report.py [--passes 16] [--law railc-lead]

Builds the emulated library (make, into a temporary folder), runs configs/dmc2610.toml (1 kHz)
and configs/dmc2610-10ms.toml in lockstep, and the torque-mode experiments configs/sim.toml and
configs/paper-10ms.toml on the in-process plant, all in this one invocation; prints max |e_j|
per pass, the first/last ratio, and the wall time per run (the machine is shared: time is
indicative, the errors are deterministic). ``--law`` replaces the configs' learning law in the
velocity-mode runs (the torque-mode ones keep theirs, the reference figures).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from railc_hil.app.assemble import make_law, make_reference, make_session, with_overrides
from railc_hil.app.config import load_config
from railc_hil.data.metrics import IterationSummary
from sim_backend.dmc2610.emu import build_library, run

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def torque_mode(name: str, passes: int) -> list[IterationSummary]:
    config = with_overrides(load_config(CONFIGS / name), iterations=passes)
    reference = make_reference(config)
    return make_session(config, reference, make_law(config, reference.n_samples)).run(passes)


def table(title: str, summaries: list[IterationSummary], wall: float) -> None:
    print(f"\n{title}  ({wall:.1f} s wall)")
    print(f"{'it':>3}  {'max|e1|':>9} {'max|e2|':>9} {'max|e3|':>9}   {'rms e1':>9} {'rms e2':>9} {'rms e3':>9}")
    for s in summaries:
        if s.status != "completed":
            print(f"{s.iteration:3d}  aborted: {s.reason}")
            continue
        print(f"{s.iteration:3d}  " + " ".join(f"{x:9.2e}" for x in s.max_abs_error) + "   "
              + " ".join(f"{x:9.2e}" for x in s.rms_error))
    if all(s.status == "completed" for s in summaries) and len(summaries) > 1:
        first, last = summaries[0], summaries[-1]
        for metric in ("max_abs_error", "rms_error"):
            r = np.array(getattr(first, metric)) / np.array(getattr(last, metric))
            print(f"     {metric} first/last: " + " ".join(f"{x:.1f}x" for x in r))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--passes", type=int, default=16)
    parser.add_argument("--law", help="learning law for the velocity-mode runs (default: the configs')")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as build:
        library = build_library(Path(build))
        for name, title in (("dmc2610.toml", "velocity mode, DMC2610 emulated, 1 kHz"),
                            ("dmc2610-10ms.toml", "velocity mode, DMC2610 emulated, 10 ms")):
            t0 = time.perf_counter()
            config = with_overrides(load_config(CONFIGS / name), law=args.law)
            summaries, card, _ = run(config, library, args.passes)
            table(f"{title} [{name}, {config.learning.law}], card API misuse {card.api_errors()}", summaries,
                  time.perf_counter() - t0)
    for name, title in (("sim.toml", "torque mode, in-process plant, 1 kHz"),
                        ("paper-10ms.toml", "torque mode, in-process plant, 10 ms")):
        t0 = time.perf_counter()
        summaries = torque_mode(name, args.passes)
        table(f"{title} [{name}]", summaries, time.perf_counter() - t0)


if __name__ == "__main__":
    main()
