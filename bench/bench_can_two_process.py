"""A two-process CAN lockstep pass: `railc-hil sim-plant can` and `railc-hil run` as two
processes that share nothing but the wire, each build side by side in one run.

    .venv/bin/python bench/bench_can_two_process.py [--iterations 4] [--repeat 3]
        [--baseline /path/to/a/checkout/of/main] [--builds compiled,interpreted]

configs/can.toml (1 kHz, passes of 2 pi s, lockstep: every SYNC is one plant sample) with its
store in a scratch folder, no plots, and the feedback deadline of tests/test_can_two_process.py
(1 s: lockstep on a shared machine must not make a sample stale). The wire is python-can's
udp_multicast inside a network namespace the bench creates and deletes itself (loopback only,
224.0.0.0/4 routed to lo), the stand-in for vcan that tests/test_can_two_process.py uses where
the kernel has no vcan module; so the bench needs root and iproute2 (else one line, exit 2).

A pass is timed from one pass's JSON line of `run --json` to the next (the pass, the learning
update, the store's commit, the reset to the start: what a pass costs in a run); the first
pass, which carries start-up and the drives' bring-up, is left out. Cases:

  compiled      this checkout, the compiled tick path (railc_hil/compiled.py)
  interpreted   this checkout, RAILC_HIL_INTERPRETED=1 (both processes)
  baseline      ``--baseline``'s checkout with its own .venv (scripts/bootstrap there), e.g. a
                worktree of main: "today's" pass, on this checkout's config files

The cases are interleaved per repeat so a change in the machine's load shows in the spread;
the load average is printed beside each case. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.test_can_two_process import stop  # noqa: E402  (SIGTERM, then SIGKILL after 15 s)

GROUP = "239.74.163.2"  # python-can's IPv4 default group; joined only inside the bench's namespace
EXIT_USAGE = 2


@dataclass(frozen=True)
class Case:
    name: str
    root: Path  # the checkout whose code runs
    env: dict[str, str]

    @property
    def python(self) -> Path:
        return self.root / ".venv/bin/python"


def ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@contextmanager
def namespace() -> Iterator[list[str]]:
    """A network namespace with loopback up and multicast routed to it; the command prefix."""
    name = f"railc-bench-{uuid.uuid4().hex[:8]}"
    made = ip("netns", "add", name)
    if made.returncode != 0:
        raise SystemExit(f"cannot create a network namespace: {made.stderr.strip()}")
    try:
        for step in (("link", "set", "lo", "up"), ("route", "add", "224.0.0.0/4", "dev", "lo")):
            done = ip("-n", name, *step)
            if done.returncode != 0:
                raise SystemExit(f"ip -n {name} {' '.join(step)}: {done.stderr.strip()}")
        yield ["ip", "netns", "exec", name]
    finally:
        ip("netns", "delete", name)


def scratch_configs(folder: Path, iterations: int) -> Path:
    """This checkout's configs/ copied into ``folder``, can.toml on udp_multicast, no plots."""
    shutil.copytree(ROOT / "configs", folder / "configs")
    path = folder / "configs/can.toml"
    text = path.read_text()
    for old, new in (('interface = "virtual"', 'interface = "udp_multicast"'),
                     ('channel = "railc-hil"', f'channel = "{GROUP}"'),
                     ("abort_connection_option = 2", "abort_connection_option = 2\nfeedback_deadline = 1.0")):
        if old not in text:
            raise SystemExit(f"configs/can.toml has no {old!r}: update this bench")
        text = text.replace(old, new)
    path.write_text(text + f"\n[run]\niterations = {iterations}\n\n[output]\nplots = false\n")
    return path


def read_line(proc: subprocess.Popen, timeout: float) -> str:
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        return proc.stdout.readline() if sel.select(timeout) else ""


def cpu_seconds(pid: int) -> float:
    """User + system time of process ``pid`` so far (``ip netns exec`` execs, so the pid is Python's)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def one_run(case: Case, config: Path, prefix: list[str]) -> list[tuple[float, float]]:
    """The emulator and the controller for one run; the wall time of each pass after the first,
    and the CPU time both processes took for it (what other work on the machine does not change)."""
    cli = [*prefix, str(case.python), "-m", "railc_hil.app.cli"]
    emulator = subprocess.Popen([*cli, "sim-plant", "can", "--wire", f"udp_multicast:{GROUP}", "--config", str(config)],
                                cwd=case.root, env=case.env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                text=True)
    try:
        ready = read_line(emulator, 60)
        if not ready.startswith("sim-plant: CiA 402 drives"):
            raise SystemExit(f"{case.name}: the emulator did not start ({ready!r}, exit {emulator.poll()})")
        driver = subprocess.Popen([*cli, "run", "--config", str(config), "--json", "-q"], cwd=case.root,
                                  env=case.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        stamps, rows = [], []
        for line in driver.stdout:
            if line.startswith("{"):
                stamps.append((time.perf_counter(), cpu_seconds(driver.pid) + cpu_seconds(emulator.pid)))
                rows.append(json.loads(line))
        driver.wait(60)
        if driver.returncode != 0 or any(r["status"] != "completed" for r in rows):
            raise SystemExit(f"{case.name}: run failed ({driver.returncode}): {driver.stderr.read()}")
        driver.stderr.close()
    finally:
        stop(emulator)
        emulator.stdout.close()
    return [(b[0] - a[0], b[1] - a[1]) for a, b in zip(stamps, stamps[1:])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=4, help="passes per run (default: %(default)s)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per case, interleaved (default: %(default)s)")
    parser.add_argument("--builds", default="compiled,interpreted",
                        help="builds of this checkout (default: %(default)s)")
    parser.add_argument("--baseline", type=Path, help="another checkout (with its .venv) to run side by side")
    args = parser.parse_args()
    if os.geteuid() != 0 or shutil.which("ip") is None:
        print("error: the bench's network namespace needs root and iproute2", file=sys.stderr)
        sys.exit(EXIT_USAGE)
    if args.iterations < 2:
        print("error: --iterations: at least 2 (the first pass is not timed)", file=sys.stderr)
        sys.exit(EXIT_USAGE)
    base_env = {k: v for k, v in os.environ.items() if k != "RAILC_HIL_INTERPRETED"}
    cases = [Case(b, ROOT, {**base_env, "RAILC_HIL_INTERPRETED": "1"} if b == "interpreted" else base_env)
             for b in args.builds.split(",")]
    if args.baseline is not None:
        baseline = Case("baseline", args.baseline.resolve(), base_env)
        if not baseline.python.is_file():
            print(f"error: --baseline: no {baseline.python} (run scripts/bootstrap there)", file=sys.stderr)
            sys.exit(EXIT_USAGE)
        cases.append(baseline)
    passes: dict[str, list[tuple[float, float]]] = {c.name: [] for c in cases}  # (wall, CPU) s
    loads: dict[str, list[float]] = {c.name: [] for c in cases}
    with tempfile.TemporaryDirectory(prefix="bench-can-2p-") as tmp, namespace() as prefix:
        config = scratch_configs(Path(tmp), args.iterations)
        for r in range(args.repeat):
            for case in cases:
                print(f"running {case.name} ({r + 1}/{args.repeat}) ...", file=sys.stderr, flush=True)
                loads[case.name].append(os.getloadavg()[0])
                passes[case.name] += one_run(case, config, prefix)
    robot = 6.283185307179586
    print(f"two-process CAN lockstep over udp_multicast in a namespace: passes of {robot:.2f} s at 1 kHz, "
          f"{args.repeat} runs x {args.iterations - 1} timed passes per case, {os.cpu_count()} CPUs")
    medians = {name: [statistics.median(x) for x in zip(*p)] for name, p in passes.items()}
    reference = medians["baseline"] if args.baseline is not None else None
    for case in cases:
        (wall, cpu), p = medians[case.name], passes[case.name]
        vs = (f", {reference[0] / wall:4.2f}x the baseline's wall, {reference[1] / cpu:4.2f}x its CPU"
              if reference is not None else "")
        print(f"  {case.name:<12} pass median {wall:6.2f} s wall ({robot / wall:5.2f}x real time), "
              f"{cpu:6.2f} s CPU of both processes{vs}; wall min {min(w for w, _ in p):6.2f} max "
              f"{max(w for w, _ in p):6.2f}; load average {'/'.join(f'{x:.1f}' for x in loads[case.name])}"
              f"  [{case.root}]")


if __name__ == "__main__":
    main()
