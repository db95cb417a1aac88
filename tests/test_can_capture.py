"""backend.options.capture: a run's CAN traffic, both directions, through python-can's can.Logger,
named after the run, each pass between its markers."""

from __future__ import annotations

import re
import uuid

import can
import pytest

from railc_hil.app.config import Config
from railc_hil.app.run_sequence import RunObserver, RunPlan, execute_run
from tests.test_can_support import can_config, emulated_drives, run

SYNC = 0x080
PASSES = 2


def channel() -> str:
    """A virtual channel of its own whose name ends in a letter: BLF stores a channel number, which
    python-can takes from the name's trailing digits (can0 -> 1), and a long hex tail overflows it."""
    return f"railc-capture-{uuid.uuid4().hex[:8]}-bus"


def captured_run(tmp_path, name: str) -> tuple[Config, int]:
    config = can_config(duration=0.2, iterations=PASSES, capture=str(tmp_path / "can" / name), channel=channel(),
                        heartbeat_timeout=1.0)  # a loaded 2-core host stalls the notifier thread
    data = config.model_dump()
    data["store"]["path"] = str(tmp_path / "store.sqlite")
    config = Config.model_validate(data)
    with emulated_drives(config):
        result = execute_run(config, "", RunPlan(PASSES), RunObserver())
    assert result.status == "completed", result.reason
    return config, result.run_id


def test_blf_has_both_directions_of_every_cycle(tmp_path) -> None:
    config, run_id = captured_run(tmp_path, "run-{run}.blf")
    path = tmp_path / "can" / f"run-{run_id}.blf"
    frames = list(can.BLFReader(str(path)))
    ids = [m.arbitration_id for m in frames]
    samples = round(0.2 / config.timing.sample_time)
    assert ids.count(SYNC) >= PASSES * samples  # ours, sent from this process (open and resets add a few)
    for node in (1, 2, 3):
        assert ids.count(0x180 + node) >= PASSES * samples  # the drives' TPDO1 after each SYNC
        assert ids.count(0x200 + node) >= PASSES * samples  # our RPDO1 of each sample
    assert ids.count(0x77F) > 0  # our heartbeat (python-can's periodic send)
    assert all(a.timestamp <= b.timestamp for a, b in zip(frames, frames[1:]))


def test_asc_markers_bracket_each_pass(tmp_path) -> None:
    config, run_id = captured_run(tmp_path, "run-{run}.asc")
    text = (tmp_path / "can" / f"run-{run_id}.asc").read_text()
    samples = round(0.2 / config.timing.sample_time)
    sync = re.compile(r"^\s*\d+\.\d+\s+\d+\s+80\s+Tx\b", re.M)
    for i in range(PASSES):
        start, end = text.index(f"pass {i} start"), text.index(f"pass {i} completed")
        # our own frames reach the capture as echoes on the bus's receive thread, so the SYNC sent
        # just before a pass (the one that reports the placed state) may be logged after its marker
        assert start < end and samples <= len(sync.findall(text[start:end])) <= samples + 1, i


@pytest.mark.parametrize("name", ["run-{run}.log"])
def test_a_format_without_markers_gets_them_beside_it(tmp_path, name) -> None:
    _, run_id = captured_run(tmp_path, name)
    path = tmp_path / "can" / f"run-{run_id}.log"
    assert sum(1 for m in can.CanutilsLogReader(str(path)) if m.arbitration_id == SYNC) >= PASSES * 200
    markers = [line.split(" ", 1)[1] for line in (path.parent / (path.name + ".markers.txt")).read_text().splitlines()]
    assert markers == ["pass 0 start", "pass 0 completed", "pass 1 start", "pass 1 completed"]


def test_our_own_frames_coming_back_are_no_stranger_to_the_driver(tmp_path) -> None:
    config = can_config(duration=0.2, iterations=PASSES, capture=str(tmp_path / "c.blf"), channel=channel(),
                        heartbeat_timeout=1.0)
    with emulated_drives(config):
        summaries, axes = run(config)
    assert [s.status for s in summaries] == ["completed"] * PASSES
    assert (axes.counters.unknown_cob_id, axes.counters.wrong_dlc, axes.counters.stale_cycles) == (0, 0, 0)
    assert axes.capture.path == tmp_path / "c.blf"  # no {run}: one name
