"""The watchers under a telemetry flood and a robot's clock steps (issue 25, classes 4 and 5).

    .venv/bin/python bench/bench_watcher_faults.py [--seconds 60] [--rate 10000] [--clients 200]
    .venv/bin/python bench/bench_watcher_faults.py --short      (10 s at 2,000/s, 20 clients: to try it)

A forger, a plain Zenoh peer of this process listening on tcp/127.0.0.1 (multicast scouting
off), puts to robots' keys; the watchers are the real commands in processes of their own,
connected to it as clients: ``railc-hil monitor`` and ``monitor --fleet`` on pseudo-terminals
(so they redraw as on a person's screen) and ``railc-hil web``, with ``--clients`` SSE
connections that never read a byte and one page that reads (a child process of its own).

- **flood**: ``--rate`` forged pass summaries (``--kind samples``: live-sample batches) a second
  for ``--seconds``: 60 % to one arm (``flood/arm``, a new run every 5,000 messages), 40 % to
  2,000 arms in turn (``f0000/arm`` ..., more than a watcher keeps). Measured per watcher: RSS
  before and its peak growth, CPU seconds, the dropped count each shows (monitor and fleet
  title lines, the web's ``dropped``), the snapshot a page connecting after the flood gets, how
  many of the never-reading clients the web view let go, and whether each still answers after
  (its screen's clock moves, GET / answers).
- **clock**: ``clock/arm`` with its own session and sequence numbers: statuses with the robot's
  clock stepped back an hour, then one dated an hour ahead followed by the real "aborted". The
  state must keep moving and the aborted must show, in ``monitor --robot clock``, the fleet
  table and the web page, within 10 s each.

Targets (issue 25): 0 tracebacks, 0 hangs, RSS growth at most 40 MB per watcher.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import multiprocessing
import os
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import termios
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from railc_hil.telemetry import publisher as tm  # noqa: E402

RAILC = [sys.executable, "-m", "railc_hil.app.cli"]
RSS_TARGET = 40.0  # MB
SHOW_WITHIN = 10.0  # s for a state to show
SUMMARY = ('{"run_id":%d,"store":"forged","summary":{"iteration":%d,"law":"railc","status":"completed",'
           '"max_abs_error":[%.3e,0.01,0.02],"rms_error":[0.05,0.005,0.01],"peak_torque":[10.0,5.0,3.0],'
           '"saturated_samples":[0,0,0],"kp":[30.0,30.0,30.0],"kd":[30.0,30.0,30.0],"reason":null}}')


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the watchers ---------------------------------------------------------------------------------


class Watcher:
    """A watcher command in a process of its own: on a pseudo-terminal of 200 x 50 (its newest
    output kept) or a pipe; its RSS and CPU from /proc; its stderr in a file."""

    def __init__(self, name: str, args: list[str], folder: Path, terminal: bool) -> None:
        self.name, self.screen, self.lock = name, "", threading.Lock()
        self.stderr_path = folder / f"{name}.stderr"
        stderr = self.stderr_path.open("wb")
        if terminal:
            master, slave = os.openpty()
            fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 200, 0, 0))
            self.proc = subprocess.Popen(args, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=slave, stderr=stderr)
            os.close(slave)
            self.master: int | None = master
            threading.Thread(target=self._read, daemon=True).start()
        else:
            self.master = None
            self.proc = subprocess.Popen(args, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=stderr)
        self.peak_rss = 0.0

    def _read(self) -> None:
        tail = ""
        while True:
            try:
                ready, _, _ = select.select([self.master], [], [], 0.5)
                if not ready:
                    continue
                data = os.read(self.master, 65536).decode(errors="replace")
            except OSError:
                return
            if not data:
                return
            tail = (tail + data)[-200_000:]
            at = tail.rfind("\x1b[H\x1b[2J")  # the newest whole screen
            with self.lock:
                self.screen = tail[at + 7:] if at >= 0 else tail

    def last_screen(self) -> str:
        with self.lock:
            return self.screen

    def rss(self) -> float:
        """MB resident now (and the peak seen so far updated)."""
        text = Path(f"/proc/{self.proc.pid}/status").read_text()
        mb = int(re.search(r"VmRSS:\s+(\d+)", text).group(1)) / 1024
        self.peak_rss = max(self.peak_rss, mb)
        return mb

    def cpu(self) -> float:
        """CPU seconds used so far (user + system, every thread)."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def threads(self) -> int:
        return int(re.search(r"Threads:\s+(\d+)", Path(f"/proc/{self.proc.pid}/status").read_text()).group(1))

    def tracebacks(self) -> int:
        return self.stderr_path.read_text(errors="replace").count("Traceback")

    def stop(self) -> tuple[int | None, bool]:
        """Ctrl-C, as a person ends it: (exit status, whether it hung past 15 s)."""
        self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(15), False
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(), True


def dropped_on(screen: str) -> int | None:
    found = re.search(r"(\d+) messages dropped", screen)
    return int(found.group(1)) if found else None


def wait_until(condition: Callable[[], bool], timeout: float, since: float | None = None) -> float | None:
    """Seconds from ``since`` (monotonic; default now) until ``condition`` held, or None if
    ``timeout`` s passed first."""
    start = time.monotonic() if since is None else since
    while not condition():
        if time.monotonic() - start > timeout:
            return None
        time.sleep(0.05)
    return time.monotonic() - start


# -- web pages: a child process (the forger's GIL stays the forger's) ------------------------------


FIRST_EVENT = re.compile(rb"\r\n\r\n.*?data: (.*?)\n\n", re.S)


def sse_events(sock: socket.socket) -> tuple[str, bytes]:
    """Read an SSE response's first event: (its JSON text, what came after it); ValueError if
    the stream ends first."""
    data = b""
    while (found := FIRST_EVENT.search(data)) is None:
        chunk = sock.recv(1 << 20)
        if not chunk:
            raise ValueError("the event stream ended before its first event")
        data += chunk
    return found.group(1).decode(), data[found.end():]


def open_events(port: int, rcvbuf: int | None = None) -> socket.socket:
    sock = socket.socket()
    if rcvbuf is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.connect(("127.0.0.1", port))
    sock.sendall(b"GET /events HTTP/1.1\r\nHost: bench\r\n\r\n")
    return sock


def pages(port: int, clients: int, commands: multiprocessing.Queue, results: multiprocessing.Queue) -> None:
    """The never-reading clients and one reading page, until told "stop"; then what was seen."""
    idle = [open_events(port, rcvbuf=4096) for _ in range(clients)]
    heads: dict[str, dict] = {}
    seen = {"connections": 0, "dropped": 0, "snapshots": []}
    stop = threading.Event()

    def reader() -> None:
        while not stop.is_set():
            try:
                sock = open_events(port)
                seen["connections"] += 1
                first, rest = sse_events(sock)
                snapshot = json.loads(first)
                seen["snapshots"].append(len(first))
                seen["dropped"] = max(seen["dropped"], snapshot.get("dropped", 0))
                for arm in snapshot["arms"]:
                    if arm["key"].startswith("clock/"):
                        heads[arm["key"]] = arm
                buffer = rest
                while not stop.is_set():
                    *lines, buffer = buffer.split(b"\n\n")
                    for line in lines:
                        if line.startswith(b'data: {"type": "arm"') and b'"clock/' in line[:80]:
                            head = json.loads(line[6:])["arm"]
                            heads[head["key"]] = head
                        elif line.startswith(b'data: {"type": "watcher"'):
                            seen["dropped"] = max(seen["dropped"], json.loads(line[6:])["dropped"])
                    chunk = sock.recv(1 << 20)
                    if not chunk:
                        break
                    buffer += chunk
                sock.close()
            except (OSError, ValueError):
                time.sleep(0.2)

    threading.Thread(target=reader, daemon=True).start()
    results.put(("ready", None))
    while True:
        command = commands.get()
        if command == "stop":
            break
        if command == "heads":
            results.put(("heads", dict(heads)))
        elif command == "idle":  # how many never-reading clients the server let go (EOF after its data)
            closed = 0
            for sock in idle:
                sock.setblocking(False)
                try:
                    while True:
                        data = sock.recv(1 << 20)
                        if not data:
                            closed += 1
                            break
                except BlockingIOError:
                    pass
                except OSError:
                    closed += 1
            results.put(("idle", closed))
        elif command == "snapshot":  # a page connecting now: its snapshot's size and dropped count
            sock = open_events(port)
            first, _ = sse_events(sock)
            sock.close()
            results.put(("snapshot", (len(first.encode()), json.loads(first).get("dropped"))))
    stop.set()
    results.put(("seen", {"connections": seen["connections"], "dropped": seen["dropped"]}))
    for sock in idle:
        sock.close()


class Pages:
    def __init__(self, port: int, clients: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.commands, self.results = ctx.Queue(), ctx.Queue()
        self.proc = ctx.Process(target=pages, args=(port, clients, self.commands, self.results), daemon=True)
        self.proc.start()
        assert self.results.get(timeout=60)[0] == "ready"

    def ask(self, command: str, timeout: float = 60) -> object:
        self.commands.put(command)
        kind, value = self.results.get(timeout=timeout)
        assert kind == command or (command == "stop" and kind == "seen"), (command, kind)
        return value


# -- the forger -----------------------------------------------------------------------------------


class Forger:
    def __init__(self, port: int) -> None:
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps({
            "mode": "peer", "scouting": {"multicast": {"enabled": False}},
            "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "connect": {"endpoints": []}})))
        self.flood = self.session.declare_publisher("railc/@v1/flood/arm/iteration")
        self.seq = 0

    def status(self, robot: str, state: str, iteration: int, stamp: float, reason: str | None = None,
               session: str = "bench-clock") -> None:
        self.session.put(f"railc/@v1/{robot}/arm/status", tm.status_payload(state, 1, iteration, reason, 0, stamp,
                                                                             "forged"),
                         attachment=tm.order_attachment(session, self.seq))
        self.seq += 1

    def flood_for(self, seconds: float, rate: int, kind: str) -> int:
        """``rate`` messages of ``kind`` a second for ``seconds``, in ticks of 10 ms; how many
        were put. Summaries: a new pass each; samples: batches of 5 records of 3 axes, a new pass
        every 250 batches (5 s at 50 Hz)."""
        sent, one, many = 0, 0, [0] * 2000
        body = tm.samples_payload(1, 0, [(k, k * 0.02, (0.1,) * 3, (0.0,) * 3, (0.01,) * 3, (1.0,) * 3)
                                         for k in range(5)])[tm.SAMPLES_HEADER.size:]
        flood = self.flood if kind == "summaries" else self.session.declare_publisher("railc/@v1/flood/arm/samples")

        def message(run: int, i: int) -> bytes:
            if kind == "summaries":
                return (SUMMARY % (run, i, 0.1 / (1 + i % 100))).encode()
            return tm.SAMPLES_HEADER.pack(run, i // 250, 3, 5) + body

        start = time.monotonic()
        while (now := time.monotonic() - start) < seconds:
            due = int(now * rate) - sent
            for _ in range(max(0, due)):
                if sent % 10 < 6:
                    flood.put(message(1 + one // 5000, one))
                    one += 1
                else:
                    k = (sent // 10) % 2000
                    leaf = "iteration" if kind == "summaries" else "samples"
                    self.session.put(f"railc/@v1/f{k:04d}/arm/{leaf}", message(1, many[k]))
                    many[k] += 1
                sent += 1
            time.sleep(0.01)
        return sent


# -- the run ---------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="flood duration (default 60)")
    parser.add_argument("--rate", type=int, default=10_000, help="forged summaries per second (default 10000)")
    parser.add_argument("--clients", type=int, default=200, help="SSE clients that never read (default 200)")
    parser.add_argument("--kind", choices=("summaries", "samples"), default="summaries",
                        help="what the flood forges: pass summaries (default) or live samples")
    parser.add_argument("--short", action="store_true", help="10 s at 2,000/s with 20 clients, to try it")
    args = parser.parse_args()
    if args.short:
        args.seconds, args.rate, args.clients = 10.0, 2000, 20
    folder = Path(tempfile.mkdtemp(prefix="bench-watchers-"))
    port, web_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    forger = Forger(port)
    watchers = [
        Watcher("monitor", [*RAILC, "monitor", "--connect", endpoint], folder, terminal=True),
        Watcher("fleet", [*RAILC, "monitor", "--fleet", "--connect", endpoint], folder, terminal=True),
        Watcher("web", [*RAILC, "web", "--listen", f"127.0.0.1:{web_port}", "--connect", endpoint], folder,
                terminal=False),
        Watcher("clock", [*RAILC, "monitor", "--robot", "clock", "--connect", endpoint], folder, terminal=True),
    ]
    monitor, fleet, web, clock = watchers
    report: dict[str, object] = {"flood": f"{args.rate} {args.kind}/s for {args.seconds:g} s",
                                 "clients": args.clients}
    hangs: list[str] = []
    try:
        # every watcher up and subscribed: a status they all show
        if wait_until(lambda: _answers(web_port), 60) is None:
            raise SystemExit("web did not start")
        page_set = Pages(web_port, args.clients)
        forger.status("clock", "idle", 0, time.time())
        for w in (monitor, fleet, clock):
            if wait_until(lambda w=w: "clock/arm" in w.last_screen(), 60) is None:
                raise SystemExit(f"{w.name} did not show the first status: {w.last_screen()[-300:]}")
        if wait_until(lambda: "clock/arm" in page_set.ask("heads"), 60) is None:
            raise SystemExit("the page did not show the first status")
        time.sleep(2)
        before = {w.name: (w.rss(), w.cpu()) for w in watchers}
        sampling = threading.Event()

        def sample() -> None:
            while not sampling.is_set():
                for w in watchers:
                    w.rss()
                time.sleep(0.5)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        start = time.monotonic()
        sent = forger.flood_for(args.seconds, args.rate, args.kind)
        flood_time = time.monotonic() - start
        report["sent"] = f"{sent} in {flood_time:.1f} s ({sent / flood_time:.0f}/s)"
        cpu_flood = {w.name: w.cpu() - before[w.name][1] for w in watchers}
        time.sleep(12)  # the backlog applied, the never-reading clients' send timeout (10 s) passed
        # still answering: the screens' clocks move, the web answers
        for w in (monitor, fleet, clock):
            stamp = re.search(r"\d\d:\d\d:\d\d", w.last_screen())
            if wait_until(lambda w=w, s=stamp: (n := re.search(r"\d\d:\d\d:\d\d", w.last_screen())) is not None
                          and (s is None or n.group(0) != s.group(0)), 10) is None:
                hangs.append(f"{w.name}: its screen stopped")
        if not _answers(web_port):
            hangs.append("web: GET / unanswered within 5 s")
        snapshot_bytes, snapshot_dropped = page_set.ask("snapshot")
        let_go = page_set.ask("idle")
        # the clock steps
        clock_times = clock_steps(forger, clock, fleet, page_set)
        sampling.set()
        sampler.join()
        seen = page_set.ask("stop")
        for w in watchers:
            w.rss()
        rows = []
        for w in watchers:
            rss0 = before[w.name][0]
            shown = (snapshot_dropped if w is web else dropped_on(w.last_screen()))
            rows.append((w.name, rss0, w.peak_rss - rss0, cpu_flood[w.name], shown))
        report["threads of web after"] = web.threads()
        report["snapshot"] = f"{snapshot_bytes / 1e6:.2f} MB for a page connecting after the flood"
        report["never-reading clients let go"] = f"{let_go} of {args.clients}"
        report["reading page"] = (f"{seen['connections']} connections (cut off and reconnected "
                                  f"{seen['connections'] - 1} times), largest dropped count seen {seen['dropped']}")
        report["clock"] = clock_times
    finally:
        results = {w.name: w.stop() for w in watchers}
        forger.session.close()
    tracebacks = {w.name: w.tracebacks() for w in watchers}
    hangs += [f"{name}: did not end on Ctrl-C" for name, (_, hung) in results.items() if hung]
    print(f"watcher fault benchmark: {report['flood']}, {report['clients']} SSE clients that never read")
    print(f"  sent {report['sent']}")
    print(f"  {'watcher':<8} {'RSS before':>10} {'growth':>8} {'CPU in flood':>13} {'dropped shown':>14}  exit")
    for name, rss0, growth, cpu, shown in rows:
        print(f"  {name:<8} {rss0:>7.1f} MB {growth:>5.1f} MB {cpu:>9.1f} s  {str(shown):>14}  "
              f"{results[name][0]}  {'OK' if growth <= RSS_TARGET else 'OVER 40 MB'}")
    for key in ("snapshot", "never-reading clients let go", "threads of web after", "reading page"):
        print(f"  {key}: {report[key]}")
    for what, took in report["clock"].items():
        print(f"  clock: {what}: {'NOT SHOWN' if took is None else f'{took:.2f} s'}")
    print(f"  tracebacks {sum(tracebacks.values())} {tracebacks}, hangs {len(hangs)} {hangs}")


def _answers(port: int) -> bool:
    try:
        return urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5).status == 200
    except OSError:
        return False


def clock_steps(forger: Forger, clock: Watcher, fleet: Watcher, page_set: Pages) -> dict[str, float | None]:
    """A robot's clock stepped back an hour, then a status dated an hour ahead and the real
    aborted: how long each watcher took to show the state moving and the aborted."""
    now = time.time()
    out: dict[str, float | None] = {}

    def web_shows(state: str, iteration: int) -> bool:
        head = page_set.ask("heads").get("clock/arm") or {}
        return (head.get("state"), head.get("iteration")) == (state, iteration)

    def line(w: Watcher) -> str:
        return next((x for x in w.last_screen().split("\n") if x.startswith("clock/arm")), "")

    forger.status("clock", "running", 1, now)
    forger.status("clock", "running", 2, now - 3600)  # stepped back an hour
    forger.status("clock", "running", 3, now - 3599)
    sent = time.monotonic()
    out["-1 h: monitor state line moves to pass 3"] = wait_until(
        lambda: "running  run 1  pass 3" in line(clock), SHOW_WITHIN, sent)
    out["-1 h: monitor warns of the skew"] = wait_until(lambda: re.search(r"clock 3[56]\d\d s behind", line(clock)),
                                                        SHOW_WITHIN, sent)
    out["-1 h: fleet shows pass 3"] = wait_until(lambda: line(fleet).split()[1:4] == ["running", "1", "3"],
                                                 SHOW_WITHIN, sent)
    out["-1 h: web shows pass 3"] = wait_until(lambda: web_shows("running", 3), SHOW_WITHIN, sent)
    forger.status("clock", "running", 4, time.time() + 3600)  # one dated an hour ahead
    forger.status("clock", "aborted", 4, time.time(), "drive fault (q2: DRIVE)")  # then the real one
    sent = time.monotonic()
    out["+1 h: monitor shows the later aborted"] = wait_until(lambda: "aborted  run 1  pass 4" in line(clock),
                                                              SHOW_WITHIN, sent)
    out["+1 h: fleet shows the later aborted"] = wait_until(lambda: line(fleet).split()[1:4] == ["aborted", "1", "4"],
                                                            SHOW_WITHIN, sent)
    out["+1 h: web shows the later aborted"] = wait_until(lambda: web_shows("aborted", 4), SHOW_WITHIN, sent)
    return out


if __name__ == "__main__":
    main()
