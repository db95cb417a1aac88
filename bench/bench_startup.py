"""`railc-hil run`'s start-up: from exec to its first tick, compiled and interpreted build side by side.

    .venv/bin/python bench/bench_startup.py [--repeat 5] [--config configs/sim.toml] [--imports 15]

Each repeat spawns `railc-hil run --config F --iterations 1 -q` through this file's ``--child``
mode, which runs the CLI's own main unchanged but notes CLOCK_MONOTONIC (one clock for every
process of the machine) when the loop is entered for the first pass (the session's call of
``run_pass``, after the reset) and then exits at once; the parent notes the same clock just
before the spawn. So the figure covers interpreter start, every import, the config, the gain
check, the store, the backend and the reset: all that stands between the command and its first
tick. The two builds are interleaved, so the machine's load shows in both; the child's own CPU
time to that point is printed beside, which leaves out what other work on a shared machine
takes. Then the largest imports of one run, from ``python -X importtime`` (cumulative microseconds; a module is counted
where it is first imported). The target of issue 26 is 0.25 s. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARK = "first tick at "


def child(argv: list[str]) -> None:
    """The CLI's main, with the first pass's loop entry stamped (and the process ended there)."""
    from railc_hil.runtime import session

    enter = session.run_pass

    def stamped(*args, **kwargs):
        print(f"{MARK}{time.monotonic():.6f} {time.process_time():.6f}", file=sys.stderr, flush=True)
        os._exit(0)
        return enter(*args, **kwargs)  # never reached

    session.run_pass = stamped
    from railc_hil.app.cli import main

    sys.argv = ["railc-hil", *argv]
    sys.exit(main())


def one(folder: Path, config: str, interpreted: bool, extra: list[str] | None = None) -> tuple[float, float, str]:
    """(wall from the spawn, the child's CPU time, its stderr) up to its first tick."""
    env = {k: v for k, v in os.environ.items() if k != "RAILC_HIL_INTERPRETED"}
    if interpreted:
        env["RAILC_HIL_INTERPRETED"] = "1"
    command = [sys.executable, *(extra or []), str(Path(__file__).resolve()), "--child", "run", "--config", config,
               "--iterations", "1", "-q"]
    t0 = time.monotonic()
    done = subprocess.run(command, cwd=folder, capture_output=True, text=True, env=env, timeout=300)
    stamps = [line for line in done.stderr.splitlines() if line.startswith(MARK)]
    if done.returncode != 0 or not stamps:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr}")
    at, cpu = (float(x) for x in stamps[0][len(MARK):].split())
    return at - t0, cpu, done.stderr


def largest_imports(stderr: str, count: int) -> list[tuple[int, str]]:
    rows = []
    for line in stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            _, cumulative, name = line[len("import time:"):].split("|")
            if cumulative.strip().isdigit():
                rows.append((int(cumulative), name.rstrip()))
    return sorted(rows, reverse=True)[:count]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--config", default="configs/sim.toml")
    parser.add_argument("--imports", type=int, default=15, help="how many of the largest imports to list")
    args = parser.parse_args()
    seconds: dict[str, list[float]] = {"compiled": [], "interpreted": []}
    cpu: dict[str, list[float]] = {"compiled": [], "interpreted": []}
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        folder = Path(tmp)
        shutil.copytree(ROOT / "configs", folder / "configs")
        one(folder, args.config, False)  # the first run creates the store and builds caches: not timed
        for _ in range(args.repeat):
            for name in seconds:
                wall, used, _ = one(folder, args.config, name == "interpreted")
                seconds[name].append(wall)
                cpu[name].append(used)
        *_, trace = one(folder, args.config, False, ["-X", "importtime"])
    print(f"exec to the first tick of `railc-hil run --config {args.config}`, {args.repeat} repeats, "
          f"load average {os.getloadavg()[0]:.2f} at the end (target 0.25 s)")
    for name, values in seconds.items():
        print(f"{name:<12} wall median {statistics.median(values):.3f} s, range {min(values):.3f}-{max(values):.3f} s; "
              f"CPU (the child's, user + system) median {statistics.median(cpu[name]):.3f} s, "
              f"range {min(cpu[name]):.3f}-{max(cpu[name]):.3f} s")
    print("largest imports of one compiled run (-X importtime, cumulative; with its own overhead):")
    for micros, name in largest_imports(trace, args.imports):
        print(f"  {micros / 1e3:8.1f} ms  {name}")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        child(sys.argv[2:])
    else:
        main()
