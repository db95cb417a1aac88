"""`railc-hil daemon` as a real subprocess, with NOTIFY_SOCKET on a datagram socket the test
binds: readiness, watchdog and status notifications, SIGTERM / SIGINT through the abort path
with exit status 0, a fault with exit status 3, and the pass schedule."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from railc_hil.data.store import Store
from railc_hil.runtime.session import EXIT_ABORTED
from tests.test_session import experiment_text, fault

STARTUP = 30.0  # s allowed for the interpreter, numpy and the first pass on a loaded machine


@dataclass
class Daemon:
    proc: subprocess.Popen
    sock: socket.socket
    log: Path
    store: Path
    received: list[tuple[float, str]] = field(default_factory=list)

    def wait_for(self, text: str, timeout: float = STARTUP) -> float:
        """Receive notifications until one contains ``text``; returns when it arrived."""
        for t, message in self.received:
            if text in message:
                return t
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(min(left, 0.5))
            try:
                message = self.sock.recv(4096).decode()
            except TimeoutError:
                if self.proc.poll() is not None:
                    break
                continue
            now = time.monotonic()
            self.received.append((now, message))
            if text in message:
                return now
        raise AssertionError(f"no {text!r} from the daemon (exit {self.proc.poll()}); got "
                             f"{[m for _, m in self.received]}; log:\n{self.log.read_text()}")

    def collect(self, seconds: float) -> None:
        """Receive whatever arrives during the next ``seconds``."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                self.received.append((time.monotonic(), self.sock.recv(4096).decode()))
            except TimeoutError:
                break

    def finish(self, timeout: float = 20.0) -> int:
        rc = self.proc.wait(timeout=timeout)
        self.sock.setblocking(False)
        try:
            while True:
                self.received.append((time.monotonic(), self.sock.recv(4096).decode()))
        except BlockingIOError:
            pass
        return rc

    def messages(self) -> list[str]:
        return [m for _, m in self.received]


@pytest.fixture
def start_daemon(tmp_path) -> Iterator:
    started: list[Daemon] = []
    folder = tempfile.mkdtemp(prefix="rhd-", dir="/tmp")  # AF_UNIX paths are limited to 107 bytes
    address = os.path.join(folder, "notify")

    def start(extra: str, duration: float = 0.5, watchdog_usec: int = 200000) -> Daemon:
        cfg = tmp_path / "daemon.toml"
        cfg.write_text(experiment_text(duration, extra))
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(address)
        env = {k: v for k, v in os.environ.items() if k != "WATCHDOG_PID"}
        env.update(NOTIFY_SOCKET=address, WATCHDOG_USEC=str(watchdog_usec))
        log = tmp_path / "daemon.log"
        with open(log, "w") as err:
            proc = subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", "daemon", "--config", str(cfg)],
                                    cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=err)
        daemon = Daemon(proc, sock, log, tmp_path / "var/railc-hil.sqlite")
        started.append(daemon)
        return daemon

    yield start
    for daemon in started:
        if daemon.proc.poll() is None:
            daemon.proc.kill()  # this test's own child, by its PID
            daemon.proc.wait(timeout=10)
        daemon.sock.close()
    if os.path.exists(address):
        os.unlink(address)
    os.rmdir(folder)


# wall-clock passes; a loaded test machine must not turn a stall into an overrun abort here
REALTIME_UNTIL_STOPPED = '[clock]\nkind = "realtime"\nmax_consecutive_overruns = 1000\n[service]\npasses = 0\n'


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_mid_pass_ends_safely_with_status_0(start_daemon, sig) -> None:
    daemon = start_daemon(REALTIME_UNTIL_STOPPED)  # 0.5 s passes in wall-clock time
    daemon.wait_for("READY=1")
    daemon.wait_for("pass 0 completed")
    time.sleep(0.25)  # into pass 1
    os.kill(daemon.proc.pid, sig)
    assert daemon.finish() == 0, daemon.log.read_text()
    messages = daemon.messages()
    assert messages[0] == "READY=1\nSTATUS=run 1 started\n" and messages[-1] == "STOPPING=1\n"
    assert "WATCHDOG=1\n" in messages[1:]

    reason = f"stopped by {sig.name}"
    with Store(daemon.store) as store:
        assert store.integrity_check() == "ok"
        (run,) = store.runs()
        assert (run.status, run.reason) == ("interrupted", reason)
        summaries = store.summaries(run.id)
        done = [s.iteration for s in summaries if s.status == "completed"]
        assert len(done) >= 1 and done == list(range(len(summaries) - 1))
        assert (summaries[-1].status, summaries[-1].reason) == ("aborted", reason)
        assert [p.iteration for p in store.profiles(run.id)] == done
    log = daemon.log.read_text()
    assert "axes disabled and closed" in log
    assert len(re.findall(r"^INFO railc_hil.runtime.session: pass \d+ completed: max\|e\| ", log, re.M)) == len(done)
    assert f"pass {len(done)} aborted: {reason}" in log
    assert f"STATUS=run 1: pass {len(done)} aborted\n" in messages


def test_fault_ends_the_daemon_with_status_3(start_daemon) -> None:
    daemon = start_daemon('[service]\npasses = 4\n' + fault("drive-fault", 1, 40, axis=1), duration=0.3)
    assert daemon.finish(timeout=60) == EXIT_ABORTED, daemon.log.read_text()
    assert daemon.messages()[-1] == "STOPPING=1\n" and "READY=1" in daemon.messages()[0]
    with Store(daemon.store) as store:
        (run,) = store.runs()
        assert (run.status, run.reason) == ("aborted", "drive fault (q2: DRIVE)")
        assert [s.status for s in store.summaries(run.id)] == ["completed", "aborted"]
    log = daemon.log.read_text()
    assert "ERROR railc_hil.runtime.session: pass 1 aborted: drive fault (q2: DRIVE)" in log
    assert "axes disabled and closed" in log


def test_counted_passes_on_a_period_then_exit_0(start_daemon) -> None:
    period = 0.4
    daemon = start_daemon(f"[service]\npasses = 2\nperiod = {period}\n", duration=0.3)
    ready = daemon.wait_for("READY=1")
    second = daemon.wait_for("pass 1 completed")
    assert daemon.finish(timeout=60) == 0, daemon.log.read_text()
    assert second - ready >= period - 0.05  # pass 1 started one period after the schedule began
    with Store(daemon.store) as store:
        (run,) = store.runs()
        assert run.status == "completed" and run.reason is None
        assert [s.status for s in store.summaries(run.id)] == ["completed", "completed"]
    assert "INFO railc_hil.app.daemon: run 1 completed" in daemon.log.read_text()
    assert "drift" not in daemon.log.read_text()  # two passes of RAILC are within what it lasts


def test_sigterm_while_waiting_for_the_next_pass(start_daemon) -> None:
    """Between passes the daemon keeps kicking the watchdog, and a signal ends it at once."""
    daemon = start_daemon("[service]\npasses = 0\nperiod = 30.0\n", duration=0.3)
    done = daemon.wait_for("pass 0 completed")
    daemon.collect(0.5)
    kicks = [t for t, m in daemon.received if m == "WATCHDOG=1\n" and t > done]
    signalled = time.monotonic()
    os.kill(daemon.proc.pid, signal.SIGTERM)
    assert daemon.finish(timeout=10) == 0, daemon.log.read_text()
    assert time.monotonic() - signalled < 5.0  # not the 30 s period
    assert len(kicks) >= 2, daemon.messages()
    with Store(daemon.store) as store:
        (run,) = store.runs()
        assert [s.status for s in store.summaries(run.id)] == ["completed"]  # nothing was in flight
        assert [p.iteration for p in store.profiles(run.id)] == [0]
    log = daemon.log.read_text()
    assert "axes disabled and closed" in log
    # sim.toml's RAILC until stopped: the journal gets the drift warning at start, before pass 0
    warning = "WARNING railc_hil.app.daemon: railc is known to drift after about 20 passes and passes until stopped"
    assert warning in log and log.index(warning) < log.index("pass 0 completed")


def test_a_watchdog_kept_waiting_is_an_alert(start_daemon) -> None:
    """WatchdogSec of 4 ms: the work between passes (learning, the commit) takes longer than its
    half, so the daemon says so, in the journal's words, before systemd would end it."""
    daemon = start_daemon("[service]\npasses = 2\n", duration=0.3, watchdog_usec=4000)
    assert daemon.finish(timeout=60) == 0, daemon.log.read_text()
    log = daemon.log.read_text()
    late = re.findall(r"^(WARNING|ERROR) railc_hil.alerts: watchdog alert, run 1 pass (\d): ([\d.e-]+) s without a "
                      r"watchdog keep-alive \(systemd ends the service after 0.004 s\)", log, re.M)
    assert late, log
    for level, _, gap in late:  # gaps beyond half of it, an error from the whole of it on (3 digits shown)
        assert float(gap) >= 0.002 and (float(gap) >= 0.00399 if level == "ERROR" else float(gap) <= 0.00401)
