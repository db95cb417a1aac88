"""The point-to-point reference: at rest exactly at both ends and through every dwell, at every
waypoint when it stops there, C2 with derivatives that are the derivatives of its position, the
minimum-jerk motion through via points; and its config, one line per problem."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from railc_hil.app.assemble import make_reference
from railc_hil.app.config import ConfigError, load_config, parse_config
from railc_hil.control.trajectory import (
    TrajectoryError,
    first_sample_at,
    point_to_point,
    task_ends,
)
from tests.conftest import CONFIGS

TS = 1e-3


def grid_span(sample_time: float, end: float, extra: int) -> float:
    """A pass duration whose last sample is ``extra`` samples after the task's end."""
    return (first_sample_at(end, sample_time) + 1 + extra) * sample_time + sample_time / 2


@st.composite
def tasks(draw: st.DrawFn) -> dict:
    n = draw(st.integers(1, 3))
    k = draw(st.integers(1, 5))
    position = st.floats(-1.0, 1.0)
    per_joint = lambda values: st.lists(values, min_size=n, max_size=n)  # noqa: E731
    dwell = st.one_of(st.just(0.0), st.floats(0.0, 0.3))
    task = {
        "start": draw(per_joint(position)),
        "positions": draw(st.lists(per_joint(position), min_size=k, max_size=k)),
        "moves": draw(st.lists(per_joint(st.floats(0.05, 0.6)), min_size=k, max_size=k)),
        "dwells": draw(st.lists(per_joint(dwell), min_size=k, max_size=k)),
        "profile": draw(st.sampled_from(["quintic", "minimum-jerk"])),
        "sample_time": draw(st.sampled_from([1e-3, 1e-2, 2.5e-3])),
    }
    end = float(np.max(task_ends(np.array(task["moves"]), np.array(task["dwells"]))))
    task["duration"] = grid_span(task["sample_time"], end, draw(st.integers(0, 50)))
    return task


def build(task: dict):
    return point_to_point(task["sample_time"], task["duration"], task["start"], task["positions"], task["moves"],
                          task["dwells"], task["profile"])


def timeline(task: dict, j: int) -> list[tuple[float, float, float]]:
    """(arrival, end of dwell, position) of each waypoint of joint j."""
    t, out = 0.0, []
    for p, move, dwell in zip(task["positions"], task["moves"], task["dwells"]):
        t = t + move[j]
        out.append((t, t + dwell[j], p[j]))
        t = t + dwell[j]
    return out


@settings(max_examples=150, deadline=None)
@given(task=tasks())
def test_at_rest_exactly_at_both_ends_and_through_every_dwell(task) -> None:
    ref, ts = build(task), task["sample_time"]
    np.testing.assert_array_equal(ref.q[0], task["start"])
    assert not ref.qdot[0].any() and not ref.qddot[0].any()
    np.testing.assert_array_equal(ref.q[-1], task["positions"][-1])
    assert not ref.qdot[-1].any() and not ref.qddot[-1].any()
    for j in range(ref.n_axes):
        stops = timeline(task, j)
        for k, (arrive, leave, p) in enumerate(stops):
            last = k == len(stops) - 1
            stopped = task["profile"] == "quintic" or task["dwells"][k][j] > 0 or last
            first = first_sample_at(arrive, ts)
            end = ref.n_samples if last else first_sample_at(leave, ts)
            if not stopped or first >= end:
                continue  # a via point, or a dwell shorter than the gap to the next sample
            np.testing.assert_array_equal(ref.q[first:end, j], p)  # the waypoint itself, reached
            assert not ref.qdot[first:end, j].any() and not ref.qddot[first:end, j].any()


@settings(max_examples=150, deadline=None)
@given(task=tasks())
def test_c2_with_derivatives_that_are_the_derivatives_of_its_position(task) -> None:
    ref, ts = build(task), task["sample_time"]
    assume(ref.n_samples >= 5)
    vmax, amax = np.max(np.abs(ref.qdot), axis=0), np.max(np.abs(ref.qddot), axis=0)
    jerk = np.max(np.abs(np.diff(ref.qddot, axis=0)), axis=0) / ts  # bounds |q'''| between samples
    assert np.all(np.isfinite(amax))
    # q and qdot continuous: no step between samples beyond what the derivative allows (its
    # sampled peak may miss the true one by a sample's change of it)
    assert np.all(np.abs(np.diff(ref.q, axis=0)) <= (vmax + amax * ts) * ts * (1 + 1e-9) + 1e-12)
    assert np.all(np.abs(np.diff(ref.qdot, axis=0)) <= (amax + jerk * ts) * ts * (1 + 1e-9) + 1e-12)
    # central differences: O(ts^2 q''') on q; on qdot O(ts q''') where the jerk jumps (a stop)
    np.testing.assert_allclose(np.gradient(ref.q, ts, axis=0, edge_order=2), ref.qdot,
                               atol=float(np.max(jerk)) * ts**2 + 1e-9)
    np.testing.assert_allclose(np.gradient(ref.qdot, ts, axis=0, edge_order=2), ref.qddot,
                               atol=float(np.max(jerk)) * ts + 1e-9)


def test_one_move_is_the_rest_to_rest_quintic() -> None:
    ref = point_to_point(TS, 2.0, [0.5], [[1.5]], [[1.0]], [[0.0]])
    s = ref.times[:1000]
    np.testing.assert_allclose(ref.q[:1000, 0], 0.5 + 10 * s**3 - 15 * s**4 + 6 * s**5, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ref.qdot[:1000, 0], 30 * s**2 * (1 - s) ** 2, atol=1e-13)
    np.testing.assert_allclose(ref.qddot[:1000, 0], 60 * s * (1 - s) * (1 - 2 * s), atol=1e-12)
    np.testing.assert_array_equal(ref.q[1000:, 0], 1.5)
    assert np.max(ref.qdot) == pytest.approx(15 / 8, rel=1e-6)


def test_minimum_jerk_through_a_via_point_by_hand() -> None:
    """0 -> 1 -> 0 in 1 s each, passing through 1: by symmetry the via point is reached at rest in
    velocity with zero jerk; the jerk of a segment from rest, 60 + 9a, is zero at a = -20/3."""
    ref = point_to_point(TS, 3.0, [0.0], [[1.0], [0.0]], [[1.0], [1.0]], [[0.0], [0.0]], "minimum-jerk")
    assert ref.q[1000, 0] == pytest.approx(1.0, abs=1e-12)
    assert ref.qdot[1000, 0] == pytest.approx(0.0, abs=1e-12)
    assert ref.qddot[1000, 0] == pytest.approx(-20 / 3, rel=1e-9)
    quintic = point_to_point(TS, 3.0, [0.0], [[1.0], [0.0]], [[1.0], [1.0]], [[0.0], [0.0]], "quintic")
    assert (quintic.q[1000, 0], quintic.qdot[1000, 0], quintic.qddot[1000, 0]) == (1.0, 0.0, 0.0)  # stops there


def integral_of_jerk_squared(ref) -> float:
    jerk = np.diff(ref.qddot, axis=0) / ref.sample_time
    return float(np.sum(jerk**2) * ref.sample_time)


@settings(max_examples=60, deadline=None)
@given(vias=st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=4), data=st.data())
def test_minimum_jerk_has_less_jerk_than_stopping_at_the_via_points(vias, data) -> None:
    k = len(vias) + 1
    moves = [[data.draw(st.floats(0.2, 0.8))] for _ in range(k)]
    positions, dwells = [[v] for v in vias] + [[0.0]], [[0.0]] * k
    duration = grid_span(TS, float(np.sum(moves)), 10)
    through = point_to_point(TS, duration, [0.0], positions, moves, dwells, "minimum-jerk")
    stopping = point_to_point(TS, duration, [0.0], positions, moves, dwells, "quintic")
    assert integral_of_jerk_squared(through) <= integral_of_jerk_squared(stopping) * (1 + 1e-6)


def test_with_a_dwell_at_every_waypoint_both_profiles_are_one_motion() -> None:
    args = (TS, 4.0, [0.0, 0.1], [[1.0, -0.5], [0.0, 0.1]], [[1.0, 0.7], [1.2, 1.0]], [[0.4, 0.2], [0.3, 0.3]])
    a, b = point_to_point(*args, "quintic"), point_to_point(*args, "minimum-jerk")
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)
    np.testing.assert_allclose(a.qddot, b.qddot, atol=1e-9)


def test_each_joint_keeps_its_own_times() -> None:
    ref = point_to_point(TS, 3.0, [0.0, 0.0], [[1.0, 1.0]], [[1.0, 2.0]], [[0.0, 0.0]])
    assert ref.q[1000, 0] == 1.0 and ref.qdot[1000, 0] == 0.0
    assert ref.q[1000, 1] == pytest.approx(0.5) and ref.qdot[1000, 1] == pytest.approx(15 / 16)


def test_the_math_refuses_what_the_config_refuses() -> None:
    with pytest.raises(TrajectoryError, match="take 2.5 s, the pass's last sample is at 1.999"):
        point_to_point(TS, 2.0, [0.0], [[1.0]], [[2.0]], [[0.5]])
    with pytest.raises(TrajectoryError, match="at least a sample"):
        point_to_point(TS, 2.0, [0.0], [[1.0]], [[1e-4]], [[0.0]])
    with pytest.raises(TrajectoryError, match="profile"):
        point_to_point(TS, 2.0, [0.0], [[1.0]], [[1.0]], [[0.0]], "cubic")


# ------------------------------------------------------------------------------ the config
TASK = """
[timing]
duration = 4.0
[reference]
kind = "point-to-point"
start = [0.0, 0.0, 0.0]
[[reference.waypoints]]
position = [0.8, -0.5, 0.3]
move = 1.0
dwell = 0.5
[[reference.waypoints]]
position = [0.0, 0.0, 0.0]
move = [1.0, 1.2, 0.8]
"""


def problems(text: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(text, "f.toml")
    return info.value.lines


def test_a_task_in_toml_with_one_number_for_every_joint() -> None:
    config = parse_config(TASK)
    first, second = config.reference.waypoints
    assert first.move == [1.0] * 3 and first.dwell == [0.5] * 3 and second.dwell == [0.0] * 3
    ref = make_reference(config)
    assert ref.n_samples == 4000
    np.testing.assert_array_equal(ref.q[1000], [0.8, -0.5, 0.3])
    np.testing.assert_array_equal(ref.q[-1], [0.0, 0.0, 0.0])


def test_a_two_joint_robot_gets_its_dwells_and_phases_filled_for_two(tmp_path) -> None:
    text = (TASK.replace("[0.8, -0.5, 0.3]", "[0.8, -0.5]").replace("[0.0, 0.0, 0.0]", "[0.0, 0.0]")
            .replace("[1.0, 1.2, 0.8]", "[1.0, 1.2]"))
    extra = '[[plant.disturbance.terms]]\nkind = "sinusoid"\namplitude = 1.0\nomega = 3.0\n'
    path = tmp_path / "planar-task.toml"
    path.write_text(f'extends = "{CONFIGS / "planar-2link.toml"}"\n{text}{extra}')
    config = load_config(path)
    assert config.reference.waypoints[1].dwell == [0.0, 0.0]
    assert config.plant.disturbance.terms[0].phase == [0.0, 0.0]
    assert make_reference(config).n_axes == 2


@pytest.mark.parametrize("change, line", [
    (("position = [0.8, -0.5, 0.3]", "position = [0.8, -0.5, 2.5]"),
     "f.toml: reference.waypoints.0.position: d3 = 2.5 is above safety.position_max = 2"),
    (("position = [0.0, 0.0, 0.0]", "position = [-4.0, 0.0, -3.0]"),
     "f.toml: reference.waypoints.1.position: q1 = -4 is below safety.position_min = -3.5, "
     "d3 = -3 is below safety.position_min = -2"),
    (("start = [0.0, 0.0, 0.0]", "start = [0.0, 3.6, 0.0]"),
     "f.toml: reference.start: q2 = 3.6 is above safety.position_max = 3.5"),
    (("move = 1.0", "move = 0.0"),
     "f.toml: reference.waypoints.0.move: q1 = 0 s, q2 = 0 s, d3 = 0 s: a move takes at least one sample "
     "(timing.sample_time = 0.001 s)"),
    (("move = [1.0, 1.2, 0.8]", "move = [1.0, -1.2, 0.0005]"),
     "f.toml: reference.waypoints.1.move: q2 = -1.2 s, d3 = 0.0005 s: a move takes at least one sample "
     "(timing.sample_time = 0.001 s)"),
    (("dwell = 0.5", "dwell = [0.5, -0.1, 0.5]"),
     "f.toml: reference.waypoints.0.dwell: q2 = -0.1 s: a dwell is 0 s or longer"),
    (("move = 1.0", "move = [1.0, nan, 1.0]"), "f.toml: reference.waypoints.0.move.1: Input should be a finite number"),
    (("duration = 4.0", "duration = 2.5"),
     "f.toml: timing.duration: 2.5 s is too short for the point-to-point task: the moves and dwells of q2 take "
     "2.7 s, and every joint must be at rest by the pass's last sample, at 2.499 s (make timing.duration at least "
     "2.701 s)"),
    (("move = [1.0, 1.2, 0.8]", "move = [1.0, 1.2]"),
     "f.toml: reference.waypoints.1.move: expected 3 values (one per joint), got 2"),
    (('kind = "point-to-point"', 'kind = "point-to-point"\nprofile = "cubic"'),
     "f.toml: reference.profile: Input should be 'quintic' or 'minimum-jerk'"),
    (("start = [0.0, 0.0, 0.0]\n", ""), "f.toml: reference.start: Field required"),
])
def test_each_config_problem_is_one_line(change, line) -> None:
    assert problems(TASK.replace(*change)) == [line]


def test_a_task_with_no_waypoints_is_one_line() -> None:
    text = TASK[: TASK.index("[[reference.waypoints]]")] + "waypoints = []\n"
    assert problems(text) == ["f.toml: reference.waypoints: List should have at least 1 item after validation, "
                              "not 0"]


def test_an_exact_fit_ends_at_rest_on_the_last_sample() -> None:
    config = parse_config(TASK.replace("duration = 4.0", "duration = 2.701"))
    ref = make_reference(config)
    assert ref.n_samples == 2701
    np.testing.assert_array_equal(ref.q[-1], [0.0, 0.0, 0.0])
    assert not ref.qdot[-1].any()
