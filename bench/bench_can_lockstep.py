"""The default experiment over CAN in lockstep: 16 passes of 2 pi s at 1 kHz, the CiA 402 driver
and the plant emulator on python-can's virtual bus in this process (target: the driver-side
cycle median <= 300 us, so the run takes <= 40 s).

    .venv/bin/python bench/bench_can_lockstep.py [--config configs/can.toml] [--iterations 16]

The driver-side cycle is the time from a SYNC going out to the RPDOs of the next sample going
out: the 3 TPDOs coming in, the supervisor, the law, the limits and the 3 RPDOs. Its
distribution, the whole tick's and the run's wall time are printed, all from this one run
(the machine is shared and noisy: compare distributions, not single numbers).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from can_rig import emulated_session

from railc_hil.app.assemble import with_overrides
from railc_hil.app.config import load_config


def percentiles(label: str, seconds: list[float]) -> str:
    us = 1e6 * np.asarray(seconds)
    p50, p90, p99, p999 = np.percentile(us, [50, 90, 99, 99.9])
    return (f"{label:<34} median {p50:6.1f} us  p90 {p90:6.1f}  p99 {p99:7.1f}  p99.9 {p999:7.1f}  "
            f"max {us.max():8.1f}  (n = {us.size})")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", type=Path, default=Path("configs/can.toml"))
    parser.add_argument("--iterations", type=int, default=None)
    args = parser.parse_args()
    config = with_overrides(load_config(args.config), iterations=args.iterations)
    emulator, session = emulated_session(config)
    reference = session.reference
    axes = session.axes
    sync_at: list[float] = []
    cycles: list[float] = []
    ticks: list[float] = []
    cycle, write = axes.cycle, axes.write

    def timed_cycle() -> None:
        now = time.perf_counter()
        if sync_at:
            ticks.append(now - sync_at[-1])
        sync_at.append(now)
        cycle()

    def timed_write(command) -> None:
        write(command)
        if sync_at:
            cycles.append(time.perf_counter() - sync_at[-1])

    def pass_starts(iteration: int) -> None:
        sync_at.clear()  # what came before the pass (learning, store, reset) is no cycle
        prepare(iteration)

    control = session.emulator  # the emulator's control socket, which tells it the pass index
    prepare = control.start_pass
    axes.cycle, axes.write, control.start_pass = timed_cycle, timed_write, pass_starts
    t0 = time.perf_counter()
    summaries = session.run(config.run.iterations)
    wall = time.perf_counter() - t0
    emulator.stop()
    robot = len(summaries) * reference.n_samples * reference.sample_time
    print(f"{len(summaries)} passes x {reference.n_samples} samples at {1 / reference.sample_time:g} Hz over "
          f"{config.backend.options['interface']}:{config.backend.options['channel']}: {wall:.1f} s wall for "
          f"{robot:.1f} s of robot time ({robot / wall:.2f}x real time)")
    print(percentiles("driver cycle (SYNC .. RPDOs out)", cycles))
    print(percentiles("whole tick (SYNC to SYNC)", ticks))
    print(f"stale cycles {axes.counters.stale_cycles}, plant steps {emulator.counters.syncs}, "
          f"statuses {sorted({s.status for s in summaries})}")
    last = summaries[-1]
    print(f"max |e| pass 0: {' '.join(f'{x:.3g}' for x in summaries[0].max_abs_error)}; pass {last.iteration}: "
          f"{' '.join(f'{x:.3g}' for x in last.max_abs_error)}")


if __name__ == "__main__":
    main()
