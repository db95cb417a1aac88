"""The de-icing arm's dynamics: the structural properties the stability argument and the
learning laws rely on, each checked against something computed independently of the
analytic formulas in railc_hil.model.deicing_arm (finite differences, hand values, physics).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from railc_hil.model import ArmParameters, DeicingArm, ViscousCoulombFriction
from sim_backend.plant import Plant

# the paper's parameters, written out again so that hand values do not read the code's defaults
M1, M2, M3, L1, L2, G = 3.0, 2.0, 2.5, 0.14, 0.32, 9.8

ARM = DeicingArm()
RNG_SEED = 20240611


def random_configurations(n: int, seed: int = RNG_SEED) -> np.ndarray:
    """Configurations in the workspace q1, q2 in [-pi, pi], d3 in [-1, 1]."""
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(-math.pi, math.pi, n), rng.uniform(-math.pi, math.pi, n), rng.uniform(-1, 1, n)]
    )


def random_states(n: int, seed: int = RNG_SEED) -> list[tuple[np.ndarray, np.ndarray]]:
    """(q, qdot) pairs with velocities of a few rad/s (m/s), the reference's range."""
    rng = np.random.default_rng(seed + 1)
    return [(q, rng.uniform(-3, 3, 3)) for q in random_configurations(n, seed)]


def d_inertia(q: np.ndarray, k: int, h: float = 1e-6) -> np.ndarray:
    """dD/dq_k by central differences (error O(h^2), round-off O(eps/h) ~ 1e-10)."""
    step = np.zeros(3)
    step[k] = h
    return (ARM.inertia(q + step) - ARM.inertia(q - step)) / (2 * h)


# ---------------------------------------------------------------- hand-derived eigenvalue bounds
# D = diag(D11, B) with B = [[D22, D23], [D23, m3]] the (q2, d3) block, so eig(D) = {D11} u eig(B).
D22 = M2 * L2**2 / 4 + M3 * L2**2  # 0.3072
TRACE_B = D22 + M3  # 2.8072; both eigenvalues of B are positive, so lambda_max(B) < trace
# det B = m3 (D22 - m3 l2^2 c2^2) is smallest at |c2| = 1, and so is lambda_min(B):
DET_B_MIN = M3 * (D22 - M3 * L2**2)  # 0.128
LAMBDA_B_MIN = (TRACE_B - math.sqrt(TRACE_B**2 - 4 * DET_B_MIN)) / 2  # 0.04636
# D11(c2) = m1 l1^2/4 + m2 (l1 + l2 c2/2)^2 + m3 (l1 + l2 c2)^2 is a parabola in c2, smallest at
# m2 (l1 + l2 c/2) / 2 + m3 (l1 + l2 c) = 0, i.e. c* = -(m2 + 2 m3) l1 / (l2 (m2/2 + 2 m3)) = -0.51
C_STAR = -(M2 + 2 * M3) * L1 / (L2 * (M2 / 2 + 2 * M3))
D11_MIN = M1 * L1**2 / 4 + M2 * (L1 + L2 * C_STAR / 2) ** 2 + M3 * (L1 + L2 * C_STAR) ** 2  # 0.02287
D11_MAX = M1 * L1**2 / 4 + M2 * (L1 + L2 / 2) ** 2 + M3 * (L1 + L2) ** 2  # at c2 = 1: 0.7237
# for c2 >= 0 (|q2| <= pi/2, which contains the paper's reference) D11 >= its value at c2 = 0
D11_MIN_FRONT = M1 * L1**2 / 4 + (M2 + M3) * L1**2  # 0.1029


def test_hand_derived_constants_are_what_the_arithmetic_says() -> None:
    """Guard the hand derivation itself (these are the numbers quoted in the docstrings)."""
    assert pytest.approx(-0.5104, abs=1e-4) == C_STAR
    assert pytest.approx(0.02287, abs=1e-5) == D11_MIN
    assert pytest.approx(0.0464, abs=1e-4) == LAMBDA_B_MIN
    assert pytest.approx(0.7237, abs=1e-4) == D11_MAX


# ------------------------------------------------------------------------------ Property 1
def test_inertia_symmetric_positive_definite_and_bounded() -> None:
    """Property 1: lambda_min >= m_low > 0 and lambda_max <= m_high over the whole workspace."""
    lo = min(D11_MIN, LAMBDA_B_MIN)  # = D11_MIN: the folded arm (q2 near +-2.1) is lightest
    hi = max(D11_MAX, TRACE_B)
    seen_min = math.inf
    for q in random_configurations(2000):
        d = ARM.inertia(q)
        assert d.shape == (3, 3)
        np.testing.assert_array_equal(d, d.T)
        lam = np.linalg.eigvalsh(d)
        assert lam[0] >= lo * (1 - 1e-12)
        assert lam[-1] <= hi
        seen_min = min(seen_min, lam[0])
    # the bound is attained up to sampling: some random q2 lands near c* and gets close to it
    assert seen_min < 1.05 * lo


def test_inertia_lambda_min_above_004_where_link_2_points_outward() -> None:
    """lambda_min >= 0.04 holds for |q2| <= pi/2 (c2 >= 0, where D11 >= 0.103 and the block
    gives 0.0464) -- not on all of [-pi, pi], where D11 falls to 0.0229 (see D11_MIN)."""
    rng = np.random.default_rng(RNG_SEED + 7)
    for _ in range(1000):
        q = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi / 2, math.pi / 2), rng.uniform(-1, 1)])
        lam = np.linalg.eigvalsh(ARM.inertia(q))
        assert lam[0] >= 0.04
        assert lam[0] >= min(D11_MIN_FRONT, LAMBDA_B_MIN) * (1 - 1e-12)


def test_inertia_minimum_over_q2_matches_hand_derivation() -> None:
    """Scanning q2 finely, the smallest eigenvalue is D11 at c2 = c*, as derived by hand."""
    q2 = np.linspace(-math.pi, math.pi, 4001)
    lam_min = np.array([np.linalg.eigvalsh(ARM.inertia(np.array([0.0, x, 0.0])))[0] for x in q2])
    assert lam_min.min() == pytest.approx(D11_MIN, rel=1e-4)
    assert abs(math.cos(q2[np.argmin(lam_min)]) - C_STAR) < 2e-3


def test_inertia_depends_on_q2_only() -> None:
    """Joint 1 is about a vertical axis and d3 slides vertically: neither changes D."""
    for q in random_configurations(50):
        shifted = q + np.array([1.234, 0.0, -0.567])
        np.testing.assert_array_equal(ARM.inertia(q), ARM.inertia(shifted))


# ------------------------------------------------------------------------------ Property 2
def test_ddot_minus_2c_is_skew_symmetric() -> None:
    """Property 2, with Ddot = d/dt D(q(t)) = dD/dq . qdot taken by finite differences along qdot."""
    h = 1e-6
    rng = np.random.default_rng(RNG_SEED + 2)
    for q, v in random_states(300):
        d_dot = (ARM.inertia(q + h * v) - ARM.inertia(q - h * v)) / (2 * h)
        n = d_dot - 2 * ARM.coriolis(q, v)
        np.testing.assert_allclose(n + n.T, 0.0, atol=1e-7)
        x = rng.normal(size=3)
        assert abs(x @ n @ x) < 1e-6 * (1 + x @ x)


def test_coriolis_equals_christoffel_symbols_of_inertia() -> None:
    """C_ij = sum_k c_ijk qdot_k with c_ijk = (dD_ij/dq_k + dD_ik/dq_j - dD_jk/dq_i) / 2."""
    for q, v in random_states(200):
        dd = np.stack([d_inertia(q, k) for k in range(3)])  # dd[k, i, j] = dD_ij / dq_k
        c = np.zeros((3, 3))
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    c[i, j] += 0.5 * (dd[k, i, j] + dd[j, i, k] - dd[i, j, k]) * v[k]
        np.testing.assert_allclose(ARM.coriolis(q, v), c, atol=1e-8)


def test_gravity_is_gradient_of_potential() -> None:
    """G(q) = dV/dq; checked by central differences of potential_energy()."""
    h = 1e-6
    for q in random_configurations(200):
        grad = np.array(
            [(ARM.potential_energy(q + h * e) - ARM.potential_energy(q - h * e)) / (2 * h) for e in np.eye(3)]
        )
        np.testing.assert_allclose(ARM.gravity(q), grad, atol=1e-7)


def test_scalar_acceleration_equals_matrix_solve() -> None:
    """The integrator's fast path is the same dynamics as D^-1 (f - C qdot - G)."""
    rng = np.random.default_rng(RNG_SEED + 3)
    for q, v in random_states(500):
        force = rng.uniform(-50, 50, 3)
        expected = np.linalg.solve(ARM.inertia(q), force - ARM.coriolis(q, v) @ v - ARM.gravity(q))
        got = ARM.acceleration(tuple(q), tuple(v), tuple(force))
        assert len(got) == 3
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)


def test_scalar_acceleration_with_other_parameters() -> None:
    """The fast path caches parameter combinations at construction; they must follow params."""
    arm = DeicingArm(ArmParameters(m1=1.0, m2=4.0, m3=0.7, l1=0.5, l2=0.2, g=3.0))
    rng = np.random.default_rng(5)
    for q, v in random_states(100, seed=11):
        force = rng.uniform(-10, 10, 3)
        expected = np.linalg.solve(arm.inertia(q), force - arm.coriolis(q, v) @ v - arm.gravity(q))
        np.testing.assert_allclose(arm.acceleration(tuple(q), tuple(v), tuple(force)), expected, rtol=1e-10)


# ------------------------------------------------------------------------------ energy
def energy(q: tuple[float, ...], v: tuple[float, ...]) -> float:
    qa, va = np.asarray(q), np.asarray(v)
    return float(0.5 * va @ ARM.inertia(qa) @ va + ARM.potential_energy(qa))


def max_energy_drift(dt: float, seconds: float, q0: tuple[float, ...], v0: tuple[float, ...]) -> float:
    plant = Plant(ARM, friction=None, disturbance=None)
    plant.set_state(q0, v0)
    e0 = energy(q0, v0)
    worst = 0.0
    for _ in range(int(round(seconds / dt))):
        plant.step((0.0, 0.0, 0.0), dt, substeps=1)
        worst = max(worst, abs(energy(plant.q, plant.qdot) - e0))
    return worst / abs(e0)


Q0, V0 = (0.3, 0.5, 0.1), (1.0, -0.5, 0.3)


def test_unforced_frictionless_plant_conserves_energy() -> None:
    """RK4's global error is O(h^4): with the arm's fastest time scale around 0.1 s and h = 1 ms,
    (h/0.1 s)^4 ~ 1e-8 per unit time, so over 5 s the relative drift must stay below 1e-6
    (a first- or second-order integrator, or a wrong C or G, would drift by 1e-3 or more)."""
    assert max_energy_drift(1e-3, 5.0, Q0, V0) < 1e-6


def test_energy_drift_scales_as_fourth_power_of_step() -> None:
    """Doubling h should multiply the drift by about 2^4 = 16: the integrator is really RK4 and
    the drift is integration error, not a modelling inconsistency (which would not shrink)."""
    ratio = max_energy_drift(2e-3, 2.0, Q0, V0) / max_energy_drift(1e-3, 2.0, Q0, V0)
    assert 8 < ratio < 32


def test_energy_decreases_monotonically_with_friction() -> None:
    """dE/dt = -qdot^T f(qdot) <= 0 for viscous plus Coulomb friction and no input."""
    plant = Plant(ARM, friction=ViscousCoulombFriction(), disturbance=None)
    plant.set_state(Q0, V0)
    previous = energy(Q0, V0)
    start = previous
    for _ in range(5000):
        plant.step((0.0, 0.0, 0.0), 1e-3, substeps=1)
        now = energy(plant.q, plant.qdot)
        assert now <= previous + 1e-12 * abs(previous)
        previous = now
    assert previous < start - 1.0  # and it really dissipates (d3 sinks at terminal velocity)


# ------------------------------------------------------------------------------ hand values
def test_inertia_hand_values_at_q2_zero() -> None:
    d = ARM.inertia(np.array([0.7, 0.0, -0.3]))
    d11 = M1 * L1**2 / 4 + M2 * (L1 + L2 / 2) ** 2 + M3 * (L1 + L2) ** 2
    assert d11 == pytest.approx(0.0147 + 0.18 + 0.529)  # the same sum done term by term
    assert d[0, 0] == pytest.approx(d11, rel=1e-12)
    assert d[1, 1] == pytest.approx(0.0512 + 0.256, rel=1e-12)  # m2 l2^2/4 + m3 l2^2
    assert d[1, 2] == pytest.approx(M3 * L2, rel=1e-12)  # 0.8
    assert d[2, 2] == pytest.approx(M3, rel=1e-12)
    assert d[0, 1] == d[0, 2] == 0.0
    lam_block = np.linalg.eigvalsh(d[1:, 1:])
    assert lam_block[0] == pytest.approx(0.0464, abs=1e-4)
    assert lam_block[0] == pytest.approx(LAMBDA_B_MIN, rel=1e-9)


def test_inertia_hand_values_at_q2_half_pi() -> None:
    """Link 2 vertical: m2 and m3 sit at radius l1, and D23 = m3 l2 cos q2 vanishes."""
    d = ARM.inertia(np.array([0.0, math.pi / 2, 0.0]))
    assert d[0, 0] == pytest.approx(M1 * L1**2 / 4 + (M2 + M3) * L1**2, rel=1e-12)
    assert d[1, 2] == pytest.approx(0.0, abs=1e-15)


def test_gravity_and_potential_hand_values() -> None:
    q = np.array([0.0, 0.0, 0.5])
    np.testing.assert_allclose(ARM.gravity(q), [0.0, (M2 / 2 + M3) * G * L2, M3 * G], rtol=1e-12)
    np.testing.assert_allclose(ARM.gravity(q), [0.0, 10.976, 24.5], rtol=1e-12)
    assert ARM.potential_energy(q) == pytest.approx(M3 * G * 0.5)
    # link 2 straight up: gravity torque on joint 2 vanishes, potential is (m2/2 + m3) g l2 + m3 g d3
    up = np.array([0.0, math.pi / 2, 0.0])
    assert ARM.gravity(up)[1] == pytest.approx(0.0, abs=1e-12)
    assert ARM.potential_energy(up) == pytest.approx(3.5 * 9.8 * 0.32)


def test_coriolis_hand_value() -> None:
    """At q2 = pi/2 only the m3 term of dD23/dq2 = -m3 l2 sin q2 and dD11/dq2 survive."""
    q, v = np.array([0.0, math.pi / 2, 0.0]), np.array([0.0, 2.0, 0.0])
    # (C qdot)_3 = -m3 l2 sin(q2) v2^2: the centrifugal pull of m3 swinging on link 2
    assert (ARM.coriolis(q, v) @ v)[2] == pytest.approx(-M3 * L2 * 4.0, rel=1e-12)


# ------------------------------------------------------------------------------ parameters
def test_arm_parameter_defaults_are_the_papers() -> None:
    p = ArmParameters()
    assert (p.m1, p.m2, p.m3, p.l1, p.l2, p.g) == (M1, M2, M3, L1, L2, G)


@pytest.mark.parametrize("name", ["m1", "m2", "m3", "l1", "l2"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_arm_parameters_reject_non_positive(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=name):
        ArmParameters(**{name: value})


@pytest.mark.parametrize("value", [-9.8, math.nan])
def test_arm_parameters_reject_bad_gravity(value: float) -> None:
    with pytest.raises(ValueError, match="g"):
        ArmParameters(g=value)


def test_arm_parameters_accept_zero_gravity() -> None:
    """g = 0 is a legitimate (bench, horizontal) setting: then G vanishes identically."""
    arm = DeicingArm(ArmParameters(g=0.0))
    np.testing.assert_array_equal(arm.gravity(np.array([0.1, 0.2, 0.3])), 0.0)
