"""The loop and session on the emulated DMC2610 in lockstep: short passes, the stop and abort paths.

The card is served by this process (tests.dmc2610_lockstep.run); the session and the driver
are the ones `railc-hil run` makes. Passes are shortened to 0.4 s (the sinusoid of
configs/dmc2610.toml, cut): what these tests check, how a pass ends, does not depend on the pass
length; convergence has its own file.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.app.config import Config, load_config
from sim_backend.dmc2610.control import CardFault, EmulatorError
from sim_backend.dmc2610.host import CardModel, build_library
from tests.conftest import CONFIGS
from tests.dmc2610_lockstep import run, with_library

PASS = 0.4  # s


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    return build_library(tmp_path_factory.mktemp("dmc2610"))


def short_config(**safety) -> Config:
    data = load_config(CONFIGS / "dmc2610.toml").model_dump()
    data["timing"]["duration"] = PASS
    data["safety"].update(safety)
    return Config.model_validate(data)


def assert_safe(card) -> None:
    """Pulses stopped and every servo off, as the card itself reports."""
    axes, ctl = card.wiring.axes, card.control
    assert [ctl.pulse_rate(a) for a in axes] == [0.0, 0.0, 0.0]
    assert [ctl.servo_level(a) for a in axes] == [1, 1, 1]  # servo_on_level = 0, so off is 1
    assert ctl.api_errors() == 0, ctl.last_error()


def test_completed_run_ends_with_a_decelerated_stop(library) -> None:
    summaries, card, _ = run(short_config(), library, iterations=2)
    assert [s.status for s in summaries] == ["completed", "completed"]
    assert card.control.calls("d2610_decel_stop") >= 1 and card.control.calls("d2610_emg_stop") == 0
    assert_safe(card)


def test_lockstep_is_deterministic(library) -> None:
    first, _, _ = run(short_config(), library, iterations=2)
    again, _, _ = run(short_config(), library, iterations=2)
    assert [s.max_abs_error for s in first] == [s.max_abs_error for s in again]


@pytest.mark.parametrize(
    ("fault", "reason"),
    [
        (CardFault(kind="alarm", iteration=1, time=0.2, axis=1), "q2: ALARM"),
        (CardFault(kind="glitch", iteration=1, time=0.2, axis=2, counts=-20000), "d3: COMMUNICATION"),
    ],
)
def test_card_faults_abort_with_pulses_stopped_and_servos_off(library, fault, reason) -> None:
    summaries, card, session = run(short_config(), library, iterations=3, faults=[fault])
    assert [s.status for s in summaries] == ["completed", "aborted"]
    assert reason in summaries[1].reason
    assert card.control.calls("d2610_emg_stop") == 1  # the abort path, not the decelerated stop
    assert session.law.iteration == 1  # nothing learned from the aborted pass
    assert_safe(card)


def test_supervisor_trip_aborts_the_same_way(library) -> None:
    """q1 follows cos 2t, whose speed passes 1 rad/s at 0.26 s (the reset moves at 0.5 rad/s at
    most): a safety trip mid-pass, not a card fault. The shipped guard then runs the feedback
    alone once (never the profile that tripped); the reference itself is too fast, so that trips
    too and the run ends."""
    summaries, card, _ = run(short_config(velocity_max=[1.0, 6.0, 6.0]), library, iterations=2)
    assert [s.status for s in summaries] == ["aborted", "aborted"]
    assert all("velocity limit on q1" in s.reason and not s.reason.startswith("during reset") for s in summaries)
    assert "feedback alone" in summaries[0].guard and "the run ends" in summaries[1].guard
    assert card.control.calls("d2610_emg_stop") == 2
    assert_safe(card)


def test_a_blown_up_plant_trips_the_drives(library) -> None:
    """An unstable emulated drive (1000 rad/s on a 1 ms period) blows the integration up; the
    emulator raises every drive's alarm, which ends the run through the abort path. Every check
    that would catch the runaway earlier (safety limits, the encoder plausibility check) is off."""
    wide = {"velocity_max": [1e9] * 3, "following_error_max": [1e9] * 3, "position_min": [-1e9] * 3,
            "position_max": [1e9] * 3}
    data = short_config(**wide).model_dump()
    data["backend"]["options"]["glitch_margin"] = 1e300
    summaries, card, _ = run(Config.model_validate(data), library, iterations=1, model=CardModel(bandwidth=1000.0))
    assert summaries[-1].status == "aborted"
    assert "ALARM" in summaries[-1].reason
    assert card.failure is not None and "integration failed" in card.failure
    assert_safe(card)


def test_the_session_sees_velocity_mode(library) -> None:
    config = with_library(short_config(), library)
    reference = make_reference(config)
    session = make_session(config, reference, make_law(config, reference.n_samples))
    assert session.axes.command_mode.value == "velocity"
    assert session.reset_gravity is None  # no torque feed-forward in the reset of a velocity group


def test_plant_scenarios_are_refused_not_ignored(library) -> None:
    data = short_config().model_dump()
    data["plant"]["scenario"]["position_noise"] = 1e-4
    with pytest.raises(EmulatorError, match="plant.scenario: not modelled"):
        run(Config.model_validate(data), library, iterations=1)
