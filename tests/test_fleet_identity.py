"""Two robots under one name would mix in every watcher: the second is refused at start, through
Zenoh liveliness (a router on tcp/127.0.0.1, multicast scouting off), with one line and exit
status 2 before anything moves, unless its config says the name may be shared."""

from __future__ import annotations

import subprocess
import sys

import pytest
import zenoh

from railc_hil.app.config import parse_config
from railc_hil.telemetry import publisher as tm
from tests.fleet_rig import router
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
