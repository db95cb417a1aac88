"""The 16-pass RAILC experiment over Modbus RTU on the emulator's pseudo-terminals, at the highest
rate the serial lines carry (configs/serial.toml, Ts = 11.1 ms against a computed 11.01 ms), against
the in-process emulator at the same rate. Full passes: convergence is the point, and the run
takes about 6 s here."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from sim_backend.modbus.process import SerialPlantProcess
from tests.conftest import with_papers_law
from tests.modbus_hil import experiment, run, with_ports


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    path = experiment(tmp_path_factory.mktemp("converge"))
    with SerialPlantProcess(path, lines=3) as plant:
        paths = plant.paths
        over_serial, session = run(with_papers_law(with_ports(path, paths)))  # serial.toml ships noilc
        report = plant.stop()
    # the in-process plant (backend sim, its own emulator: [emulator] names no control socket for it)
    in_process_config = with_papers_law(with_ports(path, paths, name="sim", options={}))
    in_process, _ = run(in_process_config.model_copy(update={"emulator": {}}))
    return over_serial, in_process, session, report, paths


def errors(summaries) -> np.ndarray:
    return np.array([s.max_abs_error for s in summaries])


def test_the_driver_opens_the_real_pty_paths(runs) -> None:
    paths = runs[4]
    assert len(set(paths)) == 3
    assert all(os.path.realpath(p) == p and p.startswith("/dev/pts/") for p in paths)


def test_sixteen_passes_converge_like_the_in_process_emulator(runs) -> None:
    over_serial, in_process, session, report, _ = runs
    assert [s.status for s in over_serial] == ["completed"] * 16
    hil, ref = errors(over_serial), errors(in_process)
    assert np.all(hil[0] / hil[15] >= 50), hil[0] / hil[15]  # an order of magnitude and more on every axis
    # the same plant, law and rate: only the registers' quantisation (3e-5 rad, 1e-3 rad/s, 0.01 N·m)
    # separates them, 6 % at most here (pass 14, where the errors are smallest; median 0.02 %); a sample
    # of extra delay or a wrong scale would not be within 10 %
    np.testing.assert_allclose(hil, ref, rtol=0.10)
    assert hil[5][1] > hil[4][1]  # the disturbance from pass 5 on reached the emulated plant (q2's error rises)
    stats = session.axes.stats
    assert stats.retries == stats.bad_crc == stats.no_reply == stats.stray_bytes == 0


def test_the_driver_has_no_emulator_and_the_resets_went_beside_the_lines(runs) -> None:
    """The pass index and the ideal reset reach the emulator over its control socket (three calls
    a pass: place, start_pass, end_pass), never through the driver or the registers."""
    over_serial, _, session, report, _ = runs
    assert session.axes.emulator is None and session.control is session.emulator is not None
    assert report["control_calls"] == 3 * 16
    assert all(s.reset_error == [0.0, 0.0, 0.0] for s in over_serial)


def test_the_plant_stepped_once_per_cycle_and_ended_safe(runs) -> None:
    over_serial, _, _, report, _ = runs
    samples = math.floor(2 * math.pi / 0.0111)
    # one step per tick of every pass, plus the zero command disable() writes at the end
    assert report["steps"] == 16 * samples + 1
    assert all(not d["enabled"] and d["torque"] == 0.0 for d in report["drives"])
