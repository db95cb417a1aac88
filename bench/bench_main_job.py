"""The main job's speed as a ratio to real time: the loop alone, and the whole process, in one run.

    .venv/bin/python bench/bench_main_job.py [--repeat 3] [--integrator python --integrator native]

Loop only: the 16 passes of configs/sim.toml in this process (make_session + Session.run, the
stepped clock, no store, no plots), as bench/bench_sim_speed.py times them. Whole process:
``railc-hil run --config configs/sim.toml --iterations 16`` as a subprocess, from start to exit
(interpreter start, imports, the passes, the store's commits, starting the process that draws the
plots; how long after the exit the plots are ready is printed beside), in a scratch folder
that holds a copy of configs/ so its store and plots go there. Robot time is 16 passes of
2 pi s; the ratio is robot time / wall time (target of issue 15: 150x for the whole process).
Each integrator ([plant] integrator) is measured in turn, ``--repeat`` times, interleaved, so
a change in the machine's load shows in the spread rather than in one integrator's figures.
Beside the wall-time ratios, robot time / CPU time (user + system, of the child for the whole
process) leaves out what other work on a shared machine takes. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.app.config import Config, load_config

ROOT = Path(__file__).resolve().parents[1]
ITERATIONS = 16


def with_integrator(text: str, integrator: str) -> str:
    """configs/sim.toml's text with ``integrator`` set in its [plant] table."""
    marker = "[plant]\n"
    if marker not in text:
        raise SystemExit("configs/sim.toml has no [plant] table")
    return text.replace(marker, f'{marker}integrator = "{integrator}"\n', 1)


def loop_seconds(config: Config) -> tuple[float, float, str]:
    """Wall and CPU time of the passes alone, and the plant class that ran them."""
    reference = make_reference(config)
    session = make_session(config, reference, make_law(config, reference.n_samples))
    t0, c0 = time.perf_counter(), time.process_time()
    session.run(ITERATIONS)
    return time.perf_counter() - t0, time.process_time() - c0, type(session.axes.plant).__name__


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def process_seconds(folder: Path, command: list[str]) -> tuple[float, float, float]:
    """Wall and CPU time of the whole command, from spawn to exit, run in ``folder``, and the wall
    time from its exit until the plots it left to a background process are drawn (the next
    repeat starts after that, so it does not share the machine with them)."""
    t0, c0 = time.perf_counter(), children_cpu()
    done = subprocess.run(command, cwd=folder, capture_output=True, text=True, timeout=600)
    wall, cpu = time.perf_counter() - t0, children_cpu() - c0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr}")
    (line,) = [x for x in done.stdout.splitlines() if x.startswith("plots")]
    log = Path(line.split(": ", 1)[1].split(", ")[0]).with_name("plots.log")  # removed when they are drawn
    while log.exists():
        if time.perf_counter() - t0 > 600:
            raise SystemExit(f"the background plots are not drawn after 10 minutes: {log}")
        time.sleep(0.005)
    return wall, cpu, time.perf_counter() - t0 - wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--integrator", action="append", choices=("auto", "python", "native"),
                        help="[plant] integrator to measure (repeatable; default: python and native)")
    args = parser.parse_args()
    integrators = args.integrator or ["python", "native"]
    cli = Path(sys.executable).with_name("railc-hil")
    if not cli.exists():
        raise SystemExit(f"{cli} is missing: install the package into this interpreter's environment")
    text = (ROOT / "configs/sim.toml").read_text()
    loop: dict[str, list[tuple[float, float]]] = {name: [] for name in integrators}  # (wall, CPU) s
    whole: dict[str, list[tuple[float, float]]] = {name: [] for name in integrators}
    plots: dict[str, list[float]] = {name: [] for name in integrators}  # s after the command's exit
    plants: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="bench-main-job-") as tmp:
        folders = {}
        for name in integrators:
            folder = Path(tmp) / name
            shutil.copytree(ROOT / "configs", folder / "configs")
            (folder / "configs/sim.toml").write_text(with_integrator(text, name))
            folders[name] = folder
        robot = None
        for _ in range(args.repeat):
            for name, folder in folders.items():
                config = load_config(folder / "configs/sim.toml")
                reference = make_reference(config)
                robot = ITERATIONS * reference.n_samples * reference.sample_time
                *seconds, plants[name] = loop_seconds(config)
                loop[name].append(tuple(seconds))
                command = [str(cli), "run", "--config", "configs/sim.toml", "--iterations", str(ITERATIONS)]
                *seconds, drawing = process_seconds(folder, command)
                whole[name].append(tuple(seconds))
                plots[name].append(drawing)
    assert robot is not None
    print(f"{ITERATIONS} passes of configs/sim.toml = {robot:.1f} s robot time; {args.repeat} repeats, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end")
    print(f"{'integrator':<11} {'plant':<12} {'loop wall':>16} {'loop CPU':>9}   {'whole wall':>16} {'whole CPU':>10}"
          f"   repeats (wall): loop | whole")
    for name in integrators:
        (lw, lc), (ww, wc) = (tuple(statistics.median(x) for x in zip(*runs)) for runs in (loop[name], whole[name]))
        lr = "/".join(f"{robot / w:.0f}" for w, _ in loop[name])
        wr = "/".join(f"{robot / w:.0f}" for w, _ in whole[name])
        print(f"{name:<11} {plants[name]:<12} {robot / lw:6.1f}x ({lw:5.2f} s) {robot / lc:8.1f}x   "
              f"{robot / ww:6.1f}x ({ww:5.2f} s) {robot / wc:9.1f}x   {lr} | {wr}")
    for name in integrators:
        print(f"{name}: plots ready {statistics.median(plots[name]):.2f} s after the command's exit (median; "
              f"drawn by a background process from the store)")
    print("robot time / wall time and / CPU time, medians of the repeats; the whole process includes interpreter "
          "start, imports, the store's commits and starting the plots' process")


if __name__ == "__main__":
    main()
