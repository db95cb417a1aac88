"""Free running on the emulated DMC2610: `railc-hil run` with the real-time clock against
`railc-hil sim-plant dmc2610` in another process, for about --seconds of passes.

    .venv/bin/python bench/dmc2610_free_running.py [--config configs/dmc2610.toml] [--seconds 60] [--priority 0]

The config's clock becomes "realtime" (so the emulator follows the wall clock, a drive period at
a time, and the controller's ticks come on absolute deadlines); --priority N > 0 runs both
processes under SCHED_FIFO N (clock.priority for the controller, chrt for the emulator). Printed
from this one run: per pass the max error in encoder counts and the clock's wake-up lateness and
overruns; the driver's stale-sample reports; the emulator's view: how far behind the wall clock
its stepped state was at the encoder reads, reads over two drive periods behind, and the longest
pause of the watchdog feed (the margin left to the relay's time).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from railc_hil.app.config import load_config
from sim_backend.dmc2610.control import scratch_card_path
from sim_backend.dmc2610.host import build_library
from sim_backend.dmc2610.process import PlantProcess, config_variant, run_controller

ROOT = Path(__file__).resolve().parents[1]


def free_running_config(source: Path, folder: Path, library: Path, seconds: float, priority: int) -> Path:
    """A copy of ``source`` with the real-time clock, enough passes, and its files in ``folder``."""
    passes = max(1, math.ceil(seconds / load_config(source).timing.duration))
    return config_variant(source, folder, {
        "clock.kind": "realtime", "clock.priority": priority, "run.iterations": passes,
        "backend.options.library": str(library), "store.path": str(folder / "store.sqlite"),
        "output.plots_dir": str(folder / "plots"),
    })


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "dmc2610.toml")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--priority", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        library = build_library(folder / "build")
        config_file = free_running_config(args.config.resolve(), folder, library, args.seconds, args.priority)
        config = load_config(config_file)
        counts = np.array(config.backend.options["counts_per_rev"]) * np.array(config.backend.options["quadrature"]) \
            * np.array(config.backend.options["gear_ratio"]) / np.array(config.backend.options["travel_per_rev"])
        t0 = time.perf_counter()
        with PlantProcess(config_file, scratch_card_path(), cwd=ROOT, priority=args.priority) as plant:
            done = run_controller(config_file, plant.card, cwd=ROOT, timeout=10 * args.seconds + 120)
        wall = time.perf_counter() - t0
    summaries = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    ts = config.timing.sample_time
    print(f"{len(summaries)} passes x {config.timing.duration:g} s at {1 / ts:g} Hz free running, "
          f"{args.config.name}, SCHED_FIFO {args.priority or 'off'}: {wall:.1f} s wall, exit {done.returncode}")
    late = []
    for s in summaries:
        t = s.get("timing") or {}
        e = " ".join(f"{x * c:5.1f}" for x, c in zip(s["max_abs_error"], counts)) if s["status"] == "completed" else ""
        late.append(t.get("lateness_max", 0.0))
        print(f"  pass {s['iteration']:2d} {s['status']:<9} max|e| counts {e:<17}  lateness median "
              f"{1e6 * t.get('lateness_median', 0):6.1f} us  p99 {1e6 * t.get('lateness_p99', 0):7.1f}  "
              f"p99.9 {1e6 * t.get('lateness_p999', 0):7.1f}  max {1e6 * t.get('lateness_max', 0):8.1f}  overruns "
              f"{t.get('overruns', 0)}" + (f"  ({s['reason']})" if s.get("reason") else ""))
    stale = [line for line in done.stderr.splitlines() if "found the card's clock standing" in line]
    print(f"driver: {len(stale)} stale-sample report(s){': ' + stale[-1] if stale else ''}")
    print(f"emulator: {plant.summary.split('sim-plant stopped: ')[-1]}")


if __name__ == "__main__":
    main()
