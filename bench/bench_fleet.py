"""A fleet under load: N emulated arms (each its own `railc-hil daemon` process, the built-in
plant on the real-time clock, telemetry on) through one router (eclipse-zenoh in router mode,
its own process), first with nobody watching, then watched by the web view (with headless
Chromium on its page), the Foxglove bridge (with a WebSocket client subscribed to every pass
topic) and two `railc-hil monitor --fleet` (one in tmux as a person would have it, one on a
pipe), then with nobody watching again.

    .venv/bin/python bench/bench_fleet.py [--arms 20] [--passes 12] [--duration 1.0]
        [--config configs/paper-10ms.toml] [--priority 0] [--quick]

The robots run the paper's Ts = 10 ms config by default: twenty 1 kHz loops (configs/sim.toml)
do not fit on this machine's 2 cores even unwatched. Reports: nothing lost on the reliable
keys (every watcher against every robot's store), the time from a pass's end (the robot's
`idle` status, stamped right after the summary is handed to telemetry) to the web page drawing
it, the robots' wake-up lateness and overruns per pass with and without watchers, and the
bytes per pass of one arm on each key (docs/fleet.md has the arithmetic for 1,000 arms). The
machine is shared: read the spreads.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from railc_hil.data.store import Store  # noqa: E402
from railc_hil.telemetry.publisher import iteration_payload  # noqa: E402
from tests.browser import Browser, PageError, chromium_path  # noqa: E402
from tests.fleet_rig import free_port, router_config  # noqa: E402

RAILC = [sys.executable, "-m", "railc_hil.app.cli"]


def run_router(port: int) -> None:
    session = zenoh.open(router_config(port))
    print("ready", flush=True)
    try:
        signal.sigwait({signal.SIGTERM, signal.SIGINT})
    finally:
        session.close()


def robot_files(folder: Path, name: str, endpoint: str, base: Path, passes: int, duration: float,
                priority: int) -> Path:
    """The ``base`` config as a daemon of its own: real-time clock without busy-waiting (20
    loops share 2 cores), SCHED_FIFO ``priority`` (0: normal scheduling), a ``duration`` s
    trajectory, ``passes`` passes back to back, no plots."""
    home = folder / name
    home.mkdir(parents=True)
    (home / "z.json5").write_text(json.dumps({"mode": "client", "scouting": {"multicast": {"enabled": False}},
                                              "connect": {"endpoints": [endpoint]}}))
    text = base.read_text()
    # what it extends is found beside ``base``, not beside the copy
    text = re.sub(r'^extends = "([^"/][^"]*)"', lambda m: f'extends = "{base.parent / m.group(1)}"', text, flags=re.M)
    text = re.sub(r"^duration = .*\n", "", text, flags=re.M)  # the base's own, if it has one
    text = re.sub(r"^\[timing\]\n", f"[timing]\nduration = {duration}\n", text, count=1, flags=re.M)
    text += f'\n[store]\npath = "{home / "store.sqlite"}"\n\n[output]\nplots = false\n'
    text += (f'\n[clock]\nkind = "realtime"\nspin = 0.0\nmax_consecutive_overruns = 1000000\npriority = {priority}\n'
             f'[service]\npasses = {passes}\nperiod = 0.0\n'
             f'[telemetry]\nenabled = true\nrequired = true\nrobot = "{name}"\nzenoh_config = "z.json5"\n')
    (home / "robot.toml").write_text(text)
    return home


def stored(home: Path) -> tuple[int, list[dict]]:
    """(run id, the summaries as the robot publishes them) of a robot's newest run, read-only."""
    with Store(home / "store.sqlite", read_only=True) as store:
        run_id = store.runs()[-1].id
        return run_id, [json.loads(iteration_payload(run_id, s))["summary"] for s in store.summaries(run_id)]


class Recorder:
    """The bench's own subscriber, in every phase: every robot's status times (when it was up,
    when each pass started and ended); with ``keys`` railc/@v1/** (the watched phase) also the
    summaries and the bytes per key kind."""

    def __init__(self, endpoint: str, keys: str = "railc/@v1/*/*/status") -> None:
        conf = zenoh.Config.from_json5(json.dumps({"mode": "client", "scouting": {"multicast": {"enabled": False}},
                                                   "connect": {"endpoints": [endpoint]}}))
        self.session = zenoh.open(conf)
        self.lock = threading.Lock()
        self.ends: dict[tuple[str, int, int], float] = {}  # (robot, run, pass) -> wall time the pass ended
        self.starts: dict[tuple[str, int], float] = {}  # (robot, pass) -> wall time it started running
        self.up: dict[str, float] = {}  # robot -> its first status (telemetry up, before its first pass)
        self.bytes: dict[str, int] = defaultdict(int)
        self.counts: dict[str, int] = defaultdict(int)
        self.iterations: dict[tuple[str, int, int], dict] = {}
        self.sub = self.session.declare_subscriber(keys, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        robot, leaf = parts[2], "/".join(parts[4:])
        # run/<r>/iteration/<i> and the like by their kind; run/<r> (the run's descriptor) as run/*
        kind = ("/".join(["run/*", *parts[6:7]])) if leaf.startswith("run/") else leaf
        payload = sample.payload.to_bytes()
        with self.lock:
            self.bytes[kind] += len(payload) + (len(sample.attachment.to_bytes()) if sample.attachment else 0)
            self.counts[kind] += 1
            if leaf == "status":
                s = json.loads(payload)
                self.up.setdefault(robot, s["time"])
                if s["state"] == "running":
                    self.starts.setdefault((robot, s["iteration"]), s["time"])
                if s["state"] in ("idle", "stopped") and s["run_id"] is not None and s["iteration"] > 0:
                    self.ends.setdefault((robot, s["run_id"], s["iteration"] - 1), s["time"])
            elif leaf == "iteration":
                m = json.loads(payload)
                self.iterations[(robot, m["run_id"], m["summary"]["iteration"])] = m["summary"]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


class FoxgloveClient:
    """A WebSocket client of the bridge that subscribes to every /<robot>/<arm>/pass topic."""

    def __init__(self, port: int) -> None:
        self.passes: set[tuple[str, int, int]] = set()
        self.advertised: set[str] = set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(port,), daemon=True)
        self.thread.start()

    def _run(self, port: int) -> None:
        from websockets.sync.client import connect

        for _ in range(100):
            try:
                ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None)
                break
            except OSError:
                time.sleep(0.1)
        subscribed: dict[int, str] = {}
        with ws:
            while not self.stop.is_set():
                try:
                    message = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(message, str):
                    m = json.loads(message)
                    if m["op"] == "advertise":
                        new = [c for c in m["channels"] if c["topic"].endswith("/pass")]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": c["id"], "channelId": c["id"]} for c in new]}))
                        subscribed.update({c["id"]: c["topic"] for c in new})
                        self.advertised.update(c["topic"] for c in new)
                elif message[0] == 1:
                    (sub,) = struct.unpack_from("<I", message, 1)
                    m = json.loads(message[13:])
                    self.passes.add((subscribed[sub].split("/")[1], m["run_id"], m["summary"]["iteration"]))


def spread(values: list[float], unit: str, scale: float = 1.0) -> str:
    if not values:
        return "(none)"
    v = np.asarray(values) * scale
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return f"median {p50:.3g} {unit}  p90 {p90:.3g}  p99 {p99:.3g}  max {v.max():.3g}  (n = {v.size})"


def start(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen(args, cwd=ROOT, **kw)


def end(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def fleet_phase(folder: Path, endpoint: str, arms: int, base: Path, passes: int, duration: float,
                priority: int) -> list[Path]:
    """Start every robot's daemon, wait for all to exit; their homes."""
    homes = [robot_files(folder, f"r{k:02d}", endpoint, base, passes, duration, priority) for k in range(1, arms + 1)]
    daemons = [start([*RAILC, "daemon", "--config", str(h / "robot.toml")], stdout=subprocess.DEVNULL,
                     stderr=subprocess.PIPE) for h in homes]
    for d, h in zip(daemons, homes):
        if d.wait(600) != 0:
            raise SystemExit(f"{h.name}: daemon exited {d.returncode}: {d.stderr.read().decode()[-500:]}")
    return homes


def quiet_phase(folder: Path, endpoint: str, phase: tuple) -> dict[str, list[float]]:
    """The fleet with nobody watching but the bench's status recorder; its timing."""
    recorder = Recorder(endpoint)
    try:
        homes = fleet_phase(folder, endpoint, *phase)
        time.sleep(0.5)
    finally:
        recorder.close()
    return timing(homes, recorder)


def timing(homes: list[Path], recorder: Recorder) -> dict[str, list[float]]:
    """Lateness and overruns of the passes that started once every robot was up: 20 daemons
    starting at once (imports, store, Zenoh) load both cores for seconds, which is not what
    is measured here."""
    all_up = max(recorder.up.values()) + 0.5
    out: dict[str, list[float]] = defaultdict(list)
    for h in homes:
        for s in stored(h)[1]:
            if recorder.starts.get((h.name, s["iteration"]), 0.0) < all_up:
                continue
            t = s["timing"]
            for key in ("lateness_p99", "lateness_max"):
                out[key].append(t[key])
            out["overruns"].append(t["overruns"])
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--arms", type=int, default=20)
    parser.add_argument("--passes", type=int, default=12)
    parser.add_argument("--duration", type=float, default=1.0, help="s of trajectory per pass")
    parser.add_argument("--config", type=Path, default=ROOT / "configs/paper-10ms.toml",
                        help="the robots' base config (default: the paper's Ts = 10 ms; configs/sim.toml is 1 ms)")
    parser.add_argument("--priority", type=int, default=0,
                        help="the robots' SCHED_FIFO priority (0: normal scheduling; the unit file has 80)")
    parser.add_argument("--quick", action="store_true", help="5 arms, 3 passes")
    parser.add_argument("--router", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.router:
        run_router(args.router)
        return
    arms, passes = (5, 3) if args.quick else (args.arms, args.passes)
    binary, why = chromium_path()
    if binary is None:
        raise SystemExit(f"bench_fleet needs chromium for the web view: {why}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        router = start([sys.executable, __file__, "--router", str(port)], stdout=subprocess.PIPE, text=True)
        assert router.stdout.readline().strip() == "ready"
        procs: list[subprocess.Popen] = []
        try:
            scheduling = f"SCHED_FIFO {args.priority}" if args.priority else "normal scheduling"
            print(f"{arms} arms x {passes} passes of {args.duration:g} s ({args.config.name}, 50 Hz samples) through"
                  f" one router, robots at {scheduling}")
            phase = (arms, args.config, passes, args.duration, args.priority)
            quiet = {"before": quiet_phase(folder / "a", endpoint, phase)}
            watched = watch(folder, endpoint, phase, procs)
            quiet["after"] = quiet_phase(folder / "c", endpoint, phase)
        finally:
            for proc in procs:
                end(proc, signal.SIGINT)
            end(router)
        print("robots' wake-up lateness per pass (each pass's own p99 and max) and overruns per pass, passes that"
          " started once every robot was up:")
        for name, t in (("no watchers, before", quiet["before"]), ("watched", watched),
                        ("no watchers, after", quiet["after"])):
            print(f"   {name:20s} p99: {spread(t['lateness_p99'], 'us', 1e6)}")
            print(f"   {'':20s} max: {spread(t['lateness_max'], 'us', 1e6)}")
            print(f"   {'':20s} overruns per pass: {spread(t['overruns'], '')}")


def watch(folder: Path, endpoint: str, phase: tuple[int, Path, int, float, int],
          procs: list[subprocess.Popen]) -> dict[str, list[float]]:
    """The watched phase: start the watchers, run the fleet, check and report; its timing."""
    arms, _, passes, duration, _ = phase
    web_port, fox_port = free_port(), free_port()
    recorder = Recorder(endpoint, "railc/@v1/**")
    procs.append(start([*RAILC, "web", "--listen", f"127.0.0.1:{web_port}", "--connect", endpoint],
                       stdout=subprocess.DEVNULL))
    procs.append(start([*RAILC, "foxglove", "--listen", f"127.0.0.1:{fox_port}", "--connect", endpoint],
                       stdout=subprocess.DEVNULL))
    monitor_log = folder / "monitor.log"
    with monitor_log.open("w") as out:
        procs.append(start([*RAILC, "monitor", "--fleet", "--connect", endpoint], stdout=out))
    tmux = shutil.which("tmux")
    socket = str(folder / "tmux.sock")
    if tmux:
        subprocess.run([tmux, "-S", socket, "new-session", "-d", "-s", "fleet", "-x", "160", "-y", str(arms + 4),
                        f"cd {ROOT} && {' '.join(RAILC)} monitor --fleet --connect {endpoint}"], check=True)
    fox = FoxgloveClient(fox_port)
    browser = Browser(binary=chromium_path()[0], width=1400, height=900)
    try:
        for _ in range(100):
            try:
                browser.open(f"http://127.0.0.1:{web_port}/")
                browser.wait_for("document.getElementById('link').textContent === 'live'", 2)
                break
            except (AssertionError, PageError):  # not listening yet, or no snapshot within 2 s
                time.sleep(0.2)
        time.sleep(2.0)  # every watcher subscribed
        homes = fleet_phase(folder / "b", endpoint, *phase)
        time.sleep(2.0)
        drawn = browser.eval("window.railcDrawn")
        seen = browser.eval("window.railcSeen")
        charted = browser.eval("[...document.querySelectorAll('.card')].map(c => [c.dataset.key, "
                               "Number(c.querySelector('.where').textContent.match(/run (\\d+)/)[1]), "
                               "c.querySelector('.passes').railcChart.data[0]])")
        page_errors = list(browser.errors)
        browser.screenshot(Path(tempfile.gettempdir()) / "bench-fleet-web.png")
        screen = subprocess.run([tmux, "-S", socket, "capture-pane", "-p", "-t", "fleet"], capture_output=True,
                                text=True).stdout if tmux else ""
    finally:
        browser.close()
        fox.stop.set()
        fox.thread.join(5)
        if tmux:
            subprocess.run([tmux, "-S", socket, "kill-server"], capture_output=True)
        recorder.close()
    for proc in procs:
        end(proc, signal.SIGINT)
    procs.clear()
    expected = {}
    for h in homes:
        run_id, summaries = stored(h)
        for s in summaries:
            expected[(h.name, run_id, s["iteration"])] = s
    print(f"reliable keys: {len(expected)} passes stored by {len(homes)} robots")
    got = {
        "recorder (iteration key, byte-exact)": {k for k, s in recorder.iterations.items() if expected.get(k) == s},
        "web page": {(d["key"].split("/")[0], d["run"], d["iteration"]) for d in seen},
        "web page, on its cards' pass charts": {(key.split("/")[0], run, i) for key, run, xs in charted for i in xs},
        "foxglove client (pass topics)": fox.passes,
        "monitor --fleet on a pipe": {k for k in expected
                                      if f"{k[0]}/arm run {k[1]}: {k[2]:4d}  " in monitor_log.read_text()},
    }
    for name, keys in got.items():
        print(f"   {name:38s} {len(keys & expected.keys())} of {len(expected)}, missing "
              f"{sorted(expected.keys() - keys)[:5]}")
    print(f"   (the foxglove client saw {len(fox.advertised)} pass topics advertised)")
    print(f"   web page errors: {page_errors[:3] or 'none'}")
    if tmux:
        lines = [line for line in screen.split("\n") if line.startswith("r") and "/arm" in line]
        print(f"   monitor --fleet in tmux: {len(lines)} arm lines on screen, "
              f"{sum(1 for line in lines if line.split()[1:4] == ['GONE(stopped)', '1', str(passes)])} GONE(stopped) "
              f"at pass {passes} (the daemons exited)")
    latencies = [d["drawn"] / 1e3 - recorder.ends[(d["key"].split("/")[0], d["run"], d["iteration"])]
                 for d in drawn if (d["key"].split("/")[0], d["run"], d["iteration"]) in recorder.ends]
    print(f"pass end -> drawn on the web page: {spread(latencies, 'ms', 1e3)}")
    print(f"traffic per pass of one arm ({duration:g} s trajectory, as the recorder received it):")
    for kind in sorted(recorder.bytes):
        n = recorder.counts[kind]
        print(f"   {kind:20s} {n / len(expected):7.1f} messages {recorder.bytes[kind] / len(expected):10.0f} B")
    return timing(homes, recorder)


if __name__ == "__main__":
    main()
