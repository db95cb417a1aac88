"""Safety (railc_hil/runtime/safety.py): every trip, injected through the emulator's fault options or
caused by a tight limit, ends with zero command and disabled axes, the pass stored as aborted
with a reason that names the check and the axis, nothing learned from it, and every earlier
pass untouched; `railc-hil run` then exits 3."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.control.laws import LawState
from railc_hil.data.store import Store
from railc_hil.hal.axes import AxisFault, AxisState, AxisStatus, Phase
from railc_hil.runtime.safety import ActuatorLimits, PassAborted, SafetyLimits, Supervisor
from railc_hil.runtime.session import EXIT_ABORTED
from tests.test_cli import railc
from tests.test_session import Rig, experiment, experiment_text, fault, make_rig

ARM_JOINTS = ("q1", "q2", "d3")  # the names the de-icing arm's [[joints]] give

DURATION = 0.3  # s per pass: 300 samples
WIDE_VELOCITY = "velocity_max = [1000.0, 1000.0, 1000.0]\n"

# name: (extra TOML, the pass that trips, the reason it must give)
TRIPS = {
    "nan-feedback": (fault("nan-feedback", 2, 100, axis=1), 2, r"^non-finite position on q2: nan$"),
    "stale-feedback": (fault("stale-feedback", 1, 100), 1, r"^stale feedback for 4 cycles \(limit 3\)$"),
    "drive-fault": (fault("drive-fault", 2, 50, axis=2), 2, r"^drive fault \(d3: DRIVE\)$"),
    "push-following-error": (
        fault("push", 1, 20, axis=2, value=400.0)
        + "[safety]\nposition_min = [-50.0, -50.0, -50.0]\nposition_max = [50.0, 50.0, 50.0]\n" + WIDE_VELOCITY,
        1, r"^following error limit on d3: -?[0-9.]+ outside \+-2$",
    ),
    "push-position": (
        fault("push", 2, 20, axis=0, value=400.0)
        + "[safety]\nposition_max = [1.5, 3.5, 2.0]\nfollowing_error_max = [50.0, 50.0, 50.0]\n" + WIDE_VELOCITY,
        2, r"^position limit on q1: 1\.5[0-9]* outside \[-3\.5, 1\.5\]$",
    ),
    "tight-position-limit": ("[safety]\nposition_max = [0.3, 3.5, 2.0]\n", 0,
                             r"^position limit on q1: 0\.3[0-9]* outside \[-3\.5, 0\.3\]$"),
    "tight-velocity-limit": ("[safety]\nvelocity_max = [1.0, 20.0, 20.0]\n", 0,
                             r"^velocity limit on q1: 2 outside \+-1$"),  # qdot_d(0) = 2 rad/s
}


def assert_aborted_safely(rig: Rig, trip: int, pattern: str) -> str:
    """The checks every trip must pass; returns the reason."""
    summaries = rig.run(4)
    assert [s.status for s in summaries] == ["completed"] * trip + ["aborted"]
    reason = summaries[-1].reason
    assert re.search(pattern, reason), reason
    # when the aborted pass was reported (after the abort path, before close): disabled, zero command
    last = rig.seen[-1]
    assert last.summary.status == "aborted"
    assert (last.phase, last.enabled, last.torque) == (Phase.OPEN, False, (0.0, 0.0, 0.0))
    assert rig.emulator.phase is Phase.CLOSED and not rig.emulator.enabled
    # stored: every pass as it was reported, the aborted one with its reason and no profile
    store, run = rig.store, rig.run_id
    assert store.summaries(run) == [s.summary for s in rig.seen]
    assert [p.iteration for p in store.profiles(run)] == list(range(trip))
    n = make_reference(experiment(DURATION)).n_samples
    for seen in rig.completed():
        i = seen.summary.iteration
        assert store.profile(run, i).feedforward.tobytes() == seen.law.feedforward.tobytes()
        assert store.signals(run, i)["q"].shape == (n, 3)
    assert rig.session.outcome() == ("aborted", reason)
    # nothing learned: the law is as the last completed pass left it
    gains = experiment(DURATION).gains
    before = rig.completed()[-1].law if trip else LawState(0, tuple(gains.kp), tuple(gains.kd), np.zeros((n, 3)))
    law = rig.law
    assert (law.iteration, law.kp, law.kd) == (before.iteration, before.kp, before.kd)
    assert law.feedforward.tobytes() == before.feedforward.tobytes()
    if trip:
        assert store.last_completed(run).iteration == trip - 1
    return reason


@pytest.mark.parametrize("name", TRIPS)
def test_trip_ends_safely_and_keeps_earlier_passes(tmp_path, name) -> None:
    extra, trip, pattern = TRIPS[name]
    with make_rig(experiment(DURATION, extra), tmp_path) as rig:
        assert_aborted_safely(rig, trip, pattern)


# (a reference outside the limits, as in tight-position-limit, is bad input: tests/test_hostile_inputs.py)
@pytest.mark.parametrize("name", ["nan-feedback", "push-following-error", "push-position"])
def test_cli_run_exits_3_with_the_reason(tmp_path, name) -> None:
    extra, trip, pattern = TRIPS[name]
    cfg = tmp_path / "c.toml"
    cfg.write_text(experiment_text(DURATION, extra))
    done = railc("run", "--config", str(cfg), "--iterations", "4", cwd=tmp_path)
    assert done.returncode == EXIT_ABORTED == 3, done.stderr
    with Store(tmp_path / "var/railc-hil.sqlite") as store:
        (info,) = store.runs()
        assert info.status == "aborted" and re.search(pattern, info.reason), info
        assert [s.status for s in store.summaries(info.id)] == ["completed"] * trip + ["aborted"]
    assert f"ABORTED: {info.reason}" in done.stdout
    assert f"pass {trip} aborted: {info.reason}" in done.stderr  # the log line


def test_stale_feedback_within_the_tolerance_is_accepted(tmp_path) -> None:
    """stale_cycles = 3: a pass whose last two or three samples are stale completes."""
    n = make_reference(experiment(DURATION)).n_samples
    with make_rig(experiment(DURATION, fault("stale-feedback", 1, n - 3)), tmp_path) as rig:
        assert [s.status for s in rig.run(3)] == ["completed"] * 3


@pytest.mark.parametrize("stale_cycles", [0, 7])
def test_stale_trip_counts_the_configured_cycles(tmp_path, stale_cycles) -> None:
    extra = fault("stale-feedback", 1, 100) + f"[safety]\nstale_cycles = {stale_cycles}\n"
    with make_rig(experiment(DURATION, extra), tmp_path) as rig:
        assert_aborted_safely(rig, 1, rf"^stale feedback for {stale_cycles + 1} cycles \(limit {stale_cycles}\)$")


def test_feedback_fault_shows_from_its_sample_on(tmp_path) -> None:
    with make_rig(experiment(DURATION, fault("nan-feedback", 1, 100)), tmp_path) as rig:
        rig.run(3)
        assert rig.seen[-1].rows == 100  # samples 0..99 recorded, sample 100 read NaN and tripped


def poisoned_profile(value: float, sample: int, axis: int):
    config = experiment(DURATION)
    reference = make_reference(config)
    law = make_law(config, reference.n_samples)
    profile = np.zeros((reference.n_samples, 3))
    profile[sample, axis] = value
    law.load_state(LawState(0, law.kp, law.kd, profile))
    return config, reference, law


def test_nan_command_from_the_law_trips_in_the_limits(tmp_path) -> None:
    config, reference, law = poisoned_profile(math.nan, 40, 1)
    session = make_session(config, reference, law)
    (summary,) = session.run(1)
    assert summary.status == "aborted" and summary.reason == "non-finite command on q2: nan"
    assert not session.axes.enabled and law.iteration == 0


def test_infinite_command_from_the_law_trips_in_the_limits(tmp_path) -> None:
    config, reference, law = poisoned_profile(math.inf, 40, 0)
    (summary,) = make_session(config, reference, law).run(1)
    assert summary.status == "aborted" and summary.reason == "non-finite command on q1: inf"


# -- the parts on their own ------------------------------------------------------------------------

OK = (AxisFault.NONE,) * 3
ON = (AxisStatus.READY | AxisStatus.ENABLED,) * 3


def supervisor(stale_cycles: int = 2) -> Supervisor:
    limits = SafetyLimits((-1.0, -1.0, -0.5), (1.0, 1.0, 0.5), (2.0, 2.0, 1.0), (0.1, 0.1, 0.1), stale_cycles)
    return Supervisor(limits, ActuatorLimits((10.0, 10.0, 10.0), ARM_JOINTS))


def state(q=(0.0, 0.0, 0.0), qdot=(0.0, 0.0, 0.0), faults=OK, fresh=True) -> AxisState:
    return AxisState(0.0, tuple(q), tuple(qdot), faults, ON, fresh)


@pytest.mark.parametrize(("sample", "error", "reason"), [
    (state(q=(0.0, 0.0, 0.7)), (0.0, 0.0, 0.0), "position limit on d3: 0.7 outside [-0.5, 0.5]"),
    (state(q=(0.0, math.nan, 0.0)), (0.0, 0.0, 0.0), "non-finite position on q2: nan"),
    (state(q=(-math.inf, 0.0, 0.0)), (0.0, 0.0, 0.0), "non-finite position on q1: -inf"),
    (state(qdot=(0.0, -2.5, 0.0)), (0.0, 0.0, 0.0), "velocity limit on q2: -2.5 outside +-2"),
    (state(qdot=(0.0, 0.0, math.inf)), (0.0, 0.0, 0.0), "non-finite velocity on d3: inf"),
    (state(), (0.0, 0.0, -0.2), "following error limit on d3: -0.2 outside +-0.1"),
    (state(), (math.nan, 0.0, 0.0), "non-finite following error on q1: nan"),
    (state(faults=(AxisFault.NONE, AxisFault.DRIVE | AxisFault.EMERGENCY, AxisFault.COMMUNICATION)),
     (0.0, 0.0, 0.0), "drive fault (q2: DRIVE|EMERGENCY, d3: COMMUNICATION)"),
])
def test_supervisor_names_the_check_and_the_axis(sample, error, reason) -> None:
    with pytest.raises(PassAborted) as trip:
        supervisor().check_feedback(sample, error)
    assert str(trip.value) == reason


def test_supervisor_passes_a_healthy_sample_and_counts_stale_ones() -> None:
    sup = supervisor(stale_cycles=2)
    sup.start_pass()
    sup.check_feedback(state(q=(0.99, -0.99, 0.49), qdot=(1.9, -1.9, 0.9)), (0.09, -0.09, 0.0))
    sup.check_feedback(state(fresh=False), (0.0, 0.0, 0.0))
    sup.check_feedback(state(fresh=False), (0.0, 0.0, 0.0))
    sup.check_feedback(state(), (0.0, 0.0, 0.0))  # a fresh sample resets the count
    sup.check_feedback(state(fresh=False), (0.0, 0.0, 0.0))
    sup.check_feedback(state(fresh=False), (0.0, 0.0, 0.0))
    with pytest.raises(PassAborted, match=r"stale feedback for 3 cycles \(limit 2\)"):
        sup.check_feedback(state(fresh=False), (0.0, 0.0, 0.0))
    sup.start_pass()  # a new pass starts counting afresh
    sup.check_feedback(state(fresh=False), (0.0, 0.0, 0.0))


def test_stop_request_trips_at_the_next_check() -> None:
    sup = supervisor()
    sup.check_feedback(state(), (0.0, 0.0, 0.0))
    sup.request_stop("stopped by SIGINT")
    with pytest.raises(PassAborted, match="^stopped by SIGINT$"):
        sup.check_feedback(state(), (0.0, 0.0, 0.0))


def test_clamp_saturates_and_counts_per_axis() -> None:
    limits = ActuatorLimits((10.0, 5.0, 1.0), ARM_JOINTS)
    inside = [9.9, -5.0, 0.0]
    assert limits.clamp(inside) == inside
    assert limits.clamp([11.0, -7.0, 0.5]) == [10.0, -5.0, 0.5]
    assert limits.clamp([0.0, 6.0, -3.0]) == [0.0, 5.0, -1.0]
    assert limits.saturated == [1, 2, 1]
    limits.reset_counts()
    assert limits.saturated == [0, 0, 0]


def test_clamp_trips_on_nan_even_next_to_a_saturated_axis() -> None:
    limits = ActuatorLimits((10.0, 10.0, 10.0), ARM_JOINTS)
    with pytest.raises(PassAborted, match=r"^non-finite command on d3: nan$"):
        limits.clamp([50.0, 0.0, math.nan])


def test_actuator_limits_must_be_positive() -> None:
    with pytest.raises(ValueError, match="actuator limits must be > 0"):
        ActuatorLimits((1.0, 0.0, 1.0))
