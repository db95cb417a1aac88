"""How long `railc-hil CMD --help` takes, per command: min and median wall time of fresh processes.

The budget is 0.3 s (issue 16): an operator's first contact with the tool. Each sample is a new
interpreter (`python -m railc_hil.app.cli CMD --help`), so it includes Python's own start-up,
which is printed first as the floor.

    .venv/bin/python bench/bench_help.py [--runs 15] [--root DIR]

``--root`` measures another checkout (e.g. a worktree of an older commit) with this interpreter,
for a before/after figure.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMANDS = ("", "run", "compare", "gain-bound", "runs", "export", "plot", "store", "probe", "daemon", "sim-plant",
            "monitor", "fetch-profile")
BUDGET = 0.3


def timed(argv: list[str], root: Path, runs: int) -> list[float]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    samples = []
    for _ in range(runs):
        t0 = time.perf_counter()
        done = subprocess.run(argv, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        samples.append(time.perf_counter() - t0)
        if done.returncode != 0:
            raise SystemExit(done.stderr.strip().splitlines()[-1][-60:])
    return samples


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=15, help="processes per command (default: %(default)s)")
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1],
                        help="checkout to measure (default: this one)")
    args = parser.parse_args()
    root = args.root.resolve()
    floor = timed([sys.executable, "-c", "pass"], root, args.runs)
    print(f"{root}, {args.runs} processes each, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"{'python -c pass':<24} min {min(floor):.3f} s  median {statistics.median(floor):.3f} s")
    worst = 0.0
    for command in COMMANDS:
        argv = [sys.executable, "-m", "railc_hil.app.cli", *([command] if command else []), "--help"]
        try:
            samples = timed(argv, root, args.runs)
        except SystemExit as exc:  # a command this checkout does not have
            print(f"{command or '(none)':<24} skipped: {exc}")
            continue
        median = statistics.median(samples)
        worst = max(worst, median)
        print(f"{(command or '(none)') + ' --help':<24} min {min(samples):.3f} s  median {median:.3f} s")
    print(f"worst median {worst:.3f} s: {'within' if worst <= BUDGET else 'OVER'} the {BUDGET} s budget")
    return 0 if worst <= BUDGET else 1


if __name__ == "__main__":
    sys.exit(main())
