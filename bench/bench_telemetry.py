"""What telemetry costs the control loop, and how fast its messages arrive, measured in one run
(the machine is shared and noisy: read the distributions, not single numbers).

    .venv/bin/python bench/bench_telemetry.py [--repeat 40] [--quick]

1. Publish cost on the loop thread: one ``on_sample`` call (an append to the bounded queue),
   and what that is per tick at 50 Hz (every 20th tick at 1 kHz) and at 1 kHz; then the
   per-tick wall time of whole passes (stepped clock, built-in plant) with and without
   telemetry, interleaved, which also counts the publisher thread's share of the GIL.
2. End-to-end latency over tcp/127.0.0.1 to a subscriber in another process (CLOCK_MONOTONIC
   is shared): from the session's ``on_pass`` call to the subscriber's callback, for the pass
   summary (JSON, ~0.7 kB) and the learned profile (6283 x 3 float64, 150 kB).
3. Loop timing on the real-time clock (Ts = 1 ms): wake-up lateness and overruns with no
   telemetry, with telemetry at 1 kHz samples and a live subscriber, and with a subscriber
   whose link stalled (the publisher thread held in Zenoh the whole time).
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.app.config import Config, parse_config
from railc_hil.data.metrics import IterationSummary
from railc_hil.telemetry import publisher as tm

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "railc/@v1/deicer/arm"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config_for(folder: Path, port: int | None, extra: str = "", duration: float | None = None,
               zenoh_extra: dict | None = None, **telemetry: object) -> Config:
    """configs/sim.toml with a store in ``folder`` and telemetry on tcp/127.0.0.1:``port``."""
    text = (ROOT / "configs/sim.toml").read_text() + f'\n[store]\npath = "{folder / "store.sqlite"}"\n'
    if duration is not None:
        text = text.replace("duration = 6.283185307179586", f"duration = {duration}")
    if port is not None:
        zfile = folder / f"z{port}.json5"
        zfile.write_text(json.dumps({"mode": "peer", "scouting": {"multicast": {"enabled": False}},
                                     "listen": {"endpoints": [f"tcp/127.0.0.1:{port}#so_sndbuf=4096"]},
                                     **(zenoh_extra or {})}))
        settings = {"enabled": True, "zenoh_config": str(zfile), **telemetry}
        text += "\n[telemetry]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in settings.items()) + "\n"
    return parse_config(text + extra, "bench", folder)


def spread(values: list[float], unit: str, scale: float) -> str:
    v = np.asarray(values) * scale
    p10, p50, p90, p99 = np.percentile(v, [10, 50, 90, 99])
    return (f"median {p50:.3g} {unit}  p10 {p10:.3g}  p90 {p90:.3g}  p99 {p99:.3g}  max {v.max():.3g}"
            f"  (n = {v.size})")


def subscriber_process(endpoint: str) -> subprocess.Popen:
    """This script again, as a subscriber printing 'kind iteration monotonic' per message."""
    return subprocess.Popen([sys.executable, __file__, "--subscriber", endpoint], stdout=subprocess.PIPE, text=True)


def run_subscriber(endpoint: str) -> None:
    session = tm.open_subscriber(endpoint, None)

    def seen(sample: zenoh.Sample) -> None:
        now = time.monotonic()
        leaf = str(sample.key_expr).rsplit("/", 1)[1]
        if leaf == "iteration":
            i = json.loads(sample.payload.to_bytes())["summary"]["iteration"]
        elif leaf == "profile":
            i = json.loads(sample.attachment.to_bytes())["iteration"]
        else:
            return
        print(f"{leaf} {i} {now!r}", flush=True)

    session.declare_subscriber(f"{PREFIX}/*", seen)
    print("ready", flush=True)
    threading.Event().wait()  # until the parent's SIGTERM ends the process


class FullSizeLaw:
    """The hooks' view of a law with a profile the size of the default experiment's."""

    iteration, kp, kd = 0, (30.0,) * 3, (30.0,) * 3
    feedforward = np.random.default_rng(1).normal(size=(6283, 3))


def summary(i: int) -> IterationSummary:
    err = [0.4 / (i + 1), 0.5 / (i + 1), 1.0 / (i + 1)]
    return IterationSummary(i, "railc", "completed", err, err, [50.0] * 3, [0] * 3, [30.0] * 3, [30.0] * 3,
                            timing={"ticks": 6283, "lateness_median": 2e-6, "lateness_p99": 2e-5,
                                    "lateness_p999": 4e-5, "lateness_max": 9e-5, "overruns": 0},
                            reset_error=[0.0] * 3)


def publish_cost(folder: Path, repeat: int) -> None:
    print("1. publish cost on the loop thread")
    port = free_port()
    config = config_for(folder, port)
    with tm.start_telemetry(config) as telemetry:
        tap = telemetry.session_hooks(1, FullSizeLaw(), 1e-3).on_sample
        q, e = (0.1, 0.2, 0.3), [1e-3, -2e-3, 3e-3]
        per_call = []
        for _ in range(repeat * 5):
            t0 = time.perf_counter_ns()
            for k in range(1000):
                tap(k, k * 1e-3, q, q, e, e)
            per_call.append((time.perf_counter_ns() - t0) / 1000)
        print(f"   on_sample call:              {spread(per_call, 'us', 1e-3)}")
        print(f"   per tick at 50 Hz (1 in 20): median {statistics.median(per_call) / 20 * 1e-3:.3g} us")
        print(f"   per tick at 1 kHz (every):   median {statistics.median(per_call) * 1e-3:.3g} us")

    variants = {"no telemetry": config_for(folder, None),
                "50 Hz samples": config_for(folder, free_port(), sample_rate=50.0),
                "1 kHz samples": config_for(folder, free_port(), sample_rate=1000.0)}
    ticks: dict[str, list[float]] = {name: [] for name in variants}
    runners = {}
    for name, cfg in variants.items():
        runners[name] = (cfg, tm.start_telemetry(cfg) if cfg.telemetry.enabled else tm.TelemetryOff())
    try:
        for _ in range(max(3, repeat // 4)):
            for name, (cfg, telemetry) in runners.items():
                reference = make_reference(cfg)
                law = make_law(cfg, reference.n_samples)
                hooks = telemetry.session_hooks(1, law, reference.sample_time)
                session = make_session(cfg, reference, law, None, None, hooks.on_pass, on_sample=hooks.on_sample,
                                       on_status=hooks.on_status)
                t0 = time.perf_counter()
                session.run(1)
                ticks[name].append((time.perf_counter() - t0) / reference.n_samples)
    finally:
        for _, telemetry in runners.values():
            telemetry.close()
    base = ticks["no telemetry"]
    for name, values in ticks.items():
        print(f"   whole pass, {name:14s} {spread(values, 'us/tick', 1e6)}")
        if values is not base:  # the fastest passes are the least disturbed by other load
            print(f"   {'':26s} vs none: median {(statistics.median(values) - statistics.median(base)) * 1e6:+.2f}"
                  f" us/tick, fastest {(min(values) - min(base)) * 1e6:+.2f} us/tick")


def latency(folder: Path, repeat: int) -> None:
    print("2. end-to-end latency, on_pass -> subscriber callback in another process, tcp/127.0.0.1")
    port = free_port()
    with tm.start_telemetry(config_for(folder, port)) as telemetry:
        proc = subscriber_process(f"tcp/127.0.0.1:{port}")
        try:
            assert proc.stdout.readline().strip() == "ready"
            while not telemetry.subscribed:
                time.sleep(0.01)
            arrivals: dict[tuple[str, int], float] = {}
            reader = threading.Thread(target=lambda: arrivals.update(
                ((kind, int(i)), float(t)) for kind, i, t in (line.split() for line in proc.stdout)), daemon=True)
            reader.start()
            hooks = telemetry.session_hooks(1, FullSizeLaw(), 1e-3)
            sent = {}
            for i in range(repeat):
                sent[i] = time.monotonic()
                hooks.on_pass(summary(i), None)
                time.sleep(0.05)
            time.sleep(0.5)
        finally:
            proc.terminate()
            proc.wait(timeout=10)
        reader.join(5)
    for kind in ("iteration", "profile"):
        delays = [arrivals[(kind, i)] - sent[i] for i in sent if (kind, i) in arrivals]
        print(f"   {kind:9s} {spread(delays, 'ms', 1e3)}   ({repeat - len(delays)} missing)")


def loop_timing(folder: Path, passes: int) -> None:
    print("3. loop timing, RealTimeClock Ts 1 ms, 2 s passes, interleaved: wake-up lateness (median of passes)")
    # no overrun abort: the point is the distribution, on a machine other work may stall
    realtime = '[clock]\nkind = "realtime"\nmax_consecutive_overruns = 1000000\n'
    sys.path.insert(0, str(ROOT))
    from tests.test_telemetry_zenoh import StallingRelay, block_timeout, stall_publisher

    def one_pass(cfg: Config, telemetry) -> dict:
        reference = make_reference(cfg)
        law = make_law(cfg, reference.n_samples)
        hooks = telemetry.session_hooks(1, law, reference.sample_time)
        session = make_session(cfg, reference, law, None, None, hooks.on_pass, on_sample=hooks.on_sample,
                               on_status=hooks.on_status)
        (done,) = session.run(1)
        return done.timing

    cases: dict[str, tuple] = {"no telemetry": (config_for(folder, None, realtime, 2.0), tm.TelemetryOff(), None)}
    opened: list = []
    try:
        for name, stalled in (("live subscriber, 1 kHz", False), ("stalled subscriber", True)):
            port = free_port()
            # the stalled link is kept, not closed by Zenoh after 1 s, for the whole measurement
            cfg = config_for(folder, port, realtime, 2.0, zenoh_extra=block_timeout(600_000_000), sample_rate=1000.0)
            telemetry = tm.start_telemetry(cfg)
            relay = StallingRelay(port)
            session = tm.open_subscriber(f"tcp/127.0.0.1:{relay.port}", None)
            opened.append((telemetry, relay, session))
            session.declare_subscriber(f"{PREFIX}/*", lambda sample: None)
            while not telemetry.subscribed:
                time.sleep(0.01)
            if stalled:
                stall_publisher(telemetry, relay)
            cases[name] = (cfg, telemetry, relay)
        results: dict[str, list[dict]] = {name: [] for name in cases}
        for _ in range(passes):
            for name, (cfg, telemetry, _) in cases.items():
                results[name].append(one_pass(cfg, telemetry))
        for name, timings in results.items():
            def med(key: str, scale: float = 1e6, runs: list[dict] = timings) -> float:
                return statistics.median(t[key] for t in runs) * scale

            print(f"   {name:22s} median {med('lateness_median'):6.2f} us  p99 {med('lateness_p99'):8.1f}  p99.9 "
                  f"{med('lateness_p999'):8.1f}  max {med('lateness_max'):8.1f} us  overruns "
                  f"{[t['overruns'] for t in timings]} of {timings[0]['ticks']} ticks")
        stalled_telemetry = cases["stalled subscriber"][1]
        print(f"   stalled: {len(stalled_telemetry.events)} events still queued, {stalled_telemetry.dropped} dropped")
    finally:
        for telemetry, relay, session in opened:
            relay.reading.set()  # the backlog goes out before the sessions close
            telemetry.close()
            session.close()
            relay.close()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=40)
    parser.add_argument("--quick", action="store_true", help="fewer repeats, one real-time pass per case")
    parser.add_argument("--subscriber", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.subscriber:
        run_subscriber(args.subscriber)
        return
    repeat = 10 if args.quick else args.repeat
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        publish_cost(folder, repeat)
        latency(folder, repeat)
        loop_timing(folder, 1 if args.quick else 3)


if __name__ == "__main__":
    main()
