"""How much faster than real time the default 16-pass simulation runs (target: >= 50x).

    .venv/bin/python bench/bench_sim_speed.py [--config configs/sim.toml] [--repeat 3] [--integrator python]

Runs the same code path as `railc-hil run` (loop + stepped clock + in-process emulator),
without the store and plots, and reports robot time / wall time for each repeat of one
invocation (the spread shows how noisy the machine was) and robot time / CPU time, which
leaves out what a busy VM host steals. ``--integrator`` overrides [plant] integrator (python:
the reference plant, native: the compiled one).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.app.config import Config, load_config


def reference_loop_seconds() -> float:
    """A fixed pure-Python workload (5 M multiply-adds), timed beside the run: on a shared VM
    the host's load changes Python's speed by a third within minutes, and this says how fast
    the machine was while the ratios were measured."""
    t0 = time.perf_counter()
    total = 0
    for i in range(5_000_000):
        total += i * i
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", type=Path, default=Path("configs/sim.toml"))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--integrator", choices=("auto", "python", "native"))
    args = parser.parse_args()
    config = load_config(args.config)
    if args.integrator:
        data = config.model_dump()
        data["plant"]["integrator"] = args.integrator
        config = Config.model_validate(data)
    reference = make_reference(config)
    robot_time = config.run.iterations * reference.n_samples * reference.sample_time
    ratios, cpu_ratios = [], []
    ticks = config.run.iterations * reference.n_samples
    for _ in range(args.repeat):
        session = make_session(config, reference, make_law(config, reference.n_samples))
        plant = type(session.axes.plant).__name__
        t0, c0 = time.perf_counter(), time.process_time()
        session.run(config.run.iterations)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        ratios.append(robot_time / wall)
        cpu_ratios.append(robot_time / cpu)
        print(
            f"{plant}: {config.run.iterations} passes, {robot_time:.1f} s robot time in {wall:.2f} s wall "
            f"({cpu:.2f} s CPU): {robot_time / wall:.1f}x real time ({wall / ticks * 1e6:.1f} us/tick)"
        )
    print(f"reference loop (5 M multiply-adds): {reference_loop_seconds():.3f} s, to compare runs of this bench")
    print(f"wall-time ratio median {statistics.median(ratios):.1f}x, min {min(ratios):.1f}x, max {max(ratios):.1f}x")
    print(f"CPU-time ratio  median {statistics.median(cpu_ratios):.1f}x (excludes time the VM's host took away)")


if __name__ == "__main__":
    main()
