"""A fleet through a router (eclipse-zenoh in router mode on tcp/127.0.0.1, standing in for
zenohd): a client-mode watcher sees every robot, and configs/zenohd-router.json5's TLS,
user/password and access control hold (robots publish, watchers only watch)."""

from __future__ import annotations

import json
import subprocess
import threading
import time
from io import StringIO
from pathlib import Path

import pytest
import zenoh

from railc_hil.app.router import router_config
from railc_hil.data.store import Store
from railc_hil.telemetry import publisher as tm
from railc_hil.telemetry.monitor import monitor
from railc_hil.telemetry.storage import storage_key_exprs
from tests.conftest import CONFIGS
from tests.fleet_rig import free_port, robot_config, router, watcher
from tests.test_telemetry_zenoh import Received, experiment, run_passes, wait_for, zenoh_file

ROUTER_FILE = CONFIGS / "zenohd-router.json5"


def test_a_client_through_the_router_sees_two_robots(tmp_path) -> None:
    """One robot a peer, the other a client, both connected to the router only; the watcher,
    a client of the router, sees both live and catches up on both from their history."""
    with router() as endpoint, watcher(endpoint) as session:
        live = Received()
        session.declare_subscriber("railc/@v1/**", live)
        configs = [robot_config(tmp_path, "r1", endpoint, mode="peer"),
                   robot_config(tmp_path, "r2", endpoint, mode="client")]
        robots = [tm.start_telemetry(c) for c in configs]
        try:
            assert all(isinstance(t, tm.Telemetry) for t in robots)
            assert wait_for(lambda: all(t.subscribed for t in robots))
            runs = {}
            threads = [threading.Thread(target=lambda c=c, t=t: runs.update({c.telemetry.robot: run_passes(c, t, 2)}))
                       for c, t in zip(configs, robots)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join(60)
            for name in ("r1", "r2"):
                assert wait_for(lambda n=name: len([k for k, _, _ in live.messages
                                                    if k == f"railc/@v1/{n}/arm/iteration"]) == 2), name
            out = StringIO()
            with watcher(endpoint) as late:
                state = monitor(late, "*", "*", out, duration=1.0, screen=False)
            for name in ("r1", "r2"):
                view = state.view(name, "arm")
                assert view.alive is True and sorted(view.summaries) == [0, 1], (name, out.getvalue())
                assert view.status["state"] == "stopped" and view.run_id == runs[name].run_id
        finally:
            for t in robots:
                t.close()


# -- the shipped router config: TLS, user/password, access control --------------------------------


def make_certificates(folder: Path) -> dict[str, Path]:
    """A CA and a router certificate for IP 127.0.0.1 it signed (openssl, 1 day)."""
    paths = {name: folder / f"{name}.pem" for name in ("ca", "ca-key", "router", "router-key")}

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)

    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=railc test CA",
            "-keyout", str(paths["ca-key"]), "-out", str(paths["ca"]))
    csr = folder / "router.csr"
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1", "-keyout", str(paths["router-key"]),
            "-out", str(csr))
    ext = folder / "san.ext"
    ext.write_text("subjectAltName = IP:127.0.0.1\nbasicConstraints = CA:FALSE\n")
    openssl("x509", "-req", "-in", str(csr), "-CA", str(paths["ca"]), "-CAkey", str(paths["ca-key"]),
            "-CAcreateserial", "-days", "1", "-extfile", str(ext), "-out", str(paths["router"]))
    return paths


def shipped_router(folder: Path, port: int) -> zenoh.Config:
    """configs/zenohd-router.json5 as it is, with only what a test must change: the listen
    endpoint (tls on loopback), the certificate and dictionary paths, and no plugins (the
    storage plugin is zenohd's; eclipse-zenoh loads none)."""
    certs = make_certificates(folder)
    users = folder / "railc-users"
    users.write_text("railc-robot:robot-password\nrailc-watcher:watcher-password\n")
    config = zenoh.Config.from_file(str(ROUTER_FILE))
    assert config.get_json("mode") == '"router"' and config.get_json("scouting/multicast/enabled") == "false"
    # the storages `railc-hil router` runs itself from its built-in config (tests/test_router.py)
    assert storage_key_exprs(config) == storage_key_exprs(router_config(None, None)) == {
        "railc-status": "railc/@v1/*/*/status", "railc-runs": "railc/@v1/*/*/run/*",
        "railc-passes": "railc/@v1/*/*/run/*/iteration/*", "railc-alerts": "railc/@v1/*/*/run/*/alert/*"}
    config.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    for key, name in (("root_ca_certificate", "ca"), ("listen_private_key", "router-key"),
                      ("listen_certificate", "router")):
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(str(certs[name])))
    config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users)))
    config.insert_json5("plugins_loading/enabled", "false")
    config.insert_json5("plugins", "{}")
    return config


def side(folder: Path, name: str, port: int, user: str, password: str) -> Path:
    """A client's Zenoh file: TLS to the router, checked against the CA, as ``user``."""
    return zenoh_file(folder / f"{name}.json5", mode="client", connect=[f"tls/127.0.0.1:{port}"],
                      transport={"link": {"tls": {"root_ca_certificate": str(folder / "ca.pem")}},
                                 "auth": {"usrpwd": {"user": user, "password": password}}})


@pytest.fixture
def secured_router(tmp_path):
    port = free_port()
    session = zenoh.open(shipped_router(tmp_path, port))
    try:
        yield tmp_path, port
    finally:
        session.close()


def test_the_shipped_router_config_lets_robots_publish_and_watchers_only_watch(secured_router) -> None:
    folder, port = secured_router
    config = experiment(folder / "r1", side(folder, "robot", port, "railc-robot", "robot-password"), robot="r1")
    telemetry = tm.start_telemetry(config)
    assert isinstance(telemetry, tm.Telemetry), "the robot could not log in"
    sessions: list[zenoh.Session] = []
    try:
        watcher_session = tm.open_subscriber(None, side(folder, "watcher", port, "railc-watcher", "watcher-password"))
        sessions.append(watcher_session)
        got = Received()
        watcher_session.declare_subscriber("railc/@v1/**", got)
        intruder = tm.open_subscriber(None, side(folder, "intruder", port, "railc-watcher", "watcher-password"))
        sessions.append(intruder)
        assert wait_for(lambda: telemetry.subscribed)
        run = run_passes(config, telemetry, 1)
        assert wait_for(lambda: len([m for m in got.messages if m[0] == "railc/@v1/r1/arm/iteration"]) == 1)
        # a watcher's put (a spoofed status) and queryable are denied by the router
        intruder.put("railc/@v1/r1/arm/status", b'{"state": "running", "spoofed": true}')
        intruder.declare_queryable("railc/@v1/r1/arm/run/**", lambda q: q.reply(str(q.key_expr), b"forged"))
        time.sleep(0.5)
        assert not [m for m in got.messages if b"spoofed" in m[1]]
        replies = list(watcher_session.get(f"railc/@v1/r1/arm/run/{run.run_id}/iteration/0", timeout=3,
                                           consolidation=zenoh.ConsolidationMode.NONE))
        payloads = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
        with Store(config.store.path) as store:
            uuid = store.uuid
        assert payloads == [tm.iteration_payload(run.run_id, run.summaries[0], uuid)]  # the robot's, not the forgery
        # the wrong password, or plain TCP, gets no session at all
        with pytest.raises(tm.TelemetryError, match="cannot open a Zenoh session"):
            tm.open_subscriber(None, side(folder, "wrong", port, "railc-watcher", "guess"))
        with pytest.raises(tm.TelemetryError, match="cannot open a Zenoh session"):
            tm.open_subscriber(f"tcp/127.0.0.1:{port}", None)
    finally:
        for session in sessions:
            session.close()
        telemetry.close()
