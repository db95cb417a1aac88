"""Telemetry without a network: the queue, the wire formats, the config section, the monitor's
view. The Zenoh end to end tests are in test_telemetry_zenoh.py."""

from __future__ import annotations

import json
import logging
import re
import struct
from dataclasses import replace

import numpy as np
import pytest
import zenoh

from railc_hil.app.config import ConfigError, parse_config
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.store import StoredProfile
from railc_hil.telemetry import publisher as tm
from railc_hil.telemetry.alerts import Alert, AlertKind, Severity
from railc_hil.telemetry.monitor import MonitorState, render, sparkline, split_key
from tests.conftest import CONFIGS
from tests.descriptors import descriptor


def summary(i: int, status: str = "completed", reason: str | None = None) -> IterationSummary:
    err = [0.1 / (i + 1), 0.02 / (i + 1), 0.3 / (i + 1)]
    return IterationSummary(i, "railc", status, err, [x / 3 for x in err], [10.0, 5.0, 1.0], [0, 0, 0],
                            [30.0] * 3, [30.0] * 3, reason=reason, timing={"ticks": 500, "overruns": 0})


# -- the queue ------------------------------------------------------------------------------


def test_full_queue_drops_oldest_and_counts() -> None:
    q = tm.DropOldestQueue(3)
    for item in range(10):
        q.put(item)
    assert q.dropped == 7
    assert [q.pop(), q.pop(), q.pop(), q.pop()] == [7, 8, 9, None]
    q.put("x")
    assert q.dropped == 7 and len(q) == 1


def test_queue_size_must_be_positive() -> None:
    with pytest.raises(ValueError, match="queue size"):
        tm.DropOldestQueue(0)


def test_sample_tap_enqueues_the_pass_and_tick() -> None:
    q = tm.DropOldestQueue(8)
    tap = tm.SampleTap(q, every=10, run_id=3)
    tap.iteration = 4
    tap(20, 0.02, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), [0.1, 0.2, 0.3], [5.0, 6.0, 7.0])
    assert q.pop() == (3, 4, 20, 0.02, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), [0.1, 0.2, 0.3], [5.0, 6.0, 7.0])


@pytest.mark.parametrize(("rate", "ts", "every"),
                         [(50.0, 1e-3, 20), (1000.0, 1e-3, 1), (30.0, 1e-2, 3), (0.0, 1e-3, 0)])
def test_sample_every(rate, ts, every) -> None:
    assert tm.sample_every(rate, ts) == every


# -- encodings -------------------------------------------------------------------------------


def test_profile_message_round_trip_is_exact_and_documented() -> None:
    rng = np.random.default_rng(7)
    ff = rng.normal(size=(500, 3))
    profile = StoredProfile(4, 9, (30.0, 31.0, 32.0), (29.0, 28.0, 27.0), 1e-3, ff, learning_gain=0.4)
    payload, attachment = tm.profile_message(profile, descriptor(n_samples=500))
    assert payload == ff.astype("<f8").tobytes()  # raw C-order little-endian float64
    meta = json.loads(attachment)
    assert meta["dtype"] == "<f8" and meta["shape"] == [500, 3] and meta["order"] == "C"
    # the checksum as docs/telemetry.md states it, computed here without array_checksum
    import hashlib

    assert meta["sha256"] == hashlib.sha256(b"<f8" + b"[500, 3]" + payload).hexdigest()
    back, run = tm.decode_profile(payload, attachment)
    assert back.feedforward.tobytes() == ff.tobytes()
    assert (back.run_id, back.iteration, back.kp, back.kd, back.sample_time) == (4, 9, profile.kp, profile.kd, 1e-3)
    assert back.learning_gain == meta["learning_gain"] == 0.4  # the guard's or the law's gain travels with it
    assert run == descriptor(n_samples=500) and [j["name"] for j in meta["descriptor"]["joints"]] == ["q1", "q2", "d3"]


def test_a_profile_whose_descriptor_has_other_joints_is_refused() -> None:
    payload, attachment = tm.profile_message(StoredProfile(1, 0, (1.0,) * 3, (1.0,) * 3, 1e-3, np.ones((4, 3))),
                                             descriptor(n_axes=4))
    with pytest.raises(tm.TelemetryError, match="3 columns, its descriptor 4 joints"):
        tm.decode_profile(payload, attachment)


def test_a_damaged_profile_is_refused() -> None:
    payload, attachment = tm.profile_message(StoredProfile(1, 0, (1.0,), (1.0,), 1e-3, np.ones((4, 1))),
                                             descriptor(n_axes=1))
    flipped = bytearray(payload)
    flipped[3] ^= 0x01
    with pytest.raises(tm.TelemetryError, match="fails its checksum"):
        tm.decode_profile(bytes(flipped), attachment)
    with pytest.raises(tm.TelemetryError, match="no attachment"):
        tm.decode_profile(payload, None)
    with pytest.raises(tm.TelemetryError, match="malformed"):
        tm.decode_profile(payload[:-8], attachment)


def test_samples_layout() -> None:
    rows = [(k, k * 1e-3, (1.0 + k, 2.0, 3.0), (0.5, 0.25, 0.125), [1e-3, -2e-3, 3e-3], [10.0, -20.0, k * 1.5])
            for k in (0, 20, 40)]
    payload = tm.samples_payload(7, 3, rows)
    assert struct.unpack_from("<IIII", payload) == (7, 3, 3, 3)
    assert len(payload) == 16 + 3 * (8 + 8 + 4 * 3 * 8)
    run_id, iteration, records = tm.decode_samples(payload)
    assert (run_id, iteration) == (7, 3)
    assert records["k"].tolist() == [0, 20, 40]
    assert records["q"][2].tolist() == [41.0, 2.0, 3.0] and records["u"][1].tolist() == [10.0, -20.0, 30.0]
    with pytest.raises(tm.TelemetryError, match="do not hold"):
        tm.decode_samples(payload[:-1])


def test_json_is_strict_json_with_null_for_non_finite() -> None:
    s = replace(summary(0), max_abs_error=[float("nan"), 1.0, float("inf")])
    payload = tm.iteration_payload(3, s)
    decoded = json.loads(payload, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert decoded["run_id"] == 3 and decoded["summary"]["max_abs_error"] == [None, 1.0, None]
    assert decoded["summary"]["timing"] == {"ticks": 500, "overruns": 0}


def test_status_payload_fields() -> None:
    status = json.loads(tm.status_payload("aborted", 2, 5, "drive fault on axis 1", 12, 1.5, "7a43-uuid"))
    assert status == {"state": "aborted", "run_id": 2, "store": "7a43-uuid", "iteration": 5,
                      "reason": "drive fault on axis 1", "dropped": 12, "time": 1.5}


def test_zenoh_location_suffix_is_removed() -> None:
    text = "Can not create a new TCP listener: Address already in use at /root/.cargo/git/x/unicast.rs:338."
    assert tm.zenoh_message(RuntimeError(text)) == "Can not create a new TCP listener: Address already in use"


# -- config ----------------------------------------------------------------------------------


def test_telemetry_section_defaults_off_and_validates() -> None:
    base = (CONFIGS / "sim.toml").read_text()
    assert not parse_config(base).telemetry.enabled
    with pytest.raises(ConfigError) as err:
        parse_config(base + '\n[telemetry]\nrobot = "a/b"\narm = "*"\nsample_rate = 5000\nport = 1\n', "c.toml")
    lines = "\n".join(err.value.lines)
    assert "c.toml: telemetry.robot:" in lines and "c.toml: telemetry.arm:" in lines
    assert "c.toml: telemetry.port: unknown key" in lines
    with pytest.raises(ConfigError, match="telemetry.sample_rate: 5000 Hz is above the loop rate 1000 Hz"):
        parse_config(base + "\n[telemetry]\nenabled = true\nsample_rate = 5000\n", "c.toml")


def test_disabled_telemetry_opens_nothing_and_hooks_nothing() -> None:
    telemetry = tm.start_telemetry(parse_config((CONFIGS / "sim.toml").read_text()))
    assert isinstance(telemetry, tm.TelemetryOff)
    hooks = telemetry.session_hooks(None, None)
    assert hooks.on_sample is None and hooks.on_status is None  # the loop does not even call them


def test_relative_zenoh_config_is_taken_from_the_config_folder(tmp_path) -> None:
    text = (CONFIGS / "sim.toml").read_text() + '\n[telemetry]\nzenoh_config = "z/zenoh.json5"\n'
    config = parse_config(text, "c.toml", tmp_path)
    assert config.telemetry.zenoh_config == tmp_path / "z" / "zenoh.json5"


def test_shipped_local_config_is_the_builtin_default() -> None:
    shipped = zenoh.Config.from_file(str(CONFIGS / "zenoh-local.json5"))
    builtin = zenoh.Config.from_json5(tm.LOCAL_ZENOH_CONFIG)
    block = "transport/link/tx/queue/congestion_control/block/wait_before_close"
    for key in ("mode", "scouting/multicast/enabled", "listen/endpoints", "connect/endpoints", block):
        assert json.loads(shipped.get_json(key)) == json.loads(builtin.get_json(key)), key
    assert json.loads(builtin.get_json("scouting/multicast/enabled")) is False
    assert json.loads(builtin.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(builtin.get_json(block)) == 1_000_000 != json.loads(zenoh.Config().get_json(block))


def test_a_bad_zenoh_file_is_a_warning_unless_telemetry_is_required(tmp_path, caplog) -> None:
    bad = tmp_path / "z.json5"
    bad.write_text("{mode: 'peer', bogus: 1}")
    text = (CONFIGS / "sim.toml").read_text() + f'\n[telemetry]\nenabled = true\nzenoh_config = "{bad}"\n'
    problem = r"telemetry.zenoh_config: .*z.json5: .*unknown field `bogus`"
    with caplog.at_level(logging.WARNING, logger="railc_hil.telemetry.publisher"):
        assert isinstance(tm.start_telemetry(parse_config(text)), tm.TelemetryOff)
    (warning,) = caplog.messages
    assert re.search(problem, warning) and warning.endswith("the run goes on without telemetry")
    with pytest.raises(tm.TelemetryError, match=problem + r".*\(telemetry.required = true\)"):
        tm.start_telemetry(parse_config(text + "required = true\n"))


# -- the monitor's view ------------------------------------------------------------------------


def event(kind: str, payload: bytes) -> tuple:
    return (kind, "deicer", "arm", json.loads(payload))


def test_monitor_table_trend_and_alerts_from_their_stream() -> None:
    state = MonitorState()
    lines = state.apply(event("status", tm.status_payload("running", 5, 0, None, 0, 0.0)))
    assert lines == ["deicer/arm: running run 5 pass 0"]
    for i in range(3):
        state.apply(event("iteration", tm.iteration_payload(5, summary(i))))
    assert state.apply(event("iteration", tm.iteration_payload(5, summary(1)))) == []  # history + live: once
    assert state.apply(event("iteration", tm.iteration_payload(4, summary(7)))) == []  # an older run
    aborted = state.apply(event("iteration", tm.iteration_payload(5, summary(3, "aborted", "drive fault axis 0"))))
    assert len(aborted) == 1 and "ALERT" not in aborted[0]  # a pass's state; the robot says whether it alerts
    assert state.apply(event("status", tm.status_payload("aborted", 5, 3, "drive fault axis 0", 0, 0.0))) == [
        "deicer/arm: aborted run 5 pass 3: drive fault axis 0"]
    fault = tm.alert_payload(Alert(AlertKind.FAULT, 5, 3, "drive fault axis 0", Severity.ERROR, 0.0), None)
    assert state.apply(event("alert", fault)) == ["ALERT deicer/arm fault, run 5 pass 3: drive fault axis 0"]
    assert state.apply(event("alert", fault)) == []  # live and from history: once
    saturated = tm.alert_payload(Alert(AlertKind.SATURATION, 5, 3, "q2: at its limit", Severity.WARNING, 0.0), None)
    assert state.apply(event("alert", saturated)) == ["WARNING deicer/arm saturation, run 5 pass 3: q2: at its limit"]
    screen = render(state)
    assert "deicer/arm  [?]  aborted  run 5  pass 3" in screen
    assert "   1   5.00e-02  1.00e-02  1.50e-01" in screen
    assert "ABORTED: drive fault axis 0" in screen
    assert f"(log): {sparkline([0.3, 0.15, 0.1])}  3.00e-01 -> 1.00e-01" in screen
    state.apply(event("iteration", tm.iteration_payload(6, summary(0))))  # a new run replaces the table
    assert sorted(state.view("deicer", "arm").summaries) == [0]


def test_runs_of_two_stores_under_one_name_never_mix() -> None:
    """Store A's run 1 then, under the same name, store B's run 1 (another robot, or the same one
    with a new store): B's passes replace A's once B's status is newer, never join them."""
    state = MonitorState()

    def apply(kind: str, payload: bytes) -> list[str]:
        return state.apply(event(kind, payload))

    apply("status", tm.status_payload("running", 1, 1, None, 0, 10.0, "store-a"))
    for i in range(2):
        apply("iteration", tm.iteration_payload(1, summary(i), "store-a"))
    b_pass_0 = replace(summary(0), max_abs_error=[0.6, 0.6, 0.6])
    assert apply("iteration", tm.iteration_payload(1, b_pass_0, "store-b")) == []  # never shown as A's pass 0
    apply("status", tm.status_payload("running", 1, 0, None, 0, 20.0, "store-b"))  # B is newer: B is shown
    apply("iteration", tm.iteration_payload(1, b_pass_0, "store-b"))
    view = state.view("deicer", "arm")
    assert view.store == "store-b" and sorted(view.summaries) == [0]  # A's pass 1 is gone, not mixed in
    assert view.summaries[0]["max_abs_error"][0] == 0.6  # B's, not A's 0.1
    assert apply("iteration", tm.iteration_payload(1, summary(1), "store-a")) == []  # A's late reply: dropped
    assert apply("status", tm.status_payload("stopped", 1, 2, None, 0, 15.0, "store-a")) == []  # older: dropped
    assert view.store == "store-b"


def test_sparkline_is_log_scaled() -> None:
    line = sparkline([1.0, 0.1, 0.01, 0.0])  # 0.1 is half way on a log scale; 0 cannot be drawn
    assert line[0] == "█" and line[2] == "▁" and line[1] in "▄▅" and line[3] == " "


def test_split_key() -> None:
    assert split_key("railc/@v1/r1/left/history/run/3") == ("r1", "left", "history/run/3")
    with pytest.raises(tm.TelemetryError):
        split_key("railc/r1/left/status")



@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.json5")), ids=lambda p: p.name)
def test_every_shipped_zenoh_config_stays_on_loopback_without_multicast(path) -> None:
    """Started as shipped, no Zenoh config announces itself by multicast or listens on or connects
    to anything but loopback: a network address is the operator's to put in."""
    config = zenoh.Config.from_file(str(path))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    endpoints = [e for key in ("listen/endpoints", "connect/endpoints") for e in json.loads(config.get_json(key))]
    assert all(re.fullmatch(r"(tcp|tls)/127\.0\.0\.1:\d+", e) for e in endpoints), endpoints
