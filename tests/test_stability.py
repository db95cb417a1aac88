"""The sampled-data gain bound, checked against closed forms.

For one inertia m with viscous friction b under ZOH and u = kp e + kd edot, the exact
discretisation over Ts gives, with x = b Ts / m,

    Phi = [[1, (1 - e^-x) m/b], [0, e^-x]],  Gamma = [[(Ts - (1 - e^-x) m/b)/b], [(1 - e^-x)/b]]

and the Jury condition 1 + tr + det > 0 of Phi - Gamma [kp kd] fails first as kd grows, at
kd = b coth(x/2) (+ an O(kp Ts) correction); for b -> 0 this is the familiar kd < 2 m / Ts.
The arm's viscous friction on (q2, d3) is 4 I, which commutes with the (q2, d3) inertia block,
so its lightest mode (lambda_min = 0.0464) is such a scalar system with b = 4.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from railc_hil.control.stability import gain_scale_bound, worst_spectral_radius, zoh_spectral_radius
from railc_hil.control.trajectory import sinusoid
from railc_hil.model import DeicingArm
from railc_hil.model.manipulator import Manipulator, Vector


class PointMass:
    """A single prismatic mass, the simplest Manipulator: D = m, C = 0, G = 0."""

    n = 1
    joint_kinds = ("prismatic",)

    def __init__(self, mass: float) -> None:
        self.mass = mass

    def inertia(self, q: np.ndarray) -> np.ndarray:
        return np.array([[self.mass]])

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        return np.zeros((1, 1))

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return np.zeros(1)

    def potential_energy(self, q: np.ndarray) -> float:
        return 0.0

    def acceleration(self, q: Vector, qdot: Vector, force: Vector) -> Vector:
        return (force[0] / self.mass,)


def kd_bound_with_friction(mass: float, b: float, ts: float) -> float:
    """b coth(b Ts / 2m), the scalar ZOH bound on kd (kp -> 0)."""
    x = b * ts / mass
    return b / math.tanh(x / 2)


def test_point_mass_is_a_manipulator() -> None:
    assert isinstance(PointMass(1.0), Manipulator)


def test_zoh_spectral_radius_closed_form_point_mass() -> None:
    """Frictionless: Phi = [[1, T], [0, 1]], Gamma = [[T^2/2m], [T/m]]; compare the eigenvalues."""
    m, ts = 2.0, 1e-3
    for kp, kd in [(10.0, 5.0), (1.0, 3000.0), (1e5, 100.0), (50.0, 4500.0)]:
        closed = np.array([[1 - kp * ts**2 / (2 * m), ts - kd * ts**2 / (2 * m)], [-kp * ts / m, 1 - kd * ts / m]])
        expected = np.max(np.abs(np.linalg.eigvals(closed)))
        got = zoh_spectral_radius(np.array([[m]]), np.array([0.0]), np.array([kp]), np.array([kd]), ts)
        assert got == pytest.approx(expected, rel=1e-10)


def test_zoh_spectral_radius_closed_form_with_friction() -> None:
    m, b, ts = 0.5, 3.0, 1e-2
    x = b * ts / m
    phi = np.array([[1, (1 - math.exp(-x)) * m / b], [0, math.exp(-x)]])
    gamma = np.array([[(ts - (1 - math.exp(-x)) * m / b) / b], [(1 - math.exp(-x)) / b]])
    for kp, kd in [(20.0, 2.0), (5.0, 200.0)]:
        expected = np.max(np.abs(np.linalg.eigvals(phi - gamma @ np.array([[kp, kd]]))))
        got = zoh_spectral_radius(np.array([[m]]), np.array([b]), np.array([kp]), np.array([kd]), ts)
        assert got == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize(("mass", "ts"), [(2.0, 1e-3), (0.05, 1e-3), (0.3, 1e-2)])
def test_point_mass_kd_bound_is_2m_over_ts(mass: float, ts: float) -> None:
    """No friction, kp tiny (kp/kd = 1e-2): the scale bound on kd = 1 is 2 m / Ts."""
    bound = gain_scale_bound(PointMass(mass), np.zeros((1, 1)), np.array([0.0]), np.array([1e-2]), np.array([1.0]), ts)
    assert bound == pytest.approx(2 * mass / ts, rel=1e-2)


def test_point_mass_kd_bound_with_friction() -> None:
    """Viscous friction widens the bound to b coth(b Ts / 2m) (here 6% above 2m/Ts)."""
    mass, b, ts = 0.05, 4.0, 1e-2
    bound = gain_scale_bound(PointMass(mass), np.zeros((1, 1)), np.array([b]), np.array([1e-3]), np.array([1.0]), ts)
    assert bound == pytest.approx(kd_bound_with_friction(mass, b, ts), rel=1e-2)
    assert bound > 1.05 * 2 * mass / ts


def test_point_mass_bound_just_inside_and_outside() -> None:
    m, ts = 1.0, 1e-3
    cfg, visc, kp = np.zeros((1, 1)), np.array([0.0]), np.array([1.0])
    inside = worst_spectral_radius(PointMass(m), cfg, visc, kp, np.array([0.99 * 2 * m / ts]), ts)
    outside = worst_spectral_radius(PointMass(m), cfg, visc, kp, np.array([1.01 * 2 * m / ts]), ts)
    assert inside < 1.0 < outside


# ------------------------------------------------------------------------------ the arm
ARM = DeicingArm()
VISCOUS = np.array([20.0, 4.0, 4.0])
LAMBDA_B_MIN = 0.04636  # hand value, test_model.py: lambda_min of the (q2, d3) block at |cos q2| = 1


def paper_configurations(ts: float) -> np.ndarray:
    """The paper's reference (sin 2t, cos 2t, sin 2t over one period 2 pi), every 50th sample."""
    ref = sinusoid(ts, 2 * math.pi, [1, 1, 1], [2, 2, 2], [0, math.pi / 2, 0], [0, 0, 0])
    return ref.q[::50]


def lambda_min_along(configurations: np.ndarray) -> float:
    return min(float(np.linalg.eigvalsh(ARM.inertia(q))[0]) for q in configurations)


def test_arm_lambda_min_along_reference_is_the_block_minimum() -> None:
    """q2 = cos 2t passes within 0.03 rad of 0, where the block is lightest."""
    for ts in (1e-3, 1e-2):
        assert lambda_min_along(paper_configurations(ts)) == pytest.approx(LAMBDA_B_MIN, rel=1e-3)


def test_arm_uniform_gain_bound_at_1ms() -> None:
    cfg = paper_configurations(1e-3)
    bound = gain_scale_bound(ARM, cfg, VISCOUS, np.ones(3), np.ones(3), 1e-3)
    lam = lambda_min_along(cfg)
    assert bound == pytest.approx(2 * lam / 1e-3, rel=3e-2)
    assert bound == pytest.approx(93.0, rel=3e-2)
    assert bound == pytest.approx(kd_bound_with_friction(lam, 4.0, 1e-3), rel=1e-2)


def test_arm_uniform_gain_bound_at_10ms() -> None:
    cfg = paper_configurations(1e-2)
    bound = gain_scale_bound(ARM, cfg, VISCOUS, np.ones(3), np.ones(3), 1e-2)
    lam = lambda_min_along(cfg)
    assert 9.3 <= bound <= 9.9
    assert bound >= 2 * lam / 1e-2  # friction only helps
    assert bound == pytest.approx(kd_bound_with_friction(lam, 4.0, 1e-2), rel=1e-2)
