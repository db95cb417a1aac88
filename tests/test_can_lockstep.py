"""A 16-pass RAILC run over CAN in lockstep against the in-process emulator.

The driver and the plant emulator share one python-can ``virtual`` channel in this process
(the emulator answers from its own Notifier thread); each SYNC is one plant sample. Passes are
shortened to 1 s (1000 samples) to keep the file at seconds: the comparison is sample by sample
through the same loop, so it does not depend on the pass length, while all 16 passes keep the
disturbance switching on at pass 5 and 16 learning updates. The full 2 pi s run is
bench/bench_can_lockstep.py.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from tests.conftest import with_papers_law
from tests.test_can_support import can_config, emulated_drives, in_process, run

# The wire, from configs/dcs303.eds and can.toml's [[emulator.drives]]:
# 4000 increments per motor revolution, 100:1 gear and 2 pi rad per shaft revolution on q1, q2;
# direct drive of a 20 mm lead screw on d3; 0.3 N·m rated torque, commands in 0.1 % of it.
POSITION_STEP = np.array([2 * math.pi / 4e5, 2 * math.pi / 4e5, 0.02 / 4000])  # rad, rad, m
TORQUE_STEP = np.array([0.3 * 100 / 1000, 0.3 * 100 / 1000, 0.3 * 2 * math.pi / 0.02 / 1000])  # N·m, N·m, N


def wire_tolerance(config) -> np.ndarray:
    """How far a pass's max |e_j| may move when q, qdot and tau are rounded on the wire.

    One position step covers the rounding of the q the error is computed from. The rounding of
    the command (uniform, sigma = step / sqrt 12, white at the loop rate) drives the PD-closed
    joint M s^2 + (Kd + b) s + Kp, whose response has variance sigma^2 Ts / (2 (Kd + b) Kp)
    whatever M is (the H2 norm of a second-order system). A pass's peak is about 4 of those
    standard deviations, and the learned profile carries part of the earlier passes' deviations
    along (alpha = 0.8 of the feedback torque per pass): 6 sigma. The rounding of qdot through Kd
    (1.6e-5 rad/s per step) adds 1e-5 % of that and is left out.
    """
    ts = config.timing.sample_time
    kp, kd = np.array(config.gains.kp), np.array(config.gains.kd)
    damping = kd + np.array(config.model.friction.viscous)
    sigma = TORQUE_STEP / math.sqrt(12) * np.sqrt(ts / (2 * damping * kp))
    return POSITION_STEP + 6 * sigma


@pytest.fixture(scope="module")
def runs():
    # lockstep: the deadline only proves liveness; 1 s keeps a busy machine from making a sample stale
    # the paper's RAILC from H^0 = 0 (can.toml ships noilc): the tolerance is derived for its update
    config = with_papers_law(can_config(duration=1.0, iterations=16, feedback_deadline=1.0))
    reference = in_process(config)
    with emulated_drives(config) as emulator:
        over_can, axes = run(config)
        syncs = emulator.counters.syncs
    return config, reference, over_can, axes, syncs


def test_max_errors_equal_in_process_within_wire_quantisation(runs) -> None:
    config, reference, over_can, _, _ = runs
    assert [s.status for s in over_can] == ["completed"] * 16
    ref = np.array([s.max_abs_error for s in reference])
    can = np.array([s.max_abs_error for s in over_can])
    tol = wire_tolerance(config)
    assert np.all(np.abs(can - ref) <= tol), (np.abs(can - ref).max(axis=0), tol)
    assert np.any(can != ref), "bit-identical: the wire's rounding is not in the loop"
    assert np.all(ref[15] <= ref[0] / 50)  # the comparison spans the whole convergence


def test_one_plant_step_per_sync_and_no_stale_feedback(runs) -> None:
    config, _, _, axes, syncs = runs
    n = round(config.timing.duration / config.timing.sample_time)
    # one SYNC per sample, one after each ideal reset (answered without a step), one at open,
    # one with the quick stop at the end
    assert syncs == 16 * n + 16 + 2
    assert axes.counters.stale_cycles == 0
    assert axes.counters.unknown_cob_id == axes.counters.wrong_dlc == 0


def test_bus_load_of_the_cycle_is_logged_with_a_warning_above_70_percent(caplog) -> None:
    config = can_config(duration=0.05, iterations=1)
    with caplog.at_level(logging.INFO, logger="drivers.canopen.bus"), emulated_drives(config):
        summaries, axes = run(config)
    assert summaries[0].status == "completed"
    # SYNC + 3 RPDO of 4 bytes + 3 TPDO of 8 bytes at 1 kHz on 1 Mbit/s: 617-745 bits per ms
    assert (axes.load.frames, round(axes.load.nominal, 3), round(axes.load.worst, 3)) == (7, 0.617, 0.745)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING and "bus load" in r.getMessage()]
    assert len(warnings) == 1 and "74 %" in warnings[0].getMessage()
