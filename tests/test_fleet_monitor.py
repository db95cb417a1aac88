"""`railc-hil monitor --fleet`: one line per arm, alerts first, and nothing a peer sends reaches
the terminal as a control character; used as a person would, in tmux, with two robots (a
four-joint SCARA, and a de-icing arm that faults) and an impostor publishing escape sequences
through a router."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
import unicodedata
from dataclasses import replace
from pathlib import Path

import pytest

from railc_hil.hal.description import Joint
from railc_hil.telemetry import publisher as tm
from railc_hil.telemetry.fleet_monitor import fleet_lines, render_fleet
from railc_hil.telemetry.monitor import MonitorState, printable
from tests.descriptors import descriptor
from tests.fleet_rig import robot_config, router, watcher
from tests.test_telemetry_zenoh import run_passes, wait_for

ROOT = Path(__file__).resolve().parents[1]
HOSTILE = "\x1b[2J\x1b]0;owned\x07\r\n\x9b31m\u202e\u200b\x00\x7f"


def summary(i: int, status: str = "completed", reason: str | None = None, scale: float = 1.0) -> dict:
    err = [scale * 0.3 / (i + 1), scale * 0.02 / (i + 1), scale * 0.1 / (i + 1)]
    return {"iteration": i, "status": status, "reason": reason, "max_abs_error": err, "rms_error": err}


def fed(*events) -> MonitorState:
    state = MonitorState()
    for event in events:
        state.apply(event)
    return state


def status(state: str, i: int, run: int = 1, reason: str | None = None, t: float = 1.0) -> dict:
    return {"state": state, "run_id": run, "iteration": i, "reason": reason, "dropped": 0, "time": t}


def alert(kind: str, i: int, message: str, run: int = 1, severity: str = "error") -> dict:
    return {"kind": kind, "pass": i, "run": run, "message": message, "severity": severity, "time": 1.0}


def test_one_line_per_arm_alerts_first_then_gone() -> None:
    stop = "stopped by SIGTERM"
    state = fed(
        ("alive", "a", "arm", True), ("status", "a", "arm", status("running", 3)),
        *[("iteration", "a", "arm", {"run_id": 1, "summary": summary(i)}) for i in range(3)],
        ("alive", "z", "arm", True), ("status", "z", "arm", status("aborted", 1, reason="drive fault")),
        ("iteration", "z", "arm", {"run_id": 1, "summary": summary(0)}),
        ("iteration", "z", "arm", {"run_id": 1, "summary": summary(1, "aborted", "drive fault")}),
        ("alert", "z", "arm", alert("fault", 1, "drive fault")),
        ("alive", "m", "arm", True), ("status", "m", "arm", status("running", 0)), ("alive", "m", "arm", False),
        # a stop asked for: its pass is stored as aborted, the arm is stopped, and nothing alerts
        ("alive", "s", "arm", True), ("iteration", "s", "arm", {"run_id": 1, "summary": summary(0, "aborted", stop)}),
        ("status", "s", "arm", status("stopped", 0, reason=stop)),
        ("alive", "b", "arm", True),
        ("alert", "b", "arm", alert("saturation", 0, "q2: at its limit", severity="warning")),
    )
    head, *lines = fleet_lines(state)
    assert head.split()[:4] == ["ARM", "STATE", "RUN", "PASS"]
    assert [line.split()[0] for line in lines] == ["z/arm", "b/arm", "m/arm", "a/arm", "s/arm"]  # errors, warnings
    z, b, m, a, s = lines
    assert b.endswith("1  saturation, run 1 pass 0: q2: at its limit")
    assert z.split()[1:4] == ["aborted", "1", "1"] and z.endswith("1  fault, run 1 pass 1: drive fault")
    assert s.split()[1] == "stopped" and not state.view("s", "arm").alerts and "ALERT" not in s
    assert m.split()[1] == "GONE(running)"
    assert a.split()[1:5] == ["running", "1", "3", "█▄▁"]  # the trend: 0.3, 0.15, 0.1 on a log scale
    # the newest pass's max|e| per joint, j1..jn while the run's descriptor has not come
    assert a.split()[5:11] == ["j1", "1.00e-01", "j2", "6.67e-03", "j3", "3.33e-02"]


def test_arms_of_other_joints_share_the_screen_each_by_its_joints_names() -> None:
    scara = replace(descriptor(n_axes=4), joints=(Joint("shoulder"), Joint("elbow"), Joint("quill", "prismatic"),
                                                  Joint("wrist")))
    four = {"iteration": 0, "status": "completed", "reason": None, "max_abs_error": [0.1, 0.2, 0.003, 0.4],
            "rms_error": [0.1] * 4}
    state = fed(("alive", "s", "arm", True), ("status", "s", "arm", status("running", 0)),
                ("run", "s", "arm", (1, scara, None)), ("iteration", "s", "arm", {"run_id": 1, "summary": four}),
                ("alive", "d", "arm", True), ("status", "d", "arm", status("running", 0)),
                ("run", "d", "arm", (1, descriptor(), None)),
                ("iteration", "d", "arm", {"run_id": 1, "summary": summary(0)}))
    _, d, s = fleet_lines(state)
    assert s.split()[5:] == ["shoulder", "1.00e-01", "elbow", "2.00e-01", "quill", "3.00e-03", "wrist", "4.00e-01"]
    assert d.split()[5:] == ["q1", "3.00e-01", "q2", "2.00e-02", "d3", "1.00e-01"]


def test_nothing_a_peer_sends_becomes_a_control_character() -> None:
    every_control = "".join(chr(c) for c in [*range(0x20), *range(0x7f, 0xa0)]) + "\u202e\u2066\u200b\ufeff"
    assert all(unicodedata.category(c)[0] != "C" for c in printable(every_control))
    state = fed(("alive", f"r{HOSTILE}", f"arm{HOSTILE}", True),
                ("status", f"r{HOSTILE}", f"arm{HOSTILE}", status(f"run{HOSTILE}", 0, reason=HOSTILE)),
                ("iteration", f"r{HOSTILE}", f"arm{HOSTILE}", {"run_id": 1, "summary": summary(0, "aborted", HOSTILE)}),
                ("error", "", "", f"bad key {HOSTILE}"))
    screen = render_fleet(state)
    assert all(unicodedata.category(c)[0] != "C" for line in screen.split("\n") for c in line)
    assert len(screen.rstrip("\n").split("\n")) == 3  # the title, the header, one arm: no injected line breaks


# -- in tmux, as a person would ---------------------------------------------------------------------

FAULT = '[emulator]\nfaults = [{kind = "drive-fault", iteration = 1, sample = 120, axis = 1}]\n'


class Tmux:
    """A tmux server of this test's own (its own socket), one window of a fixed size."""

    def __init__(self, folder: Path, command: str, width: int = 140, height: int = 12) -> None:
        self.socket = str(folder / "tmux.sock")
        self.tmux("new-session", "-d", "-s", "fleet", "-x", str(width), "-y", str(height), command)

    def tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-S", self.socket, *args], check=True, capture_output=True, text=True,
                              timeout=10).stdout

    def screen(self) -> list[str]:
        return self.tmux("capture-pane", "-p", "-t", "fleet").rstrip("\n").split("\n")

    def close(self) -> None:
        subprocess.run(["tmux", "-S", self.socket, "kill-server"], capture_output=True, timeout=10)


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")
def test_monitor_fleet_in_tmux_with_two_robots_and_an_impostor(tmp_path) -> None:
    with router() as endpoint:
        configs = [robot_config(tmp_path, "r1", endpoint, mode="peer", config="scara-4joint.toml"),
                   robot_config(tmp_path, "r2", endpoint, mode="client", extra=FAULT)]
        robots = [tm.start_telemetry(c) for c in configs]
        done = tmp_path / "exit-status"
        command = (f"cd {ROOT} && {sys.executable} -m railc_hil.app.cli monitor --fleet --connect {endpoint};"
                   f" echo $? > {done}; sleep 60")
        pane = Tmux(tmp_path, command, width=200)  # four joints' errors and an alert on one line
        try:
            assert wait_for(lambda: all(t.subscribed for t in robots), 30)  # the monitor has subscribed
            threads = [threading.Thread(target=run_passes, args=(c, t, 3)) for c, t in zip(configs, robots)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join(60)
            with watcher(endpoint) as impostor:
                publisher = impostor.declare_publisher(f"railc/@v1/ev{HOSTILE[:4]}il/arm/status")
                assert wait_for(lambda: publisher.matching_status.matching)  # the monitor's subscriber is known
                publisher.put(json.dumps(status(f"run{HOSTILE}", 0, reason=HOSTILE)).encode())
                time.sleep(0.5)

            def settled() -> bool:
                text = "\n".join(pane.screen())
                return "r1/arm" in text and "r2/arm" in text and "ev" in text and " 3  " in text
            assert wait_for(settled, 20), "\n".join(pane.screen())
            screen = pane.screen()
            title, header, *arms = [line for line in screen if line.strip()]
            assert title.startswith("railc-hil fleet") and "3 arms, 1 with alerts" in title, screen
            assert header.split()[:4] == ["ARM", "STATE", "RUN", "PASS"]
            assert len(arms) == 3, screen  # one line per arm
            assert arms[0].split()[:4] == ["r2/arm", "aborted", "1", "1"]
            assert arms[0].endswith("1  fault, run 1 pass 1: drive fault (q2: DRIVE)"), arms[0]
            r1 = next(line for line in arms if line.startswith("r1/arm"))
            assert r1.split()[1:4] == ["stopped", "1", "3"] and len(r1.split()[4]) == 3  # three passes' trend
            assert r1.split()[5::2] == ["shoulder", "elbow", "quill", "wrist"], r1  # the four-joint arm's, by name
            assert arms[0].split()[5::2][:3] == ["q1", "q2", "d3"], arms[0]
            assert any(line.startswith("ev\ufffd[2Jil/arm") for line in arms), screen  # shown, defused
            assert pane.tmux("display-message", "-p", "-t", "fleet", "#{pane_title}").strip() != "owned"
            pane.tmux("send-keys", "-t", "fleet", "C-c")
            assert wait_for(done.exists, 10) and done.read_text().strip() == "0"
        finally:
            pane.close()
            for t in robots:
                t.close()
