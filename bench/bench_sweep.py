"""How a sweep scales with local workers: the same sweep on 1 and on 2 processes (target of issue
26: 2 workers at least 1.8x as fast as 1, on 6 scenarios of 4 and of 16 passes).

    .venv/bin/python bench/bench_sweep.py [--iterations 4,16] [--repeat 3] [--workers 1,2]

The sweep is issue 26's: configs/sim.toml over learning.alpha = 0.4, 0.8, 1.2 x
plant.scenario.mass_scale = 0.8, 1.2 (6 scenarios), each of ``--iterations`` passes, stored into
a scratch store; timed from railc_hil.app.sweep.sweep's call to its return (pool start, the
runs, sending the results back, the parent's store commits, the table; the heat map is drawn by
a process of its own after that, which the bench waits for untimed). Worker counts are
interleaved per repeat so a change in the machine's load shows in the spread. Beside the wall
time, the CPU time of the parent and its worker processes over the wall time says how many
cores the sweep got, and the parent's own CPU time is the part that does not run in the
workers: on a shared machine other work takes cores, and a speed-up below the worker count
then says as much about the machine as about the sweep. The fastest runs' ratio is the least
disturbed estimate.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import resource
import statistics
import tempfile
import time
from pathlib import Path

from railc_hil.app.sweep import sweep

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ["learning.alpha=0.4,0.8,1.2", "plant.scenario.mass_scale=[0.8,0.8,0.8],[1.2,1.2,1.2]"]  # 6 scenarios
SCENARIOS = 6


def scratch_config(folder: Path) -> Path:
    """configs/sim.toml with its store and plots in ``folder`` (the heat map is drawn, as by
    `railc-hil sweep`: in a process of its own, after the table)."""
    text = (ROOT / "configs/sim.toml").read_text()
    text += f'\n[store]\npath = "{folder / "store.sqlite"}"\n\n[output]\nplots = false\n'
    path = folder / "sim.toml"
    path.write_text(text)
    return path


def wait_for_drawing(table: str) -> float:
    """Seconds until the process drawing the sweep's heat map (named on the table's last line)
    has exited, reaped here: the next sweep must not share the machine with it, nor count its
    CPU time (subprocess would reap it inside the next sweep's timed window otherwise)."""
    pid = int(re.search(r"drawn in the background by process (\d+)", table).group(1))
    t0 = time.perf_counter()
    with contextlib.suppress(ChildProcessError):  # already reaped
        os.waitpid(pid, 0)
    return time.perf_counter() - t0


def cpu_seconds() -> tuple[float, float]:
    """CPU time of this process, and of its reaped children (the pool's workers, once it is shut down)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


def measure(iterations: int, counts: list[int], repeat: int) -> None:
    times: dict[int, list[float]] = {k: [] for k in counts}
    cores: dict[int, list[float]] = {k: [] for k in counts}
    parent: dict[int, list[float]] = {k: [] for k in counts}
    drawing: list[float] = []
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        for _ in range(repeat):
            for k in counts:
                folder = Path(tmp) / f"{k}-{len(times[k])}"
                folder.mkdir()
                config = scratch_config(folder)
                t0, (own0, children0) = time.perf_counter(), cpu_seconds()
                table = io.StringIO()
                sweep(config, SWEEP, iterations, None, 0, k, None, out=table)
                times[k].append(time.perf_counter() - t0)
                own, children = cpu_seconds()
                cores[k].append((own - own0 + children - children0) / times[k][-1])
                parent[k].append(own - own0)
                drawing.append(wait_for_drawing(table.getvalue()))
    robot = SCENARIOS * iterations * 2 * 3.141592653589793
    print(f"sweep of {SCENARIOS} scenarios x {iterations} passes of configs/sim.toml ({robot:.0f} s robot time), "
          f"{repeat} repeats, {os.cpu_count()} CPUs, load average {load_before:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after")
    base, fastest = statistics.median(times[counts[0]]), min(times[counts[0]])
    for k in counts:
        median = statistics.median(times[k])
        runs = " ".join(f"{t:.2f}" for t in times[k])
        print(f"  {k} worker(s): median {median:6.2f} s ({robot / median:6.1f}x real time), speed-up vs "
              f"{counts[0]}: median {base / median:4.2f}x, fastest runs {fastest / min(times[k]):4.2f}x; "
              f"cores used {statistics.median(cores[k]):.2f}, the parent's CPU {statistics.median(parent[k]):.2f} s"
              f"  [runs: {runs} s]")
    print(f"  the heat map ready {statistics.median(drawing):.2f} s (median) after a sweep returned, drawn by a "
          "process of its own")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", default="4,16", help="comma-separated passes per scenario (default: "
                        "%(default)s)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts (default: %(default)s)")
    args = parser.parse_args()
    counts = [int(x) for x in args.workers.split(",")]
    for iterations in (int(x) for x in args.iterations.split(",")):
        measure(iterations, counts, args.repeat)


if __name__ == "__main__":
    main()
