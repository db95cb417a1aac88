"""`railc-hil router`, a process of its own on a free tcp/127.0.0.1 port (multicast scouting off):
a watcher that starts after the robots stopped sees them with their last state (status, run,
every pass, alerts) from the router's storages, and sees nothing without them; the storages are
bounded; `history-server` answers the status query as the robot did, without an ``alive`` token;
a bad config or a port in use is one line and exit 2; SIGTERM and SIGINT end it with 0."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import threading
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from io import StringIO
from pathlib import Path

import pytest
import tomli_w
import zenoh

from railc_hil.app import fleet_commands
from railc_hil.app.history_server import serve
from railc_hil.telemetry import publisher as tm
from railc_hil.telemetry import storage
from railc_hil.telemetry.monitor import MonitorState, monitor
from railc_hil.web.hub import Hub
from tests.conftest import shipped
from tests.fleet_rig import free_port, router, watcher, zenoh_file
from tests.test_fleet_monitor import Tmux
from tests.test_telemetry_zenoh import wait_for

ROUTER = [sys.executable, "-m", "railc_hil.app.cli", "router"]
ROOT = Path(__file__).resolve().parent.parent
FAULT = '\n[emulator]\nfaults = [{kind = "drive-fault", iteration = 1, sample = 120, axis = 1}]\n'
NO_STORAGE = {"mode": "router", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
              "listen": {"endpoints": ["tcp/127.0.0.1:7447"]}}  # --listen replaces the port


@contextmanager
def router_process(*args: str) -> Iterator[tuple[str, str, subprocess.Popen]]:
    """`railc-hil router --listen tcp/127.0.0.1:<free port> ARGS` until the block ends (SIGTERM);
    yields its endpoint, the line it printed and the process."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    process = subprocess.Popen([*ROUTER, "--listen", endpoint, *args], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        line = process.stdout.readline()
        assert line.startswith(f"router: listening on {endpoint};"), line + process.stderr.read()
        yield endpoint, line, process
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(15)


def robot_file(tmp: Path, name: str, endpoint: str, extra: str = "") -> Path:
    """configs/sim.toml as robot ``name`` (0.5 s passes, no plots, its store in tmp/name/), whose
    telemetry is a client of the router at ``endpoint`` and must start (telemetry.required)."""
    folder = tmp / name
    folder.mkdir(parents=True, exist_ok=True)
    data = tomllib.loads(shipped("sim.toml"))
    for section, table in tomllib.loads(extra).items():
        data[section] = {**data.get(section, {}), **table}
    data["timing"]["duration"] = 0.5
    data["store"]["path"] = str(folder / "store.sqlite")
    data["output"] = {**data["output"], "plots": False}
    zfile = zenoh_file(folder / "z.json5", mode="client", connect=[endpoint])
    data["telemetry"] = {**data["telemetry"], "enabled": True, "required": True, "robot": name,
                         "zenoh_config": str(zfile)}
    path = folder / "robot.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def run_and_stop(tmp: Path, endpoint: str) -> None:
    """`railc-hil run --iterations 3` as robot r1, to the end (stopped, exit 0), and as r2, whose
    drive faults in pass 1 (aborted, a fault alert, exit 3), both through the router; both
    processes have ended, so both robots are off, before anyone watches."""
    robots = [subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", "run", "-q", "--iterations", "3",
                                "--config", str(robot_file(tmp, name, endpoint, extra))],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
              for name, extra in (("r1", ""), ("r2", FAULT))]
    outcomes = [(robot.wait(120), robot.stderr.read()) for robot in robots]
    assert [code for code, _ in outcomes] == [0, 3], outcomes


def late_watcher(endpoint: str) -> tuple[MonitorState, str]:
    """What `railc-hil monitor --fleet` (the library function, on a pipe) knows after 4 s, and printed."""
    out = StringIO()
    with watcher(endpoint) as session:
        state = monitor(session, "*", "*", out, duration=4.0, screen=False, fleet=True)
    return state, out.getvalue()


@pytest.mark.parametrize("with_storage", [True, False], ids=["storage", "no-storage"])
def test_a_late_watcher_sees_stopped_robots_with_their_last_state_from_the_storage(tmp_path, with_storage) -> None:
    args = () if with_storage else ("--config", str(zenoh_json(tmp_path / "bare.json5", NO_STORAGE)))
    with router_process(*args) as (endpoint, line, _):
        assert ("storages railc-alerts, railc-passes, railc-runs, railc-status" in line) is with_storage, line
        run_and_stop(tmp_path, endpoint)
        state, printed = late_watcher(endpoint)
    if not with_storage:  # nobody is left to answer: the watcher sees no robot at all
        assert state.views == {} and printed.strip() == "following railc/@v1/*/*", printed
        return
    r1, r2 = state.views[("r1", "arm")], state.views[("r2", "arm")]
    assert (r1.status["state"], r1.status["iteration"], r1.run_id) == ("stopped", 3, 1), printed
    assert sorted(r1.summaries) == [0, 1, 2] and r1.descriptor is not None and r1.alerts == []
    assert (r2.status["state"], r2.status["iteration"], r2.status["reason"]) == (
        "aborted", 1, "drive fault (q2: DRIVE)"), printed
    assert r2.summaries[1]["status"] == "aborted" and r2.errors == 1
    assert r2.last_alert == "fault, run 1 pass 1: drive fault (q2: DRIVE)"
    assert r1.alive is None and r2.alive is None  # no token: nobody takes them for running
    assert "r1/arm: stopped run 1 pass 3" in printed and "ALERT r2/arm fault, run 1 pass 1" in printed


def zenoh_json(path: Path, config: dict) -> Path:
    path.write_text(json.dumps(config))
    return path


def test_the_web_hub_started_late_shows_the_stopped_robot(tmp_path) -> None:
    with router_process() as (endpoint, _, _):
        run_and_stop(tmp_path, endpoint)
        with watcher(endpoint) as session:
            from railc_hil.telemetry.monitor import Feed

            hub = Hub(Feed(session, samples=False))
            thread = threading.Thread(target=hub.run)
            thread.start()
            try:
                def arms() -> dict:
                    with hub.lock:
                        return {a["key"]: a for a in hub.snapshot()["arms"]}
                assert wait_for(lambda: len(arms().get("r1/arm", {}).get("passes", [])) == 3
                                and arms().get("r2/arm", {}).get("alert_count") == 1, 10), arms()
                r1, r2 = arms()["r1/arm"], arms()["r2/arm"]
                assert (r1["state"], r1["run"], r1["iteration"]) == ("stopped", 1, 3)
                assert (r2["state"], r2["error_count"]) == ("aborted", 1) and r1["joints"] is not None
            finally:
                hub.stop.set()
                thread.join(10)
                hub.feed.close()


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")
def test_monitor_fleet_in_tmux_started_after_the_robots_stopped(tmp_path) -> None:
    with router_process() as (endpoint, _, _):
        run_and_stop(tmp_path, endpoint)
        command = f"cd {ROOT} && {sys.executable} -m railc_hil.app.cli monitor --fleet --connect {endpoint}"
        pane = Tmux(tmp_path, command, width=160, height=8)
        try:
            def settled() -> bool:  # every reply applied: r1's three passes drawn, r2's alert
                text = "\n".join(pane.screen())
                return "2 arms, 1 with alerts" in text and any(
                    line.startswith("r1/arm") and len(line.split()) > 4 and len(line.split()[4]) == 3
                    for line in text.split("\n"))
            assert wait_for(settled, 20), "\n".join(pane.screen())
            title, header, *arms = [line for line in pane.screen() if line.strip()]
            print("\n".join([title, header, *arms]))  # what a person sees (pytest -s)
            assert header.split()[:4] == ["ARM", "STATE", "RUN", "PASS"] and len(arms) == 2, arms
            assert arms[0].split()[:4] == ["r2/arm", "aborted", "1", "1"]
            assert arms[0].endswith("1  fault, run 1 pass 1: drive fault (q2: DRIVE)"), arms[0]
            assert arms[1].split()[:4] == ["r1/arm", "stopped", "1", "3"] and len(arms[1].split()[4]) == 3, arms[1]
            assert arms[1].split()[5::2] == ["q1", "q2", "d3"], arms[1]
            pane.tmux("send-keys", "-t", "fleet", "C-c")
        finally:
            pane.close()


def test_history_server_answers_the_status_query_with_its_stores_last_state(tmp_path) -> None:
    """Through a router without storage: the robot is off, its history server alone answers."""
    with router() as endpoint:
        run_and_stop(tmp_path, endpoint)
        stop = threading.Event()
        with watcher(endpoint) as servers:
            threads = [threading.Thread(target=serve, args=(servers, n, "arm", tmp_path / n / "store.sqlite", stop))
                       for n in ("r1", "r2")]
            for thread in threads:
                thread.start()
            try:
                with watcher(endpoint) as session:
                    def statuses() -> dict:
                        return {str(r.ok.key_expr): json.loads(r.ok.payload.to_bytes())
                                for r in session.get("railc/@v1/*/*/status", timeout=5) if r.ok is not None}
                    assert wait_for(lambda: len(statuses()) == 2, 10)
                    got = statuses()
                    r1, r2 = got["railc/@v1/r1/arm/status"], got["railc/@v1/r2/arm/status"]
                    assert (r1["state"], r1["run_id"], r1["iteration"], r1["reason"]) == ("stopped", 1, 3, None)
                    assert (r2["state"], r2["run_id"], r2["iteration"]) == ("aborted", 1, 1)
                    assert r2["reason"] == "drive fault (q2: DRIVE)" and r1["store"] != r2["store"]
                    assert [r for r in session.liveliness().get("railc/@v1/**", timeout=2) if r.ok] == []
                    state, printed = late_watcher(endpoint)
                assert "r1/arm: stopped run 1 pass 3" in printed and sorted(state.views["r1", "arm"].summaries) == [
                    0, 1, 2], printed
                assert state.views["r2", "arm"].status["state"] == "aborted"
            finally:
                stop.set()
                for thread in threads:
                    thread.join(10)


def test_the_storage_is_bounded_in_keys_and_payload(caplog) -> None:
    with router() as endpoint, watcher(endpoint) as router_side, watcher(endpoint) as robot:
        kept = storage.LatestStorage(router_side, ["railc/@v1/*/*/status"], max_keys=3, max_payload=100)
        try:
            probe = robot.declare_publisher("railc/@v1/r0/arm/status")
            assert wait_for(lambda: probe.matching_status.matching, 5)
            for i in range(5):
                robot.put(f"railc/@v1/r{i}/arm/status", b'{"state": "stopped"}')
            robot.put("railc/@v1/big/arm/status", b"x" * 101)
            assert wait_for(lambda: kept.refused == 1 and kept.dropped == 2, 5)
            keys = [str(r.ok.key_expr) for r in robot.get("railc/@v1/*/*/status", timeout=5) if r.ok is not None]
            assert sorted(keys) == ["railc/@v1/r2/arm/status", "railc/@v1/r3/arm/status", "railc/@v1/r4/arm/status"]
        finally:
            kept.close()
    logged = [r.getMessage() for r in caplog.records if r.name == storage.__name__]
    assert len(logged) == 2 and "3 keys kept at most" in logged[0] and "101 bytes" in logged[1], logged


def test_a_query_across_storages_gets_each_key_once_from_its_own() -> None:
    with router() as endpoint, watcher(endpoint) as router_side, watcher(endpoint) as robot:
        exprs = ["railc/@v1/*/*/status", "railc/@v1/*/*/run/*", "railc/@v1/*/*/run/*/iteration/*"]
        kept = storage.LatestStorage(router_side, exprs)
        try:
            probe = robot.declare_publisher("railc/@v1/r1/arm/status")
            assert wait_for(lambda: probe.matching_status.matching, 5)
            sent = {"railc/@v1/r1/arm/status": b"s", "railc/@v1/r1/arm/run/1": b"r",
                    "railc/@v1/r1/arm/run/1/iteration/0": b"i", "railc/@v1/r1/arm/samples": b"not kept"}
            for key, payload in sent.items():
                robot.put(key, payload, encoding=zenoh.Encoding.APPLICATION_JSON, attachment=b"a")
            assert wait_for(lambda: len(kept) == 3, 5)
            got = [(str(r.ok.key_expr), r.ok.payload.to_bytes(), r.ok.attachment.to_bytes(), str(r.ok.encoding))
                   for r in robot.get("railc/@v1/**", timeout=5, consolidation=zenoh.ConsolidationMode.NONE)]
            assert sorted(got) == sorted((k, p, b"a", "application/json") for k, p in sent.items() if p != b"not kept")
        finally:
            kept.close()


def test_the_help_shows_the_storages_own_bounds() -> None:
    assert (fleet_commands.ROUTER_MAX_KEYS, fleet_commands.ROUTER_MAX_PAYLOAD) == (storage.MAX_KEYS,
                                                                                   storage.MAX_PAYLOAD)


def refused(*args: str) -> list[str]:
    done = subprocess.run([*ROUTER, *args], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done
    return done.stderr.strip().splitlines()


def test_a_port_in_use_is_one_line_and_exit_2() -> None:
    with router_process() as (endpoint, _, _):
        (line,) = refused("--listen", endpoint)
    assert line.startswith(f"error: router: cannot listen on {endpoint}: ") and "Address already in use" in line


def test_a_bad_config_is_one_line_and_exit_2(tmp_path) -> None:
    (line,) = refused("--config", str(tmp_path / "none.json5"))
    assert line.startswith(f"error: router: {tmp_path / 'none.json5'}: "), line
    (tmp_path / "broken.json5").write_text('{mode: "router", listen: \n')
    (line,) = refused("--config", str(tmp_path / "broken.json5"))
    assert line == f"error: router: {tmp_path / 'broken.json5'}: line 2, column 1: expected array, boolean, null, " \
                   "number, object, or string"
    (line,) = refused("--listen", "nonsense")
    assert line == "error: router: --listen nonsense: Endpoints must be of the form " \
                   "<protocol>/<address>[?<metadata>][#<config>]: nonsense"
    (line,) = refused("--config", str(zenoh_json(tmp_path / "peer.json5", {**NO_STORAGE, "mode": "peer"})))
    assert line == f"error: router: {tmp_path / 'peer.json5'}: mode is \"peer\", expected \"router\""
    disk = {**NO_STORAGE, "plugins": {"storage_manager": {"storages": {"s": {"key_expr": "a/**", "volume": "fs"}}}}}
    (line,) = refused("--config", str(zenoh_json(tmp_path / "fs.json5", disk)))
    assert line.startswith(f"error: router: {tmp_path / 'fs.json5'}: plugins/storage_manager/storages/s: volume 'fs':"
                           " railc-hil router keeps memory storages only"), line
    (line,) = refused("--max-keys", "0")
    assert line.startswith("railc-hil router: argument --max-keys: '0' is not a whole number >= 1"), line


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_it_runs_until_sigterm_or_sigint_and_exits_0(signum) -> None:
    with router_process() as (endpoint, _, process):
        with watcher(endpoint) as session:  # it routes: a client session opens to it
            assert session.info.routers_zid()
        process.send_signal(signum)
        assert process.wait(15) == 0
        assert process.stderr.read() == ""


def test_the_built_in_config_is_loopback_without_scouting_on_the_watchers_port() -> None:
    from railc_hil.app.router import router_config

    config = router_config(None, None)
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert json.loads(config.get_json("listen/endpoints")) == [tm.LOCAL_ENDPOINT]  # where watchers connect
    assert (ROOT / "configs" / "zenoh-router.json5").resolve() == ROOT / "railc_hil" / "app" / "router.json5"
    client = zenoh.Config.from_file(str(ROOT / "configs" / "zenoh-client.json5"))
    assert json.loads(client.get_json("connect/endpoints")) == [tm.LOCAL_ENDPOINT]
