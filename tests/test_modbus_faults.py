"""Faults on the serial line and in the drives, injected by the emulator: each one the retries
cannot absorb ends the pass in the safe state (zero command, drives disabled, as the emulated
drives themselves report at the end); what they can absorb is survived, counted, and leaves the
run identical to the in-process emulator's. Short passes (0.5 s, 45 samples): a fault needs a few
ticks before and after it, not the whole 2 pi of the experiment."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from railc_hil.data.store import Store
from railc_hil.hal.axes import BackendUnavailable
from railc_hil.hal.registry import BackendError
from sim_backend.modbus.process import SerialPlantProcess
from tests.modbus_hil import SHORT, experiment, run, with_ports

AT = {"iteration": 1, "sample": 10}  # pass 0 completes, pass 1 meets the fault


def faulted(tmp_path, faults: list[dict], reply_timeout: float = 0.5, iterations: int = 2):
    path = experiment(tmp_path, {"faults": faults}, reply_timeout=reply_timeout, **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        summaries, session = run(with_ports(path, plant.paths), iterations)
        report = plant.stop()
    return summaries, session, report, plant.paths


def assert_safe(report: dict, lost: tuple[str, ...] = ()) -> None:
    """Every drive powered off with no torque; the command zeroed too, except on drives whose
    line was lost (their master could not reach them; they powered off by themselves)."""
    for d in report["drives"]:
        assert not d["enabled"] and d["torque"] == 0.0, d
        assert d["command"] == 0 or d["axis"] in lost, d


@pytest.mark.parametrize(("fault", "reply_timeout", "expected"), [
    ({"kind": "bad-crc"}, 0.5, "reading 4 registers from 0 (FC03) failed 3 times: reply from slave 1 failed its CRC"),
    ({"kind": "no-reply"}, 0.05, "(FC03) failed 3 times: no reply from slave 1 within 50.0 ms"),
    ({"kind": "exception", "function": "read"}, 0.5, "failed 3 times: exception 0x04 (slave device failure) to FC03"),
    ({"kind": "exception", "function": "write", "code": 6}, 0.5,
     "writing command and control (FC16) failed 3 times: exception 0x06 (slave device busy) to FC16"),
])
def test_line_faults_beyond_the_retries_abort_safely(tmp_path, fault, reply_timeout, expected) -> None:
    summaries, session, report, paths = faulted(tmp_path, [dict(fault, axis=1, count=3, **AT)], reply_timeout)
    assert [s.status for s in summaries] == ["completed", "aborted"]
    reason = summaries[1].reason
    assert reason.startswith(f"modbus: q2 (line 1 {paths[1]}, slave 1): ") and expected in reason, reason
    assert report["injected"] == {fault["kind"]: 3}  # 1 attempt + 2 retries, then the fault
    assert session.outcome() == ("aborted", reason)
    assert_safe(report)


def test_with_a_real_time_clock_retries_must_fit_in_the_cycle(tmp_path) -> None:
    """One lost reply: a stepped (lockstep) run retries it (test_what_the_retries_absorb...); at
    Ts = 11.1 ms of wall time a retry after a 50 ms reply timeout cannot fit: a fault at once."""
    path = experiment(tmp_path, {"faults": [{"kind": "no-reply", "axis": 0, "sample": 20}]}, reply_timeout=0.05,
                      **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        summaries, session = run(with_ports(path, plant.paths, clock={"kind": "realtime"}), 1)
        report = plant.stop()
    assert summaries[0].status == "aborted"
    assert "failed (no reply from slave 1 within 50.0 ms) and a retry does not fit in the 11.1 ms cycle" in \
        summaries[0].reason
    assert report["injected"] == {"no-reply": 1} and session.axes.stats.retries == 0
    assert_safe(report)


def test_a_drive_fault_aborts_safely(tmp_path) -> None:
    summaries, _, report, _ = faulted(tmp_path, [{"kind": "drive-fault", "axis": 2, "code": 3, **AT}])
    assert [s.status for s in summaries] == ["completed", "aborted"]
    assert summaries[1].reason == "drive fault (d3: DRIVE)"
    assert report["drives"][2]["fault_code"] == 3
    assert_safe(report)


def test_a_drive_in_fault_is_not_enabled(tmp_path) -> None:
    path = experiment(tmp_path, {"faults": [{"kind": "drive-fault", "axis": 2, "code": 3}]}, **SHORT)  # from boot
    with SerialPlantProcess(path, lines=3) as plant:
        with pytest.raises(BackendError, match=r"drives did not enable: d3 \(status 0x0005, fault code 3 "
                                               r"\(position following error\)\)"):
            run(with_ports(path, plant.paths), 1)
        report = plant.stop()
    assert_safe(report)


def test_a_port_vanishing_mid_pass_stops_safely(tmp_path) -> None:
    summaries, session, report, paths = faulted(tmp_path, [{"kind": "vanish", "axis": 1, **AT}])
    assert [s.status for s in summaries] == ["completed", "aborted"]
    reason = summaries[1].reason
    assert f"serial port '{paths[1]}' failed" in reason and "Input/output error" in reason, reason
    assert summaries[1].max_abs_error[0] is not None  # what was recorded before the loss is kept
    assert session.axes.links == []  # closed
    assert_safe(report, lost=("q2",))  # the other lines' drives were disabled, the lost line's powered off


def test_what_the_retries_absorb_is_survived_and_counted(tmp_path) -> None:
    faults = [
        {"kind": "garbage", "axis": 1, "iteration": 0, "sample": 3, "count": 5, "bytes": 7},
        {"kind": "garbage", "axis": 0, "iteration": 1, "sample": 0, "count": 4, "bytes": 9, "function": "write"},
        # lost replies to executed writes on the last axis: the retries repeat the toggle, so the
        # lockstep plant must not count them as the next cycle's command
        {"kind": "bad-crc", "axis": 2, "iteration": 1, "sample": 20, "count": 2, "function": "write"},
        {"kind": "exception", "axis": 0, "iteration": 1, "sample": 30, "count": 2, "function": "read", "code": 6},
        {"kind": "no-reply", "axis": 1, "iteration": 2, "sample": 5, "count": 1},
    ]
    path = experiment(tmp_path, {"faults": faults}, reply_timeout=0.2, **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        config = with_ports(path, plant.paths)
        summaries, session = run(config, 3)
        clean, _ = run(config, 3)  # the same emulator again: its faults are used up now
        report = plant.stop()
    assert [s.status for s in summaries] == ["completed"] * 3
    stats = session.axes.stats
    assert report["injected"] == {"garbage": 9, "garbage_bytes": 5 * 7 + 4 * 9, "bad-crc": 2, "exception": 2,
                                  "no-reply": 1}
    assert (stats.bad_crc, stats.exceptions, stats.no_reply, stats.retries) == (2, 2, 1, 5)
    bad_crc_frames = 2 * 8  # the two corrupted FC16 replies are discarded too
    assert stats.stray_bytes == 5 * 7 + 4 * 9 + bad_crc_frames
    # each pass's summary carries its share, and the shares add up to the totals
    buses = [s.bus for s in summaries]
    assert [(b["stray_bytes"], b["retries"], b["bad_crc"], b["exceptions"], b["no_reply"]) for b in buses] == [
        (5 * 7, 0, 0, 0, 0), (4 * 9 + bad_crc_frames, 4, 2, 2, 0), (0, 1, 0, 0, 1)]
    assert all(b["requests"] > 0 for b in buses)
    after_last = stats.requests - sum(b["requests"] for b in buses)  # keeper and closing disable, after the last
    assert 0 < after_last < buses[-1]["requests"]
    # lockstep is deterministic: the absorbed faults leave every sample as in the clean run
    assert [s.max_abs_error for s in summaries] == [s.max_abs_error for s in clean]
    assert [s.rms_error for s in summaries] == [s.rms_error for s in clean]


def test_a_wrong_port_path_is_a_clear_error(tmp_path) -> None:
    path = experiment(tmp_path, **SHORT)
    regular = tmp_path / "not-a-tty"
    regular.write_text("")
    for port, message in ((str(tmp_path / "nope"), "No such file or directory"),
                          (str(regular), "Inappropriate ioctl for device")):
        opening = f"backend.options.ports\\[0\\]: cannot open serial port '{port}'"
        with pytest.raises(BackendUnavailable, match=opening) as e:
            run(with_ports(path, [port, port, port]), 1)
        assert message in str(e.value)


def test_an_open_error_names_the_port_that_failed(tmp_path) -> None:
    """Port 0 opens (a pseudo-terminal), port 1 does not: the error is about ports[1]."""
    path = experiment(tmp_path, **SHORT)
    master, slave = os.openpty()
    try:
        good, bad = os.ttyname(slave), str(tmp_path / "gone")
        with pytest.raises(BackendUnavailable, match=f"backend.options.ports\\[1\\]: cannot open serial port '{bad}'"):
            run(with_ports(path, [good, bad, bad]), 1)
    finally:
        os.close(master)
        os.close(slave)


def test_the_cli_reports_a_wrong_port_and_exits_4(tmp_path) -> None:
    path = experiment(tmp_path, **SHORT)
    path.write_text(path.read_text().replace('"unset"', f'"{tmp_path}/nope"'))
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(path)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 4  # the backend cannot be reached: not bad input (railc_hil/app/exit_codes.py)
    assert f"error: backend unavailable: backend.options.ports[0]: cannot open serial port '{tmp_path}/nope'" \
        in done.stderr
    with Store(tmp_path / "var/railc-hil.sqlite") as store:  # no run is left 'running' by a failed open
        runs = store.runs()
    assert [r.status for r in runs] == ["aborted"]
    assert "cannot open serial port" in runs[0].reason


def test_recovered_faults_reach_the_json_lines_the_store_and_telemetry(tmp_path) -> None:
    from railc_hil.telemetry.publisher import decode_json, iteration_payload

    faults = [{"kind": "bad-crc", "axis": 2, "iteration": 0, "sample": 5, "count": 1}]
    path = experiment(tmp_path, {"faults": faults}, reply_timeout=0.2, **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        text = path.read_text()
        for port in plant.paths:
            text = text.replace('"unset"', f'"{port}"', 1)
        path.write_text(text)
        done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(path), "--iterations",
                               "1", "--json"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        plant.stop()
    assert done.returncode == 0, done.stderr
    (line,) = [json.loads(row) for row in done.stdout.splitlines()]
    assert (line["bus"]["bad_crc"], line["bus"]["retries"]) == (1, 1)
    with Store(tmp_path / "var/railc-hil.sqlite") as store:
        (summary,) = store.summaries(1)
    assert summary.bus == line["bus"]
    assert decode_json(iteration_payload(1, summary), "iteration")["summary"]["bus"] == line["bus"]
