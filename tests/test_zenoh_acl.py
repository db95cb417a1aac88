"""Issue 12 class 7: only the robot publishes under its key space. The shipped robot config
(configs/zenoh-acl.json5) with a monitor that forges status messages, history replies and an
arm's liveliness: another monitor receives none of it; without the access control it would."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from railc_hil.telemetry import publisher as tm
from tests.conftest import CONFIGS
from tests.test_telemetry_zenoh import PREFIX, Received, experiment, free_port, run_passes, wait_for


def shipped(tmp_path: Path, name: str, acl: bool, port: int) -> Path:
    """A shipped config with this test's port, password and dictionary (and ACL on or off)."""
    text = (CONFIGS / name).read_text().replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    text = text.replace("/etc/railc-hil/zenoh-users", str(tmp_path / "users")).replace("CHANGE-ME", "pw")
    if not acl:
        text = text.replace("enabled: true,", "enabled: false,", 1)
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("acl", [True, False], ids=["with-access-control", "without"])
def test_a_monitor_cannot_publish_under_the_robots_key_space(tmp_path, acl) -> None:
    port = free_port()
    (tmp_path / "users").write_text("monitor:pw\n")
    robot = shipped(tmp_path, "zenoh-acl.json5", acl, port)
    monitor_file = shipped(tmp_path, "zenoh-monitor.json5", acl, port)
    config = experiment(tmp_path, robot)
    telemetry = tm.start_telemetry(config)
    honest, forger = tm.open_subscriber(None, monitor_file), tm.open_subscriber(None, monitor_file)
    got = Received()
    try:
        honest.declare_subscriber(f"{PREFIX}/**", got)
        forged_history = forger.declare_queryable(
            f"{PREFIX}/history/**", lambda q: q.reply(q.key_expr, json.dumps({"FORGED": True})))
        token = forger.liveliness().declare_token("railc/@v1/deicer/ghost/alive")
        assert wait_for(lambda: telemetry.subscribed)
        run = run_passes(config, telemetry, 1)
        assert wait_for(lambda: ("stopped", 1) in got.states())  # the robot's own messages arrive
        forger.put(f"{PREFIX}/status", json.dumps({"state": "completed", "iteration": 99, "run_id": 1,
                                                    "reason": "FORGED"}))
        forger.put(f"{PREFIX}/iteration", json.dumps({"FORGED": True}))
        forged_puts = wait_for(lambda: any(b"FORGED" in p for _, p, _ in got.messages), timeout=2)
        replies = [r.ok.payload.to_bytes() for r in honest.get(f"{PREFIX}/history/run/{run.run_id}/iteration/*",
                                                                 timeout=2, consolidation=zenoh.ConsolidationMode.NONE)
                   if r.ok is not None]
        alive = [str(r.ok.key_expr) for r in honest.liveliness().get("railc/@v1/**", timeout=2) if r.ok is not None]
        token.undeclare()
        forged_history.undeclare()
    finally:
        honest.close()
        forger.close()
        telemetry.close()
    forged_reply = any(b"FORGED" in r for r in replies)
    if acl:
        assert not forged_puts and not forged_reply, got.messages
        assert alive == [f"{PREFIX}/alive"]
        assert len(replies) == 1 and json.loads(replies[0])["summary"]["iteration"] == 0  # the robot's own
    else:  # the same forgeries get through when the rules are off: the test can tell
        assert forged_puts and forged_reply and "railc/@v1/deicer/ghost/alive" in alive
