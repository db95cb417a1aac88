"""Per-pass max errors of the learning laws in velocity mode on the emulated DMC2610, in SI units
and in encoder counts, at 1 kHz and at 10 ms.

    .venv/bin/python bench/dmc2610_report.py [--passes 16] [--laws railc-q,railc] [--configs dmc2610.toml,...]
                                             [--set section.key=JSON ...]

Builds the emulated library (make, into a temporary folder) and runs configs/dmc2610.toml and
configs/dmc2610-10ms.toml in lockstep on a card served by this process (the emulator told each
pass, so the disturbance acts from iteration 5), once with each config's own law and once with
each of --laws on the same gains, from H^0 = 0; prints max |e_j| per pass (rad, rad, m) and in counts, the
first/last ratio, and the wall time per run (the machine is shared: time is indicative, the
errors are deterministic). ``--set`` changes the configs first (e.g. --set gains.kp=[10,10,10]).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from railc_hil.app.assemble import with_overrides
from railc_hil.app.config import Config, load_config
from railc_hil.data.metrics import IterationSummary
from sim_backend.dmc2610.host import build_library
from tests.dmc2610_lockstep import run

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def counts_per_unit(config: Config) -> np.ndarray:
    o = config.backend.options
    return np.array([c * m * g / t for c, m, g, t in
                     zip(o["counts_per_rev"], o["quadrature"], o["gear_ratio"], o["travel_per_rev"])])


def with_settings(config: Config, settings: list[str]) -> Config:
    """The config with each ``section.key=JSON`` applied (validated like the file)."""
    data = config.model_dump()
    for setting in settings:
        dotted, _, value = setting.partition("=")
        *path, key = dotted.split(".")
        node = data
        for part in path:
            node = node[part]
        node[key] = json.loads(value)
    return Config.model_validate(data)


def table(title: str, summaries: list[IterationSummary], counts: np.ndarray, wall: float) -> None:
    print(f"\n{title}  ({wall:.1f} s wall)")
    print(f"{'it':>3}  {'max|e1|':>9} {'max|e2|':>9} {'max|e3|':>9}   counts {'q1':>5} {'q2':>5} {'d3':>5}")
    for s in summaries:
        if s.status != "completed":
            print(f"{s.iteration:3d}  aborted: {s.reason}")
            continue
        e = np.array(s.max_abs_error)
        print(f"{s.iteration:3d}  " + " ".join(f"{x:9.2e}" for x in e) + "          "
              + " ".join(f"{x:5.2f}" for x in e * counts))
    if all(s.status == "completed" for s in summaries) and len(summaries) > 1:
        r = np.array(summaries[0].max_abs_error) / np.array(summaries[-1].max_abs_error)
        print("     max |e| first/last: " + " ".join(f"{x:.1f}x" for x in r))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--passes", type=int, default=16)
    parser.add_argument("--laws", default="railc-q,railc", help="laws run beside each config's own, comma-separated")
    parser.add_argument("--configs", default="dmc2610.toml,dmc2610-10ms.toml")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=JSON")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as build:
        library = build_library(Path(build))
        for name in args.configs.split(","):
            base = with_settings(load_config(CONFIGS / name), args.set)
            rate = f"{1 / base.timing.sample_time:g} Hz"
            laws = [base.learning.law] + [x for x in args.laws.split(",") if x and x != base.learning.law]
            for law in laws:  # the others from H^0 = 0, the paper's start
                config = with_overrides(base, law=law)
                if law != base.learning.law:
                    config = with_settings(config, ['learning.initial="zero"'])
                t0 = time.perf_counter()
                summaries, card, _ = run(config, library, args.passes)
                own = " (the config's)" if law == base.learning.law else ""
                table(f"velocity mode, DMC2610 emulated, {rate} [{name}, {law}{own}], card API misuse "
                      f"{card.control.api_errors()}", summaries, counts_per_unit(config), time.perf_counter() - t0)
                card.close()


if __name__ == "__main__":
    main()
