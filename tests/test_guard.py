"""The divergence guard against a converged law: floor fluctuations and a disturbance switching
on are not divergence; growth beyond the threshold is, and is undone from where it began."""

from __future__ import annotations

import numpy as np
import pytest

from railc_hil.app.assemble import make_guard, make_law, make_reference, make_session
from railc_hil.app.config import ConfigError, effective_toml, load_config, parse_config
from railc_hil.control.guard import DivergenceGuard
from railc_hil.control.laws import LawState, Railc
from railc_hil.control.schedule import GainSchedule
from tests.conftest import CONFIGS


class Drive:
    """Passes as the session runs them, without a plant: each pass "learns" a profile full of its
    own index + 1, so a profile names the pass that produced it."""

    def __init__(self, guard: DivergenceGuard) -> None:
        self.guard = guard
        self.law = Railc(4, (1.0,) * 3, (1.0,) * 3, GainSchedule(), 2.0)
        self.started: list[np.ndarray] = []  # the profile each pass ran with

    def completed(self, rms: list[float]) -> str | None:
        start = self.law.state
        self.started.append(start.feedforward.copy())
        i = self.law.iteration
        self.law.load_state(LawState(i + 1, self.law.kp, self.law.kd, np.full((4, 3), float(i + 1)),
                                     self.law.learning_gain))
        return self.guard.after_pass(i, rms, self.law, start)

    def run(self, passes: list[list[float]]) -> list[tuple[int, str]]:
        return [(i, note) for i, rms in enumerate(passes) if (note := self.completed(rms)) is not None]


@pytest.mark.parametrize("seed", range(20))
def test_fluctuations_within_the_threshold_never_roll_back(seed: int) -> None:
    """A floor wandering anywhere within 1.5x, in any order, on every joint (growth on some joint
    in most passes, often several in a row): the guard, which acts on any growth with a threshold
    of 1, must not act at 1.5."""
    rng = np.random.default_rng(seed)
    floor = np.array([1e-8, 1e-7, 3e-8])
    passes = (floor * rng.uniform(1.0, 1.5, size=(200, 3))).tolist()
    assert Drive(DivergenceGuard(2, 0.5, True, growth_threshold=1.5)).run(passes) == []
    assert Drive(DivergenceGuard(2, 0.5, True, growth_threshold=1.0)).run(passes) != []


def test_a_disturbance_switching_on_after_a_small_rise_is_not_divergence() -> None:
    # converging, a 1.08x rise on joint 2, then a 1000x jump on every joint that learning removes
    passes = [[1.0, 1, 1], [0.5, 0.5, 0.5], [0.25, 0.25, 0.25], [0.2, 0.27, 0.2], [300.0, 300, 300],
              [3.0, 5, 3], [0.3, 0.4, 0.3], [0.2, 0.25, 0.2]]
    drive = Drive(DivergenceGuard(2, 0.5, True))
    assert drive.run(passes) == []
    assert drive.law.alpha == 2.0


def test_rolls_back_to_where_the_growth_began_not_to_the_best_pass() -> None:
    # pass 1 is the best; joint 3 rises a little (2), falls (3), then grows 2.7x and 8x over pass 3
    passes = [[1.0, 1, 1], [0.1, 0.1, 0.1], [0.09, 0.09, 0.12], [0.08, 0.08, 0.11], [0.07, 0.07, 0.3],
              [0.06, 0.06, 0.9]]
    drive = Drive(DivergenceGuard(2, 0.5, True))
    notes = drive.run(passes)
    assert [i for i, _ in notes] == [5]
    note = notes[0][1]
    assert "axis 3" in note and "pass 3 ran with" in note and "alpha 2 -> 1" in note
    np.testing.assert_array_equal(drive.law.feedforward, drive.started[3])
    assert drive.law.iteration == 6 and drive.law.alpha == 1.0


def test_slow_steady_growth_is_caught_once_it_passes_the_threshold() -> None:
    # 1.25x a pass from pass 2: 1.25x (not counted), 1.56x (1), 1.95x (2: acts)
    passes = [[1.0, 1, 1], [0.5, 0.5, 0.5], *([0.5, 0.5 * 1.25**k, 0.5] for k in range(1, 6))]
    notes = Drive(DivergenceGuard(2, 0.5, True)).run(passes)
    assert [i for i, _ in notes][:1] == [4] and "pass 1 ran with" in notes[0][1]


def test_an_abort_rolls_back_to_the_oldest_growth_in_progress() -> None:
    drive = Drive(DivergenceGuard(2, 0.5, True))
    assert drive.run([[1.0, 1, 1], [0.5, 0.5, 0.5], [0.4, 0.6, 0.4]]) == []  # joint 2 grows from pass 1
    recovery = drive.guard.after_abort("following error on q2: 2.1 outside +-2", drive.law, drive.law.state)
    assert recovery is not None and recovery.goes_on and "pass 1 ran with" in recovery.note
    np.testing.assert_array_equal(drive.law.feedforward, drive.started[1])
    quiet = Drive(DivergenceGuard(2, 0.5, True))
    quiet.run([[1.0, 1, 1], [0.5, 0.5, 0.5]])  # no growth: back to the last completed pass
    recovery = quiet.guard.after_abort("position limit on d3", quiet.law, quiet.law.state)
    assert recovery is not None and "pass 1 ran with" in recovery.note


def test_an_abort_is_never_replayed() -> None:
    """Each aborted pass is followed by a state that differs from the one that aborted: the last
    completed pass's profile (gain shrunk), then the feedback alone, then the end of the run."""
    drive = Drive(DivergenceGuard(2, 0.5, True))
    drive.run([[1.0, 1, 1], [0.5, 0.5, 0.5]])  # passes 0 and 1 completed; the law now holds pass 1's learning
    tried = []
    for _ in range(4):
        ran = drive.law.state
        recovery = drive.guard.after_abort("following error on q2: 2.1 outside +-2", drive.law, ran)
        assert recovery is not None
        tried.append((recovery.goes_on, ran.feedforward.copy(), drive.law.feedforward.copy()))
        if not recovery.goes_on:
            assert "run ends" in recovery.note and "feedback alone" in recovery.note
            break
    assert [t[0] for t in tried] == [True, True, False]
    for _, ran, installed in tried[:2]:
        assert not np.array_equal(ran, installed)  # never the state that just aborted
    np.testing.assert_array_equal(tried[0][2], drive.started[1])  # the last completed pass's profile
    assert not tried[1][2].any()  # then the feedback alone
    assert drive.law.alpha == 0.5  # shrunk at each of the two roll-backs


def test_an_abort_of_the_first_pass_runs_the_feedback_alone() -> None:
    """Nothing completed yet: the state that aborted is not run again; the feedback alone is."""
    guard = DivergenceGuard(2, 0.5, True)
    law = Railc(4, (1.0,) * 3, (1.0,) * 3, GainSchedule(), 2.0)
    law.load_state(LawState(0, law.kp, law.kd, np.ones((4, 3)), 2.0))  # an inverse-dynamics start, say
    recovery = guard.after_abort("velocity limit on q1", law, law.state)
    assert recovery is not None and recovery.goes_on and "feedback alone" in recovery.note
    assert not law.feedforward.any() and law.iteration == 1
    again = guard.after_abort("velocity limit on q1", law, law.state)
    assert again is not None and not again.goes_on


def test_a_disturbance_after_a_rise_at_the_floor_is_not_divergence() -> None:
    """Two passes of floor wander beyond 1.5x (numerical floors do that), then a disturbance's
    1e6x jump: the jump restarts the count, and the next pass, which learning brings down, ends it."""
    passes = [[1e-5, 1e-5, 1e-5], [1e-8, 1e-8, 1e-8], [1e-8, 1e-8, 1.6e-8], [1e-8, 1e-8, 2.6e-8],
              [3e-2, 3e-2, 2e-2], [5e-3, 5e-3, 3e-3], [1e-3, 1e-3, 5e-4]]
    assert Drive(DivergenceGuard(3, 0.5, True)).run(passes) == []


def test_growth_in_jumps_is_still_caught() -> None:
    """Learning that runs away by 20x a pass: the first jump starts the count, the next ones add."""
    passes = [[1.0, 1, 1], [0.1, 0.1, 0.1], [0.1, 2.0, 0.1], [0.1, 40.0, 0.1], [0.1, 800.0, 0.1]]
    notes = Drive(DivergenceGuard(3, 0.5, True)).run(passes)
    assert [i for i, _ in notes] == [4] and "axis 2" in notes[0][1]


def test_a_bad_threshold_is_refused() -> None:
    with pytest.raises(ValueError, match="growth_threshold"):
        DivergenceGuard(2, 0.5, True, growth_threshold=0.9)
    with pytest.raises(ConfigError, match="learning.guard.growth_threshold"):
        parse_config("[learning.guard]\ngrowth_threshold = 0.9\n")


def test_the_defaults_last_and_sim_toml_keeps_the_papers_law() -> None:
    defaults = parse_config("").learning
    assert (defaults.law, defaults.initial, defaults.guard.enabled) == ("noilc", "inverse-dynamics", True)
    guard = make_guard(parse_config("[learning.guard]\ngrowth_threshold = 2.5\n"))
    assert guard is not None and guard.growth_threshold == 2.5
    paper = load_config(CONFIGS / "sim.toml").learning
    assert (paper.law, paper.initial, paper.guard.enabled) == ("railc", "zero", False)


def test_railc_at_alpha_3_still_trips_the_guard_without_an_abort(tmp_path) -> None:
    """configs/guard-demo.toml with room to diverge (wide limits, aborts not recovered): the
    growth itself must make the guard roll back, to the profile of pass 0."""
    text = effective_toml(load_config(CONFIGS / "guard-demo.toml")).replace("var/", f"{tmp_path}/")
    data = parse_config(text.replace("duration = 6.283185307179586", "duration = 1.0")).model_dump()
    data["safety"].update(position_min=[-50.0] * 3, position_max=[50.0] * 3, following_error_max=[50.0] * 3,
                          velocity_max=[500.0] * 3)
    data["limits"]["command"] = [1e4] * 3
    data["learning"]["guard"]["recover_aborts"] = False
    config = type(parse_config("")).model_validate(data)
    ref = make_reference(config)
    summaries = make_session(config, ref, make_law(config, ref.n_samples)).run(4)
    acted = [s for s in summaries if s.guard]
    assert acted and acted[0].status == "completed" and "rolled back to the profile pass 0 ran with" in acted[0].guard
