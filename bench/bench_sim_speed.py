"""How much faster than real time the default 16-pass simulation runs (target: >= 50x).

    .venv/bin/python bench/bench_sim_speed.py [--config configs/sim.toml] [--repeat 3]

Runs the same code path as `railc-hil run` (loop + stepped clock + in-process emulator),
without the store and plots, and reports robot time / wall time for each repeat of one
invocation; the spread shows how noisy the machine was.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from railc_hil.assemble import make_law, make_reference, make_session
from railc_hil.config import load_config


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", type=Path, default=Path("configs/sim.toml"))
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    config = load_config(args.config)
    reference = make_reference(config)
    robot_time = config.run.iterations * reference.n_samples * reference.sample_time
    ratios = []
    for _ in range(args.repeat):
        session = make_session(config, reference, make_law(config, reference.n_samples))
        t0 = time.perf_counter()
        session.run(config.run.iterations)
        wall = time.perf_counter() - t0
        ratios.append(robot_time / wall)
        print(
            f"{config.run.iterations} passes, {robot_time:.1f} s robot time in {wall:.2f} s wall: "
            f"{robot_time / wall:.1f}x real time ({wall / (config.run.iterations * reference.n_samples) * 1e6:.1f}"
            " us/tick)"
        )
    print(f"ratio median {statistics.median(ratios):.1f}x, min {min(ratios):.1f}x, max {max(ratios):.1f}x")


if __name__ == "__main__":
    main()
