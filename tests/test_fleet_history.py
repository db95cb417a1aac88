"""Per-pass keys and the read-only history server, through a router on tcp/127.0.0.1: each pass
is published on a key of its own (what a router's storage keeps), the built-in history answers
the same selectors with the same bytes, and `railc-hil history-server` serves a stopped robot's
store without creating or writing anything."""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import threading

import pytest
import zenoh

from railc_hil.app.history_server import serve
from railc_hil.data.store import Store, StoreError
from railc_hil.telemetry import publisher as tm
from tests.descriptors import descriptor
from tests.fleet_rig import robot_config, router, watcher
from tests.test_telemetry_zenoh import Received, run_passes, wait_for

PREFIX = "railc/@v1/r1/arm"


def replies(session: zenoh.Session, selector: str) -> dict[str, tuple[bytes, bytes | None]]:
    """Every ok reply by key; an error reply fails the test with its message."""
    out = {}
    for reply in session.get(selector, timeout=5, consolidation=zenoh.ConsolidationMode.NONE):
        assert reply.ok is not None, reply.err.payload.to_string()
        attachment = None if reply.ok.attachment is None else reply.ok.attachment.to_bytes()
        out[str(reply.ok.key_expr)] = (reply.ok.payload.to_bytes(), attachment)
    return out


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def fleet_run(tmp_path_factory):
    """Robot r1 (a peer connected to the router) runs 3 passes while a watcher records
    railc/@v1/**; then its telemetry stops (the robot is off)."""
    tmp = tmp_path_factory.mktemp("history")
    with router() as endpoint, watcher(endpoint) as session:
        config = robot_config(tmp, "r1", endpoint)
        live = Received()
        session.declare_subscriber("railc/@v1/**", live)
        telemetry = tm.start_telemetry(config)
        try:
            assert wait_for(lambda: telemetry.subscribed)
            run = run_passes(config, telemetry, 3)
            # run/1 (its descriptor), and per pass run/1/iteration/i and run/1/profile/i
            assert wait_for(lambda: len([k for k, _, _ in live.messages if "/run/" in k]) == 7)
        finally:
            telemetry.close()
        yield config, run, live, endpoint, session


def test_each_pass_has_its_own_key_with_the_latest_value_bytes(fleet_run) -> None:
    _, run, live, _, _ = fleet_run
    keys = [k for k, _, _ in live.messages if "/run/" in k]
    r = run.run_id
    assert keys == [f"{PREFIX}/run/{r}",  # the run, with its descriptor, when it starts
                    *(f"{PREFIX}/run/{r}/{kind}/{i}" for i in range(3) for kind in ("iteration", "profile"))]
    by_key = {k: (p, a) for k, p, a in live.messages}
    latest_iterations = [p for k, p, _ in live.messages if k == f"{PREFIX}/iteration"]
    assert [by_key[f"{PREFIX}/run/{r}/iteration/{i}"][0] for i in range(3)] == latest_iterations
    latest_profiles = [(p, a) for k, p, a in live.messages if k == f"{PREFIX}/profile"]
    assert [by_key[f"{PREFIX}/run/{r}/profile/{i}"] for i in range(3)] == latest_profiles


def test_history_server_answers_the_per_pass_selectors_from_a_stopped_robots_store(fleet_run, tmp_path) -> None:
    config, run, live, endpoint, session = fleet_run
    store_path = config.store.path
    before = digest(store_path)
    by_key = {k: (p, a) for k, p, a in live.messages}
    r = run.run_id
    assert replies(session, f"{PREFIX}/run/*/iteration/*") == {}  # the robot is off: nobody answers
    stop = threading.Event()
    with watcher(endpoint) as server_session:
        server = threading.Thread(target=serve, args=(server_session, "r1", "arm", store_path, stop))
        server.start()
        try:
            assert wait_for(lambda: bool(replies(session, f"{PREFIX}/run/{r}")))
            got = replies(session, f"{PREFIX}/run/{r}/iteration/*")
            assert got == {k: (p, None) for k, (p, a) in by_key.items() if "/iteration/" in k}  # the live bytes
            got = replies(session, f"{PREFIX}/run/*/profile/*?from=1;to=1")
            assert got == {f"{PREFIX}/run/{r}/profile/1": by_key[f"{PREFIX}/run/{r}/profile/1"]}
            history = replies(session, f"{PREFIX}/history/run/{r}/iteration/2")
            assert history[f"{PREFIX}/history/run/{r}/iteration/2"][0] == by_key[f"{PREFIX}/run/{r}/iteration/2"][0]
            assert f"{PREFIX}/history/latest/profile" in replies(session, f"{PREFIX}/history/latest/profile")
            (status,) = replies(session, f"{PREFIX}/status").values()  # its store's last state (tests/test_router.py)
            assert {k: json.loads(status[0])[k] for k in ("state", "run_id", "iteration")} == {
                "state": "stopped", "run_id": r, "iteration": 3}
            assert [t for t in session.liveliness().get(f"{PREFIX}/alive", timeout=2) if t.ok] == []  # not running
        finally:
            stop.set()
            server.join(10)
    assert digest(store_path) == before


def test_the_read_only_store_never_creates_or_writes(tmp_path) -> None:
    missing = tmp_path / "none" / "store.sqlite"
    with pytest.raises(StoreError, match="no store here"):
        Store(missing, read_only=True)
    assert not missing.parent.exists()
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        store.create_run(descriptor("railc", "sim", 3, 1e-3, 10), "")
    with Store(path, read_only=True) as store:
        assert [r.id for r in store.runs()] == [1]
        with pytest.raises(Exception, match="readonly"):
            store.create_run(descriptor("railc", "sim", 3, 1e-3, 10), "")
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all, just bytes" * 10)
    with pytest.raises(StoreError, match="not a railc-hil store"):
        Store(tmp_path / "junk.sqlite", read_only=True)


def test_history_server_command_on_a_missing_store_exits_2_with_one_line(tmp_path) -> None:
    toml = tmp_path / "robot.toml"
    toml.write_text(f'[store]\npath = "{tmp_path / "nowhere.sqlite"}"\n[telemetry]\nenabled = true\n')
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "history-server", "--config", str(toml)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f"error: {tmp_path / 'nowhere.sqlite'}: no store here (store.path of "
                                                "the config; nothing has run with it yet?)"]
    assert not (tmp_path / "nowhere.sqlite").exists()


def test_run_info_is_served_on_the_per_pass_tree_too(fleet_run) -> None:
    config, run, _, endpoint, session = fleet_run
    stop = threading.Event()
    with watcher(endpoint) as server_session:
        server = threading.Thread(target=serve, args=(server_session, "r1", "arm", config.store.path, stop))
        server.start()
        try:
            assert wait_for(lambda: bool(replies(session, f"{PREFIX}/run/*")))
            (info,) = replies(session, f"{PREFIX}/run/*").values()
            assert json.loads(info[0])["iterations"] == 3
        finally:
            stop.set()
            server.join(10)


def test_history_server_command_serves_until_sigterm_and_exits_0(fleet_run, tmp_path) -> None:
    config, run, live, endpoint, session = fleet_run
    zfile = tmp_path / "client.json5"
    zfile.write_text(json.dumps({"mode": "client", "scouting": {"multicast": {"enabled": False}},
                                 "connect": {"endpoints": [endpoint]}}))
    toml = tmp_path / "robot.toml"
    toml.write_text(f'[store]\npath = "{config.store.path}"\n[telemetry]\nenabled = true\nrobot = "r1"\n'
                    f'zenoh_config = "{zfile.name}"\n')
    before = digest(config.store.path)
    server = subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", "history-server", "--config", str(toml)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert server.stdout.readline().startswith(
            "history-server: serving railc/@v1/r1/arm/{status,history/**,run/**} from")
        assert wait_for(lambda: len(replies(session, f"{PREFIX}/run/{run.run_id}/iteration/*")) == 3)
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=15) == 0, server.stderr.read()
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    assert digest(config.store.path) == before


def test_history_queries_read_through_the_one_read_only_way_and_never_move_data_version(fleet_run) -> None:
    """The daemon's own history queryables opened the store read-write per query before (its
    opening wrote the schema marks, so SQLite's data_version moved at every query)."""
    import sqlite3

    config, run, _, endpoint, session = fleet_run
    watcher_db = sqlite3.connect(config.store.path)
    version = watcher_db.execute("PRAGMA data_version").fetchone()[0]
    with watcher(endpoint) as robot_session:
        handles = tm.declare_history(robot_session, PREFIX, config.store.path)
        try:
            assert wait_for(lambda: bool(replies(session, f"{PREFIX}/history/run/{run.run_id}")))
            for _ in range(5):
                assert replies(session, f"{PREFIX}/history/run/*/iteration/*")
                assert replies(session, f"{PREFIX}/run/{run.run_id}/profile/2")
        finally:
            for handle in handles:
                handle.undeclare()
    assert watcher_db.execute("PRAGMA data_version").fetchone()[0] == version
    watcher_db.close()


def test_history_server_checks_the_stores_identity(tmp_path) -> None:
    """A third way in once skipped the application-id check: another program's database with a
    schema_version table of its own was served."""
    import sqlite3

    theirs = tmp_path / "theirs.sqlite"
    db = sqlite3.connect(theirs)
    db.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
    db.execute("INSERT INTO schema_version VALUES (4)")
    db.execute("PRAGMA application_id = 1234")
    db.commit()
    db.close()
    toml = tmp_path / "robot.toml"
    toml.write_text(f'[store]\npath = "{theirs}"\n[telemetry]\nenabled = true\n')
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "history-server", "--config", str(toml)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "another application (application_id 0x000004D2)" in done.stderr, done.stderr
