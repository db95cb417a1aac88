"""Wake-up lateness of the real-time loop, and the loop's own cost per tick.

    .venv/bin/python bench/bench_realtime.py [--seconds 60] [--priority 80] [--cpu -1] [--lock-memory]

1. Lateness: one pass of ``--seconds`` on the in-process emulator with RealTimeClock (the
   daemon's path: make_session, ideal reset, gc paused), at 1 kHz (configs/sim.toml) and 100 Hz
   (configs/paper-10ms.toml), each with normal scheduling and with SCHED_FIFO (clock.priority).
   Each case runs in a child process of its own, so FIFO, affinity and mlockall do not leak from
   one case into the next.
2. Overhead: run_pass with a stepped clock whose wait() stamps perf_counter_ns, once on the real
   plant and once on a plant whose step does nothing; the no-op plant's tick time is everything
   but Plant.step (read, supervisor, law, limits, write, cycle, logging, the stamp itself).

The 1 kHz lateness case with the service's threads attached (telemetry, the CAN heartbeat),
in both builds of the tick path beside a bare C sleeper: bench/bench_gil.py, which builds its
passes with this file's ``configured``.

Targets (issue 3): p99.9 <= 200 us with FIFO at 1 kHz, no overrun at 100 Hz, overhead <= 20 us
median, stepped mode >= 50x real time. Nothing is asserted: the machine is shared and noisy,
and the numbers are one run's distributions.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from railc_hil.app.assemble import make_law, make_plant_spec, make_reference, make_session
from railc_hil.app.config import Config, load_config
from railc_hil.runtime.loop import SteppedClock, run_pass
from railc_hil.runtime.safety import ActuatorLimits, SafetyLimits, Supervisor
from railc_hil.runtime.session import gc_paused
from sim_backend.plant import Plant, PlantEmulator

ROOT = Path(__file__).resolve().parents[1]
CONFIG_FOR_RATE = {1000: ROOT / "configs/sim.toml", 100: ROOT / "configs/paper-10ms.toml"}


def configured(rate: int, seconds: float, priority: int, cpu: int, lock: bool, max_overruns: int) -> Config:
    base = load_config(CONFIG_FOR_RATE[rate]).model_dump()
    base["run"]["iterations"] = 1
    base["timing"]["duration"] = seconds
    base["clock"].update(kind="realtime", priority=priority, cpu=cpu, lock_memory=lock,
                         max_consecutive_overruns=max_overruns)
    return Config.model_validate(base)


def lateness_case(rate: int, seconds: float, priority: int, cpu: int, lock: bool, max_overruns: int) -> dict:
    """One pass of ``seconds`` at ``rate``; the pass's stored timing statistics."""
    config = configured(rate, seconds, priority, cpu, lock, max_overruns)
    reference = make_reference(config)
    session = make_session(config, reference, make_law(config, reference.n_samples))  # applies FIFO etc.
    fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
    (summary,) = session.run(1)
    return {"status": summary.status, "reason": summary.reason, "fifo": fifo, **summary.timing}


class NoStepPlant(Plant):
    """A plant whose integration costs nothing: only the clock of the pass moves."""

    def step(self, tau, dt: float, substeps: int) -> None:
        self.t += dt


class StampingClock(SteppedClock):
    """A stepped clock that stamps each tick; consecutive stamps bracket one whole tick."""

    def start(self) -> None:
        super().start()
        self.stamps: list[int] = []
        self._stamp = self.stamps.append

    def wait(self) -> None:
        self._stamp(time.perf_counter_ns())


def tick_times(config: Config, plant_type: type[Plant], passes: int) -> np.ndarray:
    """Per-tick wall time (ns) of ``passes`` passes of run_pass on an emulator over ``plant_type``."""
    reference = make_reference(config)
    law = make_law(config, reference.n_samples)
    wide = (1e9,) * reference.n_axes  # the no-op plant never follows: keep every check passing
    limits = ActuatorLimits(wide)
    supervisor = Supervisor(SafetyLimits(tuple(-x for x in wide), wide, wide, wide, 3), limits)
    plant = plant_type.from_spec(make_plant_spec(config))
    axes = PlantEmulator(plant, config.timing.sample_time, make_plant_spec(config).substeps)
    clock = StampingClock(config.timing.sample_time)
    out = []
    with axes:
        axes.open()
        axes.enable()
        for i in range(passes):
            axes.place(tuple(reference.q[0]), tuple(reference.qdot[0]))
            axes.cycle()  # the placement's synchronisation point: no plant step
            axes.start_pass(i)
            with gc_paused():
                run_pass(axes, law, reference, limits, supervisor, clock)
            out.append(np.diff(clock.stamps))
    return np.concatenate(out)


def stamp_cost(n: int = 200_000) -> float:
    """ns of one stamp alone (what StampingClock adds to every tick)."""
    clock = StampingClock(0.001)
    clock.start()
    for _ in range(n):
        clock.wait()
    return float(np.median(np.diff(clock.stamps)))


def overhead_case(passes: int) -> dict:
    config = load_config(CONFIG_FOR_RATE[1000])
    loop_only = tick_times(config, NoStepPlant, passes)
    full = tick_times(config, Plant, passes)
    return {
        "no_plant": [float(x) for x in np.percentile(loop_only, [50, 99, 99.9])] + [float(loop_only.max())],
        "real_plant": [float(x) for x in np.percentile(full, [50, 99, 99.9])] + [float(full.max())],
        "ticks": int(full.size),
        "sample_time": config.timing.sample_time,
        "mean_tick_real": float(full.mean()),
        "stamp": stamp_cost(),
    }


def child(args: argparse.Namespace) -> dict:
    if args.case == "overhead":
        return overhead_case(args.passes)
    rate, priority = (int(x) for x in args.case.split(":"))
    return lateness_case(rate, args.seconds, priority, args.cpu, args.lock_memory, args.max_overruns)


def run_child(case: str, args: argparse.Namespace) -> dict:
    command = [sys.executable, __file__, "--case", case, "--seconds", str(args.seconds), "--cpu", str(args.cpu),
               "--passes", str(args.passes), "--max-overruns", str(args.max_overruns)] + (
                   ["--lock-memory"] if args.lock_memory else [])
    done = subprocess.run(command, capture_output=True, text=True, timeout=args.seconds * 3 + 300, cwd=ROOT)
    if done.returncode != 0:
        raise SystemExit(f"case {case} failed ({done.returncode}):\n{done.stderr}")
    return json.loads(done.stdout.splitlines()[-1])


def us(seconds: float) -> str:
    return f"{seconds * 1e6:9.2f}"


def table(args: argparse.Namespace, results: dict[str, dict]) -> str:
    lines = [f"{'measure (us)':<40} {'median':>9} {'p99':>9} {'p99.9':>9} {'max':>9}  {'ticks':>7}  notes",
             "-" * 105]
    for case, r in results.items():
        if case == "overhead":
            continue
        rate, priority = (int(x) for x in case.split(":"))
        sched = f"SCHED_FIFO {priority}" if priority else "normal scheduling"
        got = "" if not priority else ("" if r["fifo"] else " (FIFO refused!)")
        notes = f"overruns {r['overruns']}" + ("" if r["status"] == "completed" else f", ABORTED: {r['reason']}")
        lines.append(f"{'lateness ' + f'{rate:>4} Hz, ' + sched + got:<40} {us(r['lateness_median'])} "
                     f"{us(r['lateness_p99'])} {us(r['lateness_p999'])} {us(r['lateness_max'])}  {r['ticks']:>7}  "
                     f"{notes}")
    o = results["overhead"]
    for label, key in (("tick, stepped, plant step a no-op", "no_plant"), ("tick, stepped, real plant", "real_plant")):
        cells = " ".join(f"{x / 1e3:9.2f}" for x in o[key])
        lines.append(f"{label:<40} {cells}  {o['ticks']:>7}")
    plant_share = (o["real_plant"][0] - o["no_plant"][0]) / 1e3
    ratio = o["sample_time"] * 1e9 / o["mean_tick_real"]
    lines += [
        "-" * 105,
        f"loop overhead per tick without the plant: median {o['no_plant'][0] / 1e3:.2f} us "
        f"(includes one {o['stamp']:.0f} ns time stamp); plant step: {plant_share:.2f} us (difference of medians)",
        f"stepped mode at 1 kHz: {ratio:.1f}x real time (mean tick {o['mean_tick_real'] / 1e3:.2f} us); "
        f"{args.seconds:g} s per lateness case, {os.cpu_count()} CPUs, cpu pin {args.cpu}, "
        f"mlockall {'on' if args.lock_memory else 'off'}, overrun abort after {args.max_overruns} in a row",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each lateness case")
    parser.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority of the FIFO cases")
    parser.add_argument("--cpu", type=int, default=-1, help="pin the loop to this CPU (-1: do not pin)")
    parser.add_argument("--lock-memory", action="store_true", help="mlockall in every case")
    parser.add_argument("--max-overruns", type=int, default=1_000_000,
                        help="clock.max_consecutive_overruns (default: never abort, measure the whole time)")
    parser.add_argument("--passes", type=int, default=20, help="passes of 2 pi s for the overhead measurement")
    parser.add_argument("--case", help=argparse.SUPPRESS)  # RATE:PRIORITY or 'overhead': run one case, print JSON
    args = parser.parse_args()
    if args.case:
        print(json.dumps(child(args)))
        return
    cases = [f"{rate}:{prio}" for rate in (1000, 100) for prio in (0, args.priority)] + ["overhead"]
    results = {}
    for case in cases:
        print(f"running {case} ...", file=sys.stderr, flush=True)
        results[case] = run_child(case, args)
    print(table(args, results))


if __name__ == "__main__":
    main()
