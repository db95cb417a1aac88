"""Free running over CAN: the daemon's real-time clock at 500 Hz for 60 s, the plant emulator
following the wall clock on python-can's virtual bus in this process (target: no stale
feedback; the lateness distribution reported).

    .venv/bin/python bench/bench_can_free_running.py [--rate 500] [--seconds 60] [--pass-length 6] [--priority 0]

configs/can.toml with clock.kind = "realtime" (so the emulator runs free and the driver's
feedback deadline is 0.8 of the sample time), sample_time = 1 / rate, passes of --pass-length s
until --seconds of robot time; --priority N > 0 runs the whole process (loop, both receive
threads, heartbeats) under SCHED_FIFO N, as clock.priority does for the daemon. Printed from
this one run: the clock's wake-up lateness per pass and over the run, overruns, the time the
loop's read waits for the TPDOs, stale cycles (samples whose TPDOs were late) and the counters.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
from can_rig import emulated_session

from railc_hil.app.config import Config, load_config
from railc_hil.runtime.realtime import set_fifo_priority


def free_running(path: Path, rate: float, seconds: float, pass_length: float, priority: int) -> Config:
    data = load_config(path).model_dump()
    data["clock"].update(kind="realtime", priority=priority)
    data["timing"].update(sample_time=1.0 / rate, duration=pass_length)
    data["run"]["iterations"] = max(1, math.ceil(seconds / pass_length))
    return Config.model_validate(data)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", type=Path, default=Path("configs/can.toml"))
    parser.add_argument("--rate", type=float, default=500.0)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--pass-length", type=float, default=6.0)
    parser.add_argument("--priority", type=int, default=0)
    args = parser.parse_args()
    config = free_running(args.config, args.rate, args.seconds, args.pass_length, args.priority)
    if args.priority > 0:  # before any thread exists, so that all of them inherit it
        set_fifo_priority(args.priority)
    emulator, session = emulated_session(config)
    reference = session.reference
    axes = session.axes
    waits: list[float] = []
    lateness: list[float] = []
    read, wait = axes.read, session.clock.wait

    def timed_read():
        t0 = time.perf_counter()
        state = read()
        waits.append(time.perf_counter() - t0)
        return state

    def timed_wait() -> None:
        deadline = session.clock._next  # the deadline this wait is for
        wait()
        lateness.append(time.monotonic() - deadline)

    axes.read, session.clock.wait = timed_read, timed_wait
    t0 = time.perf_counter()
    summaries = session.run(config.run.iterations)
    wall = time.perf_counter() - t0
    emulator.stop()
    print(f"{len(summaries)} passes x {reference.n_samples} samples at {args.rate:g} Hz free running over "
          f"{config.backend.options['interface']}: {wall:.1f} s wall, "
          f"{len(summaries) * reference.n_samples / args.rate:.1f} s robot time, feedback deadline "
          f"{1e3 * axes.deadline:g} ms after SYNC, SCHED_FIFO {args.priority or 'off'}")
    for s in summaries:
        t = s.timing or {}
        print(f"  pass {s.iteration:2d} {s.status:<9} lateness median {1e6 * t.get('lateness_median', 0):6.1f} us  "
              f"p99 {1e6 * t.get('lateness_p99', 0):7.1f}  p99.9 {1e6 * t.get('lateness_p999', 0):7.1f}  "
              f"max {1e6 * t.get('lateness_max', 0):8.1f}  overruns {t.get('overruns', 0)}"
              + (f"  ({s.reason})" if s.reason else ""))
    late = 1e6 * np.asarray(lateness)
    p50, p99, p999 = np.percentile(late, [50, 99, 99.9])
    print(f"wake-up lateness over the run: median {p50:.1f} us, p99 {p99:.1f}, p99.9 {p999:.1f}, max {late.max():.1f}"
          f" (n = {late.size}); ticks over 1 ms late: {int(np.sum(late > 1000))}")
    w = 1e6 * np.asarray(waits)
    q50, q99, q999 = np.percentile(w, [50, 99, 99.9])
    print(f"read (waiting for the TPDOs): median {q50:.1f} us, p99 {q99:.1f}, p99.9 {q999:.1f}, max {w.max():.1f}")
    print(f"stale-feedback cycles {axes.counters.stale_cycles}; driver: {axes.counters.summary()}; "
          f"emulator: {emulator.counters}")


if __name__ == "__main__":
    main()
