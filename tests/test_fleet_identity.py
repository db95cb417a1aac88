"""Two robots under one name would mix in every watcher: the second is refused at start, through
Zenoh liveliness (a router on tcp/127.0.0.1, multicast scouting off), with one line and exit
status 2 before anything moves, unless its config says the name may be shared."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import zenoh

from railc_hil.app.config import parse_config
from railc_hil.telemetry import publisher as tm
from tests.fleet_rig import router, watcher
from tests.test_alerts_zenoh import robot_toml
from tests.test_fleet_router import experiment, free_port, shipped_router, side


@pytest.mark.parametrize(("extra", "refused"),
                         [("", True), ("unique_name = false\n", False), ('arm = "left"\n', False)],
                         ids=["same-name", "shared-on-purpose", "another-arm"])
def test_a_second_robot_under_a_live_name_is_refused(tmp_path, extra, refused) -> None:
    with router() as endpoint:
        (tmp_path / "first").mkdir()
        first = robot_toml(tmp_path / "first", "sim.toml", endpoint)
        alive = tm.start_telemetry(parse_config(first.read_text(), str(first), first.parent))
        try:
            assert isinstance(alive, tm.Telemetry)
            (tmp_path / "second").mkdir()
            second = robot_toml(tmp_path / "second", "sim.toml", endpoint, extra=extra)
            run = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(second),
                                  "--iterations", "1", "-q"], cwd=tmp_path, capture_output=True, text=True,
                                 timeout=120)
        finally:
            alive.close()
    if refused:
        assert run.returncode == 2, run.stderr
        assert run.stderr.splitlines()[-1] == (
            "error: telemetry: deicer/arm is alive on the network already (another robot or run publishes under "
            "this name): give this one its own [telemetry] robot or arm, or set [telemetry] unique_name = false")
        assert "Traceback" not in run.stderr and not (tmp_path / "second" / "store.sqlite").exists()  # nothing ran
    else:
        assert run.returncode == 0, run.stderr
        assert (tmp_path / "second" / "store.sqlite").exists()


def test_the_name_is_free_again_once_its_session_closed(tmp_path) -> None:
    with router() as endpoint:
        config = robot_toml(tmp_path, "sim.toml", endpoint)
        parsed = parse_config(config.read_text(), str(config), tmp_path)
        tm.start_telemetry(parsed).close()  # a daemon restarted: its token went with its session
        again = tm.start_telemetry(parsed)
        assert isinstance(again, tm.Telemetry)
        again.close()


def test_the_shipped_router_config_lets_a_robot_ask_whether_its_name_is_taken(tmp_path) -> None:
    """configs/zenohd-router.json5's access control (default deny) passes the robot's question."""
    folder, port = tmp_path, free_port()
    secured = zenoh.open(shipped_router(folder, port))
    robot = side(folder, "robot", port, "railc-robot", "robot-password")
    first = tm.start_telemetry(experiment(folder / "a", robot, robot="r1"))
    try:
        assert isinstance(first, tm.Telemetry)
        with pytest.raises(tm.NameTaken, match="^telemetry: r1/arm is alive on the network already"):
            tm.start_telemetry(experiment(folder / "b", robot, robot="r1"))
        other = tm.start_telemetry(experiment(folder / "c", robot, robot="r2"))
        assert isinstance(other, tm.Telemetry)
        other.close()
    finally:
        first.close()
        secured.close()


def test_a_watcher_never_mixes_runs_of_two_stores_under_one_name(tmp_path) -> None:
    """Robot A's run 1 (two passes), then under the same name robot B's run 1 (one pass) from
    another store: every message carries its store's UUID, and the watcher shows B's run alone."""
    from railc_hil.data.store import Store
    from railc_hil.telemetry.monitor import Feed
    from tests.test_alerts_zenoh import Watching
    from tests.test_telemetry_zenoh import Received, run_passes, wait_for

    with router() as endpoint, watcher(endpoint) as session:
        watching = Watching(Feed(session, samples=False, timeout=1.0))
        raw = Received()
        session.declare_subscriber("railc/@v1/deicer/arm/*", raw)
        uuids = []
        for name, passes in (("a", 2), ("b", 1)):
            (tmp_path / name).mkdir()
            config = robot_toml(tmp_path / name, "sim.toml", endpoint)
            parsed = parse_config(config.read_text(), str(config), config.parent)
            telemetry = tm.start_telemetry(parsed)
            try:
                assert wait_for(lambda t=telemetry: t.subscribed, 10)
                run_passes(parsed, telemetry, passes)
            finally:
                telemetry.close()
            with Store(parsed.store.path) as store:
                uuids.append(store.uuid)
        assert watching.until(lambda: len([k for k, _, _ in raw.messages if k.endswith("/iteration")]) == 3, 10)
        watching.pump(0.5)
        view = watching.feed.state.view("deicer", "arm")
        watching.feed.close()
    assert uuids[0] != uuids[1]
    assert view.store == uuids[1] and sorted(view.summaries) == [0]  # B's run 1 alone, not A's pass 1 under it
    for key, payload, attachment in raw.messages:  # every message but the samples says whose store it is from
        if key.endswith(("/status", "/iteration", "/alert")):
            assert json.loads(payload)["store"] in uuids, key
        elif key.endswith("/profile"):
            assert json.loads(attachment)["store"] in uuids
