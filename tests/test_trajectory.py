"""References: analytic derivatives must be the derivatives (the loop uses qdot_d directly in
edot), the step must be C2 (Assumption 1), and a bad CSV must fail loudly with a message that
says what is wrong instead of silently producing a shifted or resampled profile."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from railc_hil.control.trajectory import Reference, TrajectoryError, from_csv, periodic_step, sinusoid


def central_diff(x: np.ndarray, ts: float) -> np.ndarray:
    """Interior central differences, error O(ts^2 * x''')."""
    return (x[2:] - x[:-2]) / (2 * ts)


# ------------------------------------------------------------------------------ sinusoid
def test_sinusoid_grid_and_hand_values() -> None:
    ts = 1e-3
    ref = sinusoid(ts, 0.5, [1, 1, 1], [2, 2, 2], [0, math.pi / 2, 0], [0, 0, 0])
    assert ref.n_samples == 500  # [0, 0.5): k = 0 .. 499
    assert ref.n_axes == 3
    np.testing.assert_allclose(ref.times[[0, -1]], [0.0, 0.499])
    np.testing.assert_allclose(ref.q[0], [0.0, 1.0, 0.0], atol=1e-15)  # sin 0, cos 0, sin 0
    np.testing.assert_allclose(ref.qdot[0], [2.0, 0.0, 2.0], atol=1e-15)
    np.testing.assert_allclose(ref.qddot[0], [0.0, -4.0, 0.0], atol=1e-14)
    t = 0.25
    np.testing.assert_allclose(ref.q[250], [math.sin(2 * t), math.cos(2 * t), math.sin(2 * t)], rtol=1e-12)
    assert ref.q_rows[250] == ref.q[250].tolist()
    assert ref.qdot_rows[250] == ref.qdot[250].tolist()


def test_sinusoid_with_offset_and_amplitude() -> None:
    ref = sinusoid(0.01, 1.0, [0.5, 2.0], [3.0, 1.0], [0.0, 0.0], [1.0, -1.0])
    t = ref.times
    np.testing.assert_allclose(ref.q[:, 0], 1.0 + 0.5 * np.sin(3 * t), rtol=1e-12)
    np.testing.assert_allclose(ref.qdot[:, 1], 2.0 * np.cos(t), rtol=1e-12)
    np.testing.assert_allclose(ref.qddot[:, 0], -4.5 * np.sin(3 * t), atol=1e-12)


def test_sinusoid_derivatives_match_finite_differences() -> None:
    ts = 1e-3
    ref = sinusoid(ts, 2 * math.pi, [1, 0.5, 2], [2, 3, 1], [0, math.pi / 2, 0.3], [0, 0.2, 0])
    # error bound ts^2/6 * max|q'''| = 1e-6/6 * A w^3 <= 1e-6/6 * 13.5
    np.testing.assert_allclose(central_diff(ref.q, ts), ref.qdot[1:-1], atol=3e-6)
    np.testing.assert_allclose(central_diff(ref.qdot, ts), ref.qddot[1:-1], atol=1e-5)


def test_sample_grid_errors() -> None:
    with pytest.raises(TrajectoryError, match="sample_time"):
        sinusoid(0.0, 1.0, [1], [1], [0], [0])
    with pytest.raises(TrajectoryError, match="sample_time"):
        sinusoid(1.0, 1.0, [1], [1], [0], [0])


# ------------------------------------------------------------------------------ periodic step
TS = 1e-3
PERIOD, RISE = 1.0, 0.2
AMP = np.array([1.0, 2.0, -0.5])


@pytest.fixture(scope="module")
def step() -> Reference:
    return periodic_step(TS, 2 * PERIOD, list(AMP), PERIOD, RISE)


def test_periodic_step_values_zero_a_zero(step: Reference) -> None:
    """Rise over [0, rise), hold A until half a period, fall over [T/2, T/2 + rise), hold 0."""
    t = step.times
    phase = np.mod(t + 1e-12, PERIOD)
    holding_high = (phase >= RISE + 1e-9) & (phase <= PERIOD / 2 + 1e-9)
    holding_low = phase >= PERIOD / 2 + RISE + 1e-9
    assert holding_high.sum() > 100 and holding_low.sum() > 100
    np.testing.assert_allclose(step.q[holding_high], np.broadcast_to(AMP, (holding_high.sum(), 3)), atol=1e-12)
    np.testing.assert_allclose(step.q[holding_low], 0.0, atol=1e-12)
    np.testing.assert_allclose(step.q[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(step.q[1000], 0.0, atol=1e-12)  # start of the second period
    # the middle of the rising edge is the middle of the quintic: A/2, at slope 15/8 A / rise
    np.testing.assert_allclose(step.q[100], AMP / 2, rtol=1e-9)
    np.testing.assert_allclose(step.qdot[100], 15 / 8 * AMP / RISE, rtol=1e-9)
    # and the falling edge mirrors it
    np.testing.assert_allclose(step.q[600], AMP / 2, rtol=1e-9)
    np.testing.assert_allclose(step.qdot[600], -15 / 8 * AMP / RISE, rtol=1e-9)
    # the value stays between 0 and A throughout
    assert np.all(step.q / AMP >= -1e-12) and np.all(step.q / AMP <= 1 + 1e-12)


def test_periodic_step_is_c2(step: Reference) -> None:
    """No jumps in q, qdot or qddot from sample to sample beyond what the next derivative allows.

    The quintic's largest slope is 15/8 A/rise, curvature 10/sqrt(3) A/rise^2, jerk 60 A/rise^3;
    a jump in qddot at an edge would be of order the curvature (~144 A), far above 60 A/rise^3 Ts."""
    a = np.abs(AMP)
    bounds = [15 / 8 * a / RISE, 10 / math.sqrt(3) * a / RISE**2, 60 * a / RISE**3]
    for signal, bound in zip((step.q, step.qdot, step.qddot), bounds):
        jumps = np.abs(np.diff(signal, axis=0)).max(axis=0)
        assert np.all(jumps <= bound * TS * 1.001 + 1e-12)
    # the edges start and end at rest with zero curvature, which is what makes it C2
    for k in (0, 200, 500, 700, 1000):
        np.testing.assert_allclose(step.qdot[k], 0.0, atol=1e-9)
        np.testing.assert_allclose(step.qddot[k], 0.0, atol=1e-6)


def test_periodic_step_derivatives_match_finite_differences(step: Reference) -> None:
    # errors: ts^2/6 * max jerk = 1e-6/6 * 7500 A for qdot; the jerk jumps at the edge ends, so
    # allow the first-order term ts * 60 A/rise^3 / 2 for qddot there
    a = np.abs(AMP)
    np.testing.assert_allclose(central_diff(step.q, TS), step.qdot[1:-1], atol=float(2e-3 * a.max()))
    err = np.abs(central_diff(step.qdot, TS) - step.qddot[1:-1])
    assert np.all(err <= TS * 60 * a / RISE**3)


def test_periodic_step_rise_time_validation() -> None:
    with pytest.raises(TrajectoryError, match="rise_time"):
        periodic_step(TS, 1.0, [1.0], 1.0, 0.6)
    with pytest.raises(TrajectoryError, match="rise_time"):
        periodic_step(TS, 1.0, [1.0], 1.0, 0.0)
    ok = periodic_step(TS, 1.0, [1.0], 1.0, 0.5)  # rise_time = period/2 is the limit case
    assert ok.q.max() == pytest.approx(1.0, abs=1e-6)


# ------------------------------------------------------------------------------ from_csv
def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def quadratic_csv(tmp_path: Path, ts: float = 0.01, n: int = 6, derivatives: bool = False,
                  wrong: bool = False) -> Path:
    """q1 = 3 t^2, q2 = 1 - t: np.gradient with edge_order=2 differentiates these exactly. Given
    derivatives are the true ones marked by offsets of 1e-3 (inside the consistency tolerance),
    or, ``wrong``, values that integrate to something else entirely."""
    header = "t,q1,q2" + (",qdot1,qdot2,qddot1,qddot2" if derivatives else "")
    lines = [header]
    for k in range(n):
        t = k * ts
        row = [t, 3 * t * t, 1 - t]
        if derivatives:
            row += [100 + k, 200 + k, 7.0, 8.0] if wrong else [6 * t + 1e-3, -1 + 1e-3, 6 + 1e-3, 1e-3]
        lines.append(",".join(repr(float(x)) for x in row))
    return write(tmp_path / "ref.csv", "\n".join(lines) + "\n")


def test_from_csv_computes_missing_derivatives(tmp_path: Path) -> None:
    ref = from_csv(quadratic_csv(tmp_path), 0.01, 2)
    t = np.arange(6) * 0.01
    assert ref.n_samples == 6 and ref.n_axes == 2 and ref.sample_time == 0.01
    np.testing.assert_allclose(ref.q[:, 0], 3 * t**2, rtol=1e-12)
    np.testing.assert_allclose(ref.qdot[:, 0], 6 * t, atol=1e-10)
    np.testing.assert_allclose(ref.qdot[:, 1], -1.0, rtol=1e-10)
    np.testing.assert_allclose(ref.qddot[:, 0], 6.0, rtol=1e-8)
    np.testing.assert_allclose(ref.qddot[:, 1], 0.0, atol=1e-8)


def test_from_csv_uses_given_derivatives(tmp_path: Path) -> None:
    ref = from_csv(quadratic_csv(tmp_path, derivatives=True), 0.01, 2)
    t = np.arange(6) * 0.01
    np.testing.assert_array_equal(ref.qdot[:, 0], 6 * t + 1e-3)  # as given, not computed
    np.testing.assert_array_equal(ref.qdot[:, 1], np.full(6, -1 + 1e-3))
    np.testing.assert_array_equal(ref.qddot, np.tile([6 + 1e-3, 1e-3], (6, 1)))


def test_from_csv_refuses_derivatives_that_do_not_integrate_to_q(tmp_path: Path) -> None:
    expect_error(quadratic_csv(tmp_path, derivatives=True, wrong=True), 0.01, 2, "qdot1 does not match q1")


def test_from_csv_column_order_and_whitespace(tmp_path: Path) -> None:
    """Columns are found by name, so order and padding in the header do not matter."""
    path = write(tmp_path / "r.csv", " q2 , t ,q1\n5,0,1\n6,0.5,2\n7,1.0,3\n")
    ref = from_csv(path, 0.5, 2)
    np.testing.assert_array_equal(ref.q, [[1, 5], [2, 6], [3, 7]])


def expect_error(path: Path, sample_time: float, n_axes: int, *fragments: str) -> str:
    with pytest.raises(TrajectoryError) as info:
        from_csv(path, sample_time, n_axes)
    message = str(info.value)
    assert str(path) in message  # names the file
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_from_csv_missing_column(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", "t,q1\n0,1\n0.01,2\n")
    expect_error(path, 0.01, 2, "missing columns", "q2")


def test_from_csv_missing_time_column(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", "time,q1\n0,1\n0.01,2\n")
    expect_error(path, 0.01, 1, "missing columns t (")


def test_from_csv_non_numeric(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", "t,q1\n0,1\n0.01,abc\n")
    expect_error(path, 0.01, 1, "non-numeric", "abc")


def test_from_csv_nan(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", "t,q1,q2\n0,1,2\n0.01,nan,2\n0.02,1,2\n")
    expect_error(path, 0.01, 2, "non-finite", "row 3", "q1")


def test_from_csv_infinite(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", "t,q1\n0,1\n0.01,2\n0.02,inf\n")
    expect_error(path, 0.01, 1, "non-finite", "row 4")


def test_from_csv_non_uniform_grid(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", "t,q1\n0,1\n0.01,2\n0.025,3\n0.035,4\n")
    expect_error(path, 0.01, 1, "time grid", "step 2 is 0.015")


def test_from_csv_step_differs_from_sample_time(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", "t,q1\n0,1\n0.002,2\n0.004,3\n")
    expect_error(path, 0.001, 1, "time grid", "loop period 0.001")


def test_from_csv_t0_not_zero(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", "t,q1\n0.01,1\n0.02,2\n0.03,3\n")
    expect_error(path, 0.01, 1, "start at 0", "t[0] = 0.01")


def test_from_csv_missing_file(tmp_path: Path) -> None:
    expect_error(tmp_path / "nope.csv", 0.01, 1, "cannot read")


def test_from_csv_empty_file(tmp_path: Path) -> None:
    expect_error(write(tmp_path / "r.csv", ""), 0.01, 1, "empty")


def test_from_csv_header_only(tmp_path: Path) -> None:
    expect_error(write(tmp_path / "r.csv", "t,q1\n"), 0.01, 1, "at least three data rows")


def test_reference_error_is_a_value_error() -> None:
    """Callers that validate configuration catch ValueError; a bad reference is one."""
    assert issubclass(TrajectoryError, ValueError)
