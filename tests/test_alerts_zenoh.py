"""The measured symptoms of issue 24 end to end: the commands as processes, their telemetry
through a Zenoh router on tcp/127.0.0.1 (multicast scouting off), watched as `monitor --fleet`
watches (railc_hil.telemetry.monitor.Feed):

- configs/sim.toml with --law railc drifts (q2 from 1.4e-4 to 1e-2 over passes 26-35): a
  divergence alert;
- configs/paper-10ms.toml with --law railc drives q2 into its 100 N·m limit and its error up
  until the guard rolls it back: divergence, saturation and guard alerts, in the journal at err
  and warning;
- a daemon stopped by SIGTERM in the middle of a pass: no alert at all, and the arm shows
  stopped.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from railc_hil.data.store import Store
from railc_hil.telemetry.fleet_monitor import fleet_lines
from railc_hil.telemetry.monitor import Feed
from tests.conftest import CONFIGS
from tests.fleet_rig import router, watcher, zenoh_file
from tests.test_telemetry_zenoh import wait_for

ALERTS = "railc/@v1/*/*/alert"


def robot_toml(folder: Path, base: str, endpoint: str, extra: str = "") -> Path:
    """A config extending a shipped one, its store and plots in ``folder``, its telemetry a
    client of the router at ``endpoint``."""
    zfile = zenoh_file(folder / "z.json5", mode="client", connect=[endpoint])
    path = folder / "robot.toml"
    path.write_text(f'extends = "{CONFIGS / base}"\n[store]\npath = "{folder / "store.sqlite"}"\n'
                    f'[output]\nplots_dir = "{folder / "plots"}"\nplots = false\n'
                    f'[telemetry]\nenabled = true\nrequired = true\nzenoh_config = "{zfile}"\n{extra}')
    return path


@dataclass
class Watching:
    """A watcher's Feed (what `monitor` shows) and every alert message, in arrival order."""

    feed: Feed
    alerts: list[dict] = field(default_factory=list)

    def pump(self, seconds: float = 0.2) -> None:
        """Apply what the feed has received (as the monitor's loop does)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.feed.next(0.05)

    def until(self, condition, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.pump(0.1)
        return True


@contextmanager
def watched_fleet() -> Iterator[tuple[str, Watching]]:
    with router() as endpoint, watcher(endpoint) as session:
        watching = Watching(Feed(session, samples=False, timeout=1.0))
        subscriber = session.declare_subscriber(ALERTS, lambda s: watching.alerts.append(
            json.loads(s.payload.to_bytes())))
        try:
            yield endpoint, watching
        finally:
            subscriber.undeclare()
            watching.feed.close()


def stored_passes(path: Path) -> int:
    """Passes committed to the store at ``path`` so far (0 while it does not exist yet)."""
    try:
        with Store(path, read_only=True) as store:
            return sum(len(store.summaries(run.id)) for run in store.runs())
    except Exception:  # not created yet, or created between the look and the open
        return 0


def railc(folder: Path, *args: str, env: dict | None = None, stderr=subprocess.PIPE) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", *args], cwd=folder, env=env, text=True,
                            stdout=subprocess.DEVNULL, stderr=stderr)


def finished(proc: subprocess.Popen, timeout: float) -> str:
    """Wait for a process of this test (killed by its PID if it overstays); its stderr."""
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate(timeout=10)
        raise AssertionError(f"{proc.args} did not end within {timeout} s: {err}") from None
    return err or ""


def test_sim_railc_drift_raises_a_divergence_alert(tmp_path) -> None:
    with watched_fleet() as (endpoint, watching):
        config = robot_toml(tmp_path, "sim.toml", endpoint)
        run = railc(tmp_path, "run", "--config", str(config), "--law", "railc", "--iterations", "32", "-q")
        err = finished(run, 240)
        assert run.returncode == 0, err
        assert watching.until(lambda: any(a["kind"] == "divergence" for a in watching.alerts), 10), err
        divergence = [a for a in watching.alerts if a["kind"] == "divergence"]
        assert divergence[0]["message"].startswith("q2: max|e| grew "), divergence
        assert 28 <= divergence[0]["pass"] <= 31 and divergence[0]["run"] == 1
        assert divergence[0]["severity"] == "error"
        assert f"ERROR railc_hil.alerts: divergence alert, run 1 pass {divergence[0]['pass']}: q2: " in err
        with Store(tmp_path / "store.sqlite") as store:  # the alert is about what the store holds
            q2 = [s.max_abs_error[1] for s in store.summaries(1)]
        assert q2[divergence[0]["pass"]] / min(q2[20:]) > 10
        assert watching.until(lambda: "deicer/arm" in "\n".join(fleet_lines(watching.feed.state)), 5)
        view = watching.feed.state.view("deicer", "arm")
        assert watching.until(lambda: any("divergence" in a for a in view.alerts), 5), view.alerts
        line = next(x for x in fleet_lines(watching.feed.state) if x.startswith("deicer/arm"))
        assert "divergence, run 1 pass" in line  # `monitor --fleet`'s ALERTS column


def test_paper_10ms_railc_raises_divergence_saturation_and_guard_alerts_into_the_journal(tmp_path) -> None:
    with watched_fleet() as (endpoint, watching):
        config = robot_toml(tmp_path, "paper-10ms.toml", endpoint, extra="[service]\npasses = 42\n")
        config.write_text(config.read_text() + '[learning]\nlaw = "railc"\n')
        log = tmp_path / "daemon.log"
        with open(log, "w") as stderr:  # stderr as the journal's stream: lines carry syslog priorities
            st = os.fstat(stderr.fileno())
            env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
            env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
            daemon = railc(tmp_path, "daemon", "--config", str(config), env=env, stderr=stderr)
            finished(daemon, 240)
        journal = log.read_text()
        assert daemon.returncode == 0, journal
        kinds = {"divergence", "saturation", "guard"}
        assert watching.until(lambda: kinds <= {a["kind"] for a in watching.alerts}, 10), watching.alerts
        first = {kind: next(a for a in watching.alerts if a["kind"] == kind) for kind in kinds}
        assert first["saturation"]["message"] == "q2: command at its limit 100 N·m for 1 sample of the pass"
        assert first["divergence"]["message"].startswith("q2: max|e| grew ")
        assert first["saturation"]["pass"] <= first["divergence"]["pass"]  # q2 ran into its limit, then away
        guards = [a for a in watching.alerts if a["kind"] == "guard"]  # and the guard rolled it back
        assert any(g["pass"] >= first["divergence"]["pass"] and "rolled back" in g["message"] for g in guards)
        assert {a["kind"] for a in watching.alerts} <= kinds  # no fault, overrun or watchdog here
        for kind, a in first.items():
            priority = 3 if a["severity"] == "error" else 4
            assert f"<{priority}>railc_hil.alerts: {kind} alert, run 1 pass {a['pass']}: {a['message']}\n" in journal


@pytest.mark.parametrize("passes", [0, 3], ids=["until-stopped", "counted"])
def test_a_daemon_stopped_by_sigterm_or_its_count_raises_no_alert_and_shows_stopped(tmp_path, passes) -> None:
    with watched_fleet() as (endpoint, watching):
        config = robot_toml(tmp_path, "sim.toml", endpoint, extra=f"[service]\npasses = {passes}\n")
        daemon = railc(tmp_path, "daemon", "--config", str(config))
        try:
            view = watching.feed.state.view("deicer", "arm")
            if passes == 0:  # SIGTERM once pass 0 is stored: it lands in pass 1 or just before it starts
                # Known from the store, not the watcher: a loaded machine delayed the watcher's view by 26
                # passes once, long enough for sim.toml's RAILC to meet its limit (a real alert) first.
                assert wait_for(lambda: stored_passes(tmp_path / "store.sqlite") >= 1, 60), daemon.poll()
                os.kill(daemon.pid, signal.SIGTERM)
            err = finished(daemon, 60)
        finally:
            if daemon.poll() is None:
                daemon.kill()
        assert daemon.returncode == 0, err
        assert watching.until(lambda: view.alive is False, 10)
        watching.pump(0.5)
        with Store(tmp_path / "store.sqlite") as store:
            (run,) = store.runs()
            last = store.summaries(run.id)[-1]
        if passes == 0:
            # in a pass it ends that pass; between two (after a commit) the run ends before the next
            assert run.status == "interrupted", run.status
            assert (last.status, last.reason) in {("aborted", "stopped by SIGTERM"), ("completed", None)}, last
        else:
            assert run.status == "completed" and last.status == "completed"
        assert watching.alerts == [] and view.alerts == []
        assert view.status["state"] == "stopped"
        (line,) = fleet_lines(watching.feed.state)[1:]
        assert line.split()[1] == "GONE(stopped)" and "alert" not in line.lower() and "fault" not in line
        assert "railc_hil.alerts" not in err
