"""The main job's speed as a ratio to real time: the loop alone, and the whole process, in one run.

    .venv/bin/python bench/bench_main_job.py [--repeat 3] [--integrator native] [--build compiled --build interpreted]
        [--baseline /path/to/a/checkout/of/main]

Loop only: the 16 passes of configs/sim.toml in this process (make_session + Session.run, the
stepped clock, no store, no plots), as bench/bench_sim_speed.py times them. Whole process:
``railc-hil run --config configs/sim.toml --iterations 16`` as a subprocess, from start to exit
(interpreter start, imports, the passes, the store's commits, starting the process that draws the
plots; how long after the exit the plots are ready is printed beside), in a scratch folder
that holds a copy of configs/ so its store and plots go there. Robot time is 16 passes of
2 pi s; the ratio is robot time / wall time (target of issue 15: 150x for the whole process).
Each build of the tick path (railc_hil/compiled.py: ``compiled``, or ``interpreted`` through
RAILC_HIL_INTERPRETED=1) with each integrator ([plant] integrator) is measured in turn,
``--repeat`` times, interleaved, so a change in the machine's load shows in the spread rather
than in one case's figures; the loop alone runs in a child process per case (a process has one
build), which reports the build it ran.
Beside the wall-time ratios, robot time / CPU time (user + system, of the child for the whole
process) leaves out what other work on a shared machine takes. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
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
from railc_hil.app.config import load_config

ROOT = Path(__file__).resolve().parents[1]
ITERATIONS = 16


def with_integrator(text: str, integrator: str) -> str:
    """configs/sim.toml's text with ``integrator`` set in its [plant] table."""
    marker = "[plant]\n"
    if marker not in text:
        raise SystemExit("configs/sim.toml has no [plant] table")
    return text.replace(marker, f'{marker}integrator = "{integrator}"\n', 1)


def loop_child(config_path: Path) -> None:
    """The child's part: wall and CPU time of the passes alone, the plant class that ran them and
    the build, as one JSON line (a baseline checkout without railc_hil/compiled.py: interpreted)."""
    try:
        from railc_hil import compiled
    except ImportError:
        compiled = None

    config = load_config(config_path)
    reference = make_reference(config)
    session = make_session(config, reference, make_law(config, reference.n_samples))
    t0, c0 = time.perf_counter(), time.process_time()
    session.run(ITERATIONS)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(json.dumps({"wall": wall, "cpu": cpu, "plant": type(session.axes.plant).__name__,
                      "compiled": compiled is not None and compiled.build().compiled}))


def python_of(build: str, baseline: Path | None) -> Path:
    """The interpreter of ``build``: this one, or the baseline checkout's venv."""
    return baseline / ".venv/bin/python" if build == "baseline" and baseline is not None else Path(sys.executable)


def build_env(build: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "RAILC_HIL_INTERPRETED"}
    if build == "interpreted":
        env["RAILC_HIL_INTERPRETED"] = "1"
    return env


def loop_seconds(config_path: Path, build: str, python: Path) -> tuple[float, float, str]:
    """Wall and CPU time of the passes alone in a child process of ``build``, and its plant class."""
    done = subprocess.run([str(python), __file__, "--loop-child", str(config_path)], capture_output=True,
                          text=True, timeout=600, env=build_env(build), cwd=python.parents[2])
    if done.returncode != 0:
        raise SystemExit(f"the loop's child failed:\n{done.stderr}")
    got = json.loads(done.stdout.splitlines()[-1])
    if build != "baseline" and got["compiled"] != (build == "compiled"):
        raise SystemExit(f"asked for the {build} build, the child ran the other (railc_hil/compiled.py)")
    return got["wall"], got["cpu"], got["plant"]


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def process_seconds(folder: Path, command: list[str], env: dict[str, str]) -> tuple[float, float, float]:
    """Wall and CPU time of the whole command, from spawn to exit, run in ``folder``, and the wall
    time from its exit until the plots it left to a background process are drawn (the next
    repeat starts after that, so it does not share the machine with them)."""
    t0, c0 = time.perf_counter(), children_cpu()
    done = subprocess.run(command, cwd=folder, capture_output=True, text=True, timeout=600, env=env)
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
                        help="[plant] integrator to measure (repeatable; default: native)")
    parser.add_argument("--build", action="append", choices=("compiled", "interpreted"),
                        help="build of the tick path to measure (repeatable; default: both)")
    parser.add_argument("--baseline", type=Path, help="another checkout (with its .venv) measured side by side")
    parser.add_argument("--loop-child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.loop_child is not None:
        return loop_child(args.loop_child)
    builds = (args.build or ["compiled", "interpreted"]) + (["baseline"] if args.baseline is not None else [])
    cases = [(b, i) for b in builds for i in (args.integrator or ["native"])]
    baseline = args.baseline.resolve() if args.baseline is not None else None
    for build in builds:
        cli = python_of(build, baseline).with_name("railc-hil")
        if not cli.exists():
            raise SystemExit(f"{cli} is missing: install the package into that environment (scripts/bootstrap)")
    text = (ROOT / "configs/sim.toml").read_text()
    loop: dict[tuple, list[tuple[float, float]]] = {c: [] for c in cases}  # (wall, CPU) s
    whole: dict[tuple, list[tuple[float, float]]] = {c: [] for c in cases}
    plots: dict[tuple, list[float]] = {c: [] for c in cases}  # s after the command's exit
    plants: dict[tuple, str] = {}
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-main-job-") as tmp:
        folders = {}
        for integrator in {i for _, i in cases}:
            folder = Path(tmp) / integrator
            shutil.copytree(ROOT / "configs", folder / "configs")
            (folder / "configs/sim.toml").write_text(with_integrator(text, integrator))
            folders[integrator] = folder
        config = load_config(folders[cases[0][1]] / "configs/sim.toml")
        reference = make_reference(config)
        robot = ITERATIONS * reference.n_samples * reference.sample_time
        for _ in range(args.repeat):
            for case in cases:
                build, integrator = case
                folder = folders[integrator]
                python = python_of(build, baseline)
                *seconds, plants[case] = loop_seconds(folder / "configs/sim.toml", build, python)
                loop[case].append(tuple(seconds))
                command = [str(python.with_name("railc-hil")), "run", "--config", "configs/sim.toml", "--iterations",
                           str(ITERATIONS)]
                *seconds, drawing = process_seconds(folder, command, build_env(build))
                whole[case].append(tuple(seconds))
                plots[case].append(drawing)
    print(f"{ITERATIONS} passes of configs/sim.toml = {robot:.1f} s robot time; {args.repeat} repeats, "
          f"{os.cpu_count()} CPUs, load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} at the end")
    print(f"{'build':<12} {'plant':<12} {'loop wall':>16} {'loop CPU':>9}   {'whole wall':>16} {'whole CPU':>10}"
          f"   repeats (wall): loop | whole")
    for case in cases:
        (lw, lc), (ww, wc) = (tuple(statistics.median(x) for x in zip(*runs)) for runs in (loop[case], whole[case]))
        lr = "/".join(f"{robot / w:.0f}" for w, _ in loop[case])
        wr = "/".join(f"{robot / w:.0f}" for w, _ in whole[case])
        print(f"{case[0]:<12} {plants[case]:<12} {robot / lw:6.1f}x ({lw:5.2f} s) {robot / lc:8.1f}x   "
              f"{robot / ww:6.1f}x ({ww:5.2f} s) {robot / wc:9.1f}x   {lr} | {wr}")
    for integrator in {i for _, i in cases}:
        for other in ("interpreted", "baseline"):
            pair = [(b, integrator) for b in ("compiled", other) if (b, integrator) in cases]
            if len(pair) == 2:
                ratios = [i[0] / c[0] for c, i in zip(whole[pair[0]], whole[pair[1]])]  # repeat by repeat
                cpu = [i[1] / c[1] for c, i in zip(whole[pair[0]], whole[pair[1]])]
                print(f"{integrator}: whole job compiled / {other}, repeat by repeat: wall "
                      + " ".join(f"{r:.2f}x" for r in ratios) + f" (median {statistics.median(ratios):.2f}x), CPU "
                      + " ".join(f"{r:.2f}x" for r in cpu) + f" (median {statistics.median(cpu):.2f}x)")
    for case in cases:
        print(f"{case[0]} {case[1]}: plots ready {statistics.median(plots[case]):.2f} s after the command's exit "
              "(median; drawn by a background process from the store)")
    print("robot time / wall time and / CPU time, medians of the repeats; the whole process includes interpreter "
          "start, imports, the store's commits and starting the plots' process")


if __name__ == "__main__":
    main()
