"""Where the GIL is paid: wake-up lateness of the real-time loop with the service's own threads
beside it, against the bare loop.

    .venv/bin/python bench/bench_gil.py [--seconds 10] [--repeat 3] [--priority 80] [--cpu -1]
        [--builds compiled,interpreted] [--cases bare,all]

``--repeat`` 1 kHz passes of ``--seconds`` each (interleaved across the cases; the table shows the
median of each statistic) on the in-process emulator with RealTimeClock (configs/sim.toml,
as bench/bench_realtime.py's lateness cases build it), per case:

  bare          the loop alone
  zenoh         + the Zenoh telemetry publisher (50 Hz samples, the service's default) and a live
                subscriber in another process, on tcp/127.0.0.1, multicast scouting off
  zenoh-1k      the same with every sample published (1 kHz)
  can-heartbeat + the CAN master heartbeat: python-can's periodic send on the virtual bus (a
                Python thread of this process, as on every interface but SocketCAN), to a
                second bus on the channel that counts the beats
  all           zenoh (50 Hz) + subscriber + heartbeat

Each case runs once per build of the tick path (``--builds``: compiled, and interpreted through
RAILC_HIL_INTERPRETED=1), and beside them, interleaved in the same run, a bare C sleeper
(bench/native/sleeper.c, built with gcc here): RealTimeClock's method (absolute deadlines, a
sleep until 200 us before each, then a busy wait) with nothing else in the loop, under the same
scheduling. Its lateness is what the machine gives any program; each case's p99 and p99.9 are
printed as ratios to it.

The threads start in the service's order: telemetry before the session (so its threads keep
normal scheduling), the heartbeat after it, as the CAN driver's open() starts it from the loop
thread (so it inherits SCHED_FIFO when the loop has it). Each case runs in a child process of its
own (bench_realtime's reason: FIFO and threads must not leak into the next case). SCHED_FIFO is
used when ``--priority`` > 0 and the OS allows it; the table says whether it did. Nothing is
asserted: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import can
import numpy as np
from bench_realtime import configured, us
from bench_telemetry import config_for, free_port, subscriber_process

from drivers.canopen.options import CanOptions
from drivers.canopen.profile import HEARTBEAT_OPERATIONAL
from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.telemetry import publisher as tm

ROOT = Path(__file__).resolve().parents[1]
CASES = {  # name: (telemetry sample rate or None, heartbeat)
    "bare": (None, False),
    "zenoh": (50.0, False),
    "zenoh-1k": (1000.0, False),
    "can-heartbeat": (None, True),
    "all": (50.0, True),
}


def heartbeat(stack: ExitStack, period: float) -> can.BusABC:
    """The master heartbeat on a virtual channel of this process; returns the bus that hears it."""
    channel = f"bench-gil-{os.getpid()}"
    master = stack.enter_context(can.Bus(interface="virtual", channel=channel))
    drives = stack.enter_context(can.Bus(interface="virtual", channel=channel))
    node = CanOptions.model_fields["master_node_id"].default
    beat = can.Message(arbitration_id=0x700 + node, data=bytes([HEARTBEAT_OPERATIONAL]), is_extended_id=False)
    task = master.send_periodic(beat, period)
    stack.callback(task.stop)
    return drives


def run_case(name: str, args: argparse.Namespace) -> dict:
    rate, with_heartbeat = CASES[name]
    config = configured(1000, args.seconds, args.priority, args.cpu, False, 1_000_000)
    with tempfile.TemporaryDirectory(prefix="bench-gil-") as tmp, ExitStack() as stack:
        telemetry = tm.TelemetryOff()
        if rate is not None:
            port = free_port()
            config = config.model_copy(update={"telemetry": config_for(Path(tmp), port, sample_rate=rate).telemetry})
            telemetry = stack.enter_context(tm.start_telemetry(config))
            subscriber = subscriber_process(f"tcp/127.0.0.1:{port}")
            stack.callback(subscriber.wait, 10)
            stack.callback(subscriber.terminate)
            if subscriber.stdout.readline().strip() != "ready":
                raise SystemExit("the subscriber did not start")
            while not telemetry.subscribed:
                time.sleep(0.01)
        reference = make_reference(config)
        law = make_law(config, reference.n_samples)
        hooks = telemetry.session_hooks(1, law, reference.sample_time)
        session = make_session(config, reference, law, None, None, hooks.on_pass, on_sample=hooks.on_sample,
                               on_status=hooks.on_status)  # applies SCHED_FIFO to this thread
        fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
        drives = heartbeat(stack, args.heartbeat_period) if with_heartbeat else None
        c0, t0, w0 = time.process_time(), time.thread_time(), time.monotonic()
        (summary,) = session.run(1)
        # CPU of every thread but the loop's (Zenoh's Rust threads hold no GIL; Python threads do)
        others = ((time.process_time() - c0) - (time.thread_time() - t0)) / (time.monotonic() - w0)
        beats = 0
        while drives is not None and drives.recv(0) is not None:
            beats += 1
        return {"status": summary.status, "reason": summary.reason, "fifo": fifo, "beats": beats,
                "dropped": getattr(telemetry, "dropped", 0), "others_cpu": others, **summary.timing}


SLEEPER = "c-sleeper"
SPIN = 200e-6  # RealTimeClock's default spin


def build_sleeper(folder: Path) -> Path:
    binary = folder / "sleeper"
    done = subprocess.run(["gcc", "-O2", "-Wall", "-o", str(binary), str(ROOT / "bench/native/sleeper.c")],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"gcc could not build the C sleeper:\n{done.stderr}")
    return binary


def run_sleeper(binary: Path, args: argparse.Namespace) -> dict:
    """The C sleeper for as long as a case's pass, its lateness as TimingStats has it."""
    ticks = int(args.seconds * 1000)
    command = [str(binary), "1000000", str(ticks), str(int(SPIN * 1e9)), str(args.priority)]
    if args.cpu >= 0:
        command = ["taskset", "-c", str(args.cpu), *command]
    done = subprocess.run(command, capture_output=True, text=True, timeout=args.seconds * 3 + 60)
    if done.returncode != 0:
        raise SystemExit(f"the C sleeper failed ({done.returncode}):\n{done.stderr}")
    first, rest = done.stdout.split("\n", 1)
    _, fifo, _, overruns = first.split()
    late = np.array(rest.split(), dtype=float) * 1e-9
    med, p99, p999 = np.percentile(late, [50, 99, 99.9])
    return {"status": "completed", "reason": None, "fifo": fifo == "1", "beats": 0, "dropped": 0, "others_cpu": 0.0,
            "lateness_median": med, "lateness_p99": p99, "lateness_p999": p999, "lateness_max": late.max(),
            "overruns": int(overruns)}


def run_child(name: str, build: str, args: argparse.Namespace) -> dict:
    command = [sys.executable, __file__, "--case", name, "--seconds", str(args.seconds), "--priority",
               str(args.priority), "--cpu", str(args.cpu), "--heartbeat-period", str(args.heartbeat_period)]
    env = {k: v for k, v in os.environ.items() if k != "RAILC_HIL_INTERPRETED"}
    if build == "interpreted":
        env["RAILC_HIL_INTERPRETED"] = "1"
    done = subprocess.run(command, capture_output=True, text=True, timeout=args.seconds * 3 + 120, cwd=ROOT,
                          env=env)
    if done.returncode != 0:
        raise SystemExit(f"case {name} failed ({done.returncode}):\n{done.stderr}")
    return json.loads(done.stdout.splitlines()[-1])


def median_of(passes: list[dict]) -> dict:
    """One case's passes as one row: the median of each statistic, the sums of overruns and beats."""
    row = dict(passes[-1])
    for key in ("lateness_median", "lateness_p99", "lateness_p999", "lateness_max", "others_cpu"):
        row[key] = statistics.median(p[key] for p in passes)
    for key in ("overruns", "beats", "dropped"):
        row[key] = sum(p[key] for p in passes)
    row["fifo"] = all(p["fifo"] for p in passes)
    aborted = [p for p in passes if p["status"] != "completed"]
    row["status"], row["reason"] = (aborted[0]["status"], aborted[0]["reason"]) if aborted else ("completed", None)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each case's pass")
    parser.add_argument("--repeat", type=int, default=3, help="passes per case, interleaved (default: %(default)s)")
    parser.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority of the loop (0: normal)")
    parser.add_argument("--cpu", type=int, default=-1, help="pin the loop to this CPU (-1: do not pin)")
    parser.add_argument("--heartbeat-period", type=float, default=CanOptions.model_fields["master_heartbeat_period"]
                        .default, help="s between master heartbeats (default: the CAN driver's, %(default)s)")
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of %(default)s")
    parser.add_argument("--builds", default="compiled,interpreted",
                        help="builds of the tick path (default: %(default)s)")
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(run_case(args.case, args)))
        return
    cases = [(name, build) for name in args.cases.split(",") for build in args.builds.split(",")]
    runs: dict[str, list[dict]] = {f"{name} [{build}]": [] for name, build in cases}
    runs[SLEEPER] = []
    with tempfile.TemporaryDirectory(prefix="bench-gil-sleeper-") as tmp:
        sleeper = build_sleeper(Path(tmp))
        for r in range(args.repeat):  # interleaved, so a burst of other load spreads over the cases
            for name, build in cases:
                print(f"running {name} [{build}] ({r + 1}/{args.repeat}) ...", file=sys.stderr, flush=True)
                runs[f"{name} [{build}]"].append(run_child(name, build, args))
            runs[SLEEPER].append(run_sleeper(sleeper, args))
    results = {name: median_of(passes) for name, passes in runs.items()}
    print(f"{'lateness (us), 1 kHz':<34} {'median':>9} {'p99':>9} {'p99.9':>9} {'max':>9}  {'overruns':>8}  "
          f"{'threads':>7}  notes")
    base = results.get("bare [compiled]") or results.get("bare [interpreted]")
    c = results[SLEEPER]
    for name, r in results.items():
        notes = ("SCHED_FIFO" if r["fifo"] else "normal scheduling") + (f", {r['beats']} beats" if r["beats"] else "")
        notes += f", {r['dropped']} dropped" if r["dropped"] else ""
        notes += "" if r["status"] == "completed" else f", ABORTED: {r['reason']}"
        if base is not None and r is not base and r is not c:
            notes += (f"; vs bare p99 {(r['lateness_p99'] - base['lateness_p99']) * 1e6:+.1f}, "
                      f"p99.9 {(r['lateness_p999'] - base['lateness_p999']) * 1e6:+.1f}")
        if r is not c:
            notes += (f"; / C sleeper p99 {r['lateness_p99'] / c['lateness_p99']:.2f}x, "
                      f"p99.9 {r['lateness_p999'] / c['lateness_p999']:.2f}x")
        print(f"{name:<34} {us(r['lateness_median'])} {us(r['lateness_p99'])} {us(r['lateness_p999'])} "
              f"{us(r['lateness_max'])}  {r['overruns']:>8}  {r['others_cpu'] * 100:6.1f}%  {notes}")
    print("threads: CPU time of every thread but the loop's, per second of the pass (Python threads hold the GIL "
          "for theirs)")
    print(f"median over {args.repeat} passes of {args.seconds:g} s per case (overruns, beats: sums), "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, cpu pin {args.cpu}, "
          f"heartbeat every {args.heartbeat_period:g} s")


if __name__ == "__main__":
    main()
