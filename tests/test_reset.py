"""The reset between passes (railc_hil/runtime/reset.py, Session._reset): a smooth move to q_d(0) that
settles within tolerance and stores its residual, the emulator's ideal reset, and the abort
when a reset trips or cannot settle."""

from __future__ import annotations

import json

import numpy as np
import pytest

from railc_hil.app.assemble import make_plant_spec, make_reference
from railc_hil.app.config import Config
from railc_hil.hal.axes import Phase
from sim_backend.plant import Plant, PlantEmulator
from tests.test_session import Rig, experiment, fault, make_rig

DURATION = 0.3


def move_config(extra: str = "", mode: str = "move") -> Config:
    return experiment(DURATION, f'[reset]\nmode = "{mode}"\n' + extra)


def emulator(config: Config, cls: type[PlantEmulator]) -> PlantEmulator:
    plant = Plant.from_spec(make_plant_spec(config))
    return cls(plant, config.timing.sample_time, make_plant_spec(config).substeps)


class NoIdealReset(PlantEmulator):
    """The emulator as real hardware is: no EmulatorControl, so nothing puts the arm anywhere and
    the session must move it."""

    @property
    def emulator(self) -> None:
        return None


class CountingCycles(PlantEmulator):
    """The emulator counting every cycle (tick) across passes and reset moves."""

    cycles = 0

    def _cycle(self) -> None:
        self.cycles += 1
        super()._cycle()


def stored_reset_errors(rig: Rig) -> list:
    rows = rig.store.db.execute("SELECT reset_error_json FROM iterations WHERE run_id = ? ORDER BY iteration",
                                (rig.run_id,)).fetchall()
    return [None if r[0] is None else json.loads(r[0]) for r in rows]


def test_move_settles_at_the_start_and_stores_the_residual(tmp_path) -> None:
    """Pass 0 starts from q = 0 (q_d(0) = (0, 1, 0): a 1 rad move of q2), later passes from where
    the previous one ended. Each pass starts at rest within settle_position of q_d(0), and the
    stored reset error is exactly where its first sample was."""
    config = move_config()
    cfg = config.reset
    with make_rig(config, tmp_path) as rig:
        summaries = rig.run(3)
        assert [s.status for s in summaries] == ["completed"] * 3
        for s in summaries:
            signals = rig.store.signals(rig.run_id, s.iteration)
            residual = signals["q"][0] - signals["q_d"][0]
            assert np.array_equal(residual, s.reset_error)
            assert np.all(np.abs(residual) <= cfg.settle_position)
            assert np.all(np.abs(signals["qdot"][0]) <= cfg.settle_velocity)  # at rest, not at qdot_d(0)
            assert np.any(residual != 0)  # a real move, not a placement
        assert stored_reset_errors(rig) == [s.reset_error for s in summaries]


def test_ideal_reset_places_the_arm_exactly(tmp_path) -> None:
    for mode in ("ideal", "auto"):  # auto takes the ideal reset where the backend offers one
        with make_rig(move_config(mode=mode), tmp_path / mode) as rig:
            summaries = rig.run(2)
            reference = make_reference(move_config())
            for s in summaries:
                assert s.reset_error == [0.0, 0.0, 0.0]
                signals = rig.store.signals(rig.run_id, s.iteration)
                assert np.array_equal(signals["q"][0], reference.q[0])
                assert np.array_equal(signals["qdot"][0], reference.qdot[0])


def test_auto_moves_on_a_backend_without_ideal_reset(tmp_path) -> None:
    config = move_config(mode="auto")
    with make_rig(config, tmp_path) as rig:
        rig.session.axes = emulator(config, NoIdealReset)
        (summary,) = rig.run(1)
        assert summary.status == "completed"
        assert 0 < max(map(abs, summary.reset_error)) <= config.reset.settle_position


def test_ideal_mode_on_a_backend_without_ideal_reset_aborts(tmp_path) -> None:
    config = move_config(mode="ideal")
    with make_rig(config, tmp_path) as rig:
        rig.session.axes = emulator(config, NoIdealReset)
        (summary,) = rig.run(1)
        assert summary.reason == "reset.mode = 'ideal' but this backend offers no ideal reset"


def assert_reset_aborted(rig: Rig, prefix: str) -> str:
    (summary,) = rig.run(3)
    assert summary.status == "aborted" and summary.reason.startswith(prefix), summary.reason
    seen = rig.seen[-1]
    assert (seen.phase, seen.enabled, seen.torque) == (Phase.OPEN, False, (0.0, 0.0, 0.0))
    assert seen.rows is None  # the pass never started: no signals
    assert rig.store.summaries(rig.run_id) == [summary]
    assert rig.store.profiles(rig.run_id) == [] and rig.law.iteration == 0
    assert rig.session.outcome() == ("aborted", summary.reason)
    return summary.reason


@pytest.mark.parametrize("extra", [
    "kp = [0.0, 0.0, 0.0]\nkd = [0.0, 0.0, 0.0]\nki = [0.0, 0.0, 0.0]\ntimeout = 0.2\n",  # no gains: never gets there
    "settle_position = 1e-12\ntimeout = 0.3\n",  # a tolerance no real arm meets
])
def test_reset_that_cannot_settle_aborts(tmp_path, extra) -> None:
    with make_rig(move_config(extra), tmp_path) as rig:
        reason = assert_reset_aborted(rig, "reset did not settle within 0.")
        assert "|q - q_d(0)| = " in reason and "(tolerance " in reason


def test_trip_during_the_reset_move_aborts(tmp_path) -> None:
    """q2 moves from 0 to q_d(0) = 1 rad and cannot follow the move within 1e-4 rad."""
    with make_rig(move_config("[safety]\nfollowing_error_max = [2.0, 1e-4, 2.0]\n"), tmp_path) as rig:
        reason = assert_reset_aborted(rig, "during reset: ")
        assert reason.startswith("during reset: following error limit on q2")


def test_a_reset_target_outside_the_limits_is_refused_before_moving(tmp_path) -> None:
    """q_d(0) = 1 rad on q2 beyond a position limit at 0.5: the move does not start."""
    with make_rig(move_config("[safety]\nposition_max = [3.5, 0.5, 2.0]\n"), tmp_path) as rig:
        reason = assert_reset_aborted(rig, "the reset's target is 1 on axis 2, outside the position limits")
        assert "not moving" in reason


def test_pass_aborted_after_a_move_keeps_its_reset_error(tmp_path) -> None:
    with make_rig(move_config(fault("drive-fault", 1, 30)), tmp_path) as rig:
        summaries = rig.run(3)
        assert [s.status for s in summaries] == ["completed", "aborted"]
        assert all(len(s.reset_error) == 3 for s in summaries)
        assert stored_reset_errors(rig) == [s.reset_error for s in summaries]


def test_watchdog_is_kept_alive_through_the_reset_move(tmp_path) -> None:
    """run_pass kicks the keep-alive every 0.25 s of loop time; a reset move is loop time too."""
    config = move_config()
    with make_rig(config, tmp_path) as rig:
        axes = emulator(config, CountingCycles)
        kicks: list[int] = []
        rig.session.axes = axes
        rig.session.keepalive = lambda: kicks.append(axes.cycles)
        rig.run(2)
        every = round(0.25 / config.timing.sample_time)
        gaps = np.diff([0, *kicks, axes.cycles])
        assert gaps.max() <= every, f"{gaps.max()} ticks without a keep-alive (kicks at {kicks})"


def test_a_fault_of_one_pass_does_not_leak_into_the_next_reset(tmp_path) -> None:
    n = make_reference(move_config()).n_samples
    with make_rig(move_config(fault("stale-feedback", 1, n - 3)), tmp_path) as rig:  # tolerated in pass 1
        assert [s.status for s in rig.run(3)] == ["completed"] * 3
