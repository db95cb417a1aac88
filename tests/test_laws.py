"""Learning laws: the real path (PlantEmulator + run_pass + ActuatorLimits + end_pass) against
an independent NumPy re-implementation of the same experiment, plus hand-computed end_pass
updates on synthetic pass records.

The reference simulator below shares only the arm's matrices with the code under test (those
are checked on their own in test_model.py); friction, disturbance, ZOH, saturation, RK4, the
control law and every learning update are written again here from the paper's equations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from railc_hil.control import (
    ArimotoIlc,
    AslPd,
    FixedPd,
    GainSchedule,
    LawState,
    LearningLaw,
    PassRecord,
    Railc,
)
from railc_hil.control.trajectory import Reference, sinusoid
from railc_hil.data.signals import PassSignals
from railc_hil.model import DeicingArm, Disturbance, Sinusoid, ViscousCoulombFriction
from railc_hil.runtime.loop import SteppedClock, run_pass
from railc_hil.runtime.safety import ActuatorLimits, SafetyLimits, Supervisor
from sim_backend.plant import CROSSING_BISECTIONS, MAX_CROSSINGS, Plant, PlantEmulator

TS = 1e-3
ARM = DeicingArm()
B_VISC = np.array([20.0, 4.0, 4.0])
C_COUL = np.array([0.8, 2.0, 2.0])
K = (30.0, 30.0, 30.0)
NO_LIMIT = (1e6, 1e6, 1e6)
TOL = 1e-9


@pytest.fixture(scope="module")
def ref() -> Reference:
    return sinusoid(TS, 0.5, [1, 1, 1], [2, 2, 2], [0, math.pi / 2, 0], [0, 0, 0])


# ------------------------------------------------------------------------------ the independent model
@dataclass
class SimPass:
    e: np.ndarray
    edot: np.ndarray
    command: np.ndarray
    applied: np.ndarray


def simulate_pass(
    ref: Reference,
    kp: np.ndarray,
    kd: np.ndarray,
    h_ff: np.ndarray,
    u_max: np.ndarray,
    f1: Callable[[float], np.ndarray] | None,
) -> SimPass:
    """One pass from (q_d(0), qdot_d(0)): u = Kp e + Kd edot + H, clipped, held over the sample,
    plant D qdd + C qd + G = u - f(qd) - f1(t) integrated by one classical RK4 step whose Coulomb
    signs are those the joints move in (docs/model.md): a velocity sign change inside the step is
    located by 30 bisections and the rest of the step runs with the new direction; a joint at rest
    that accelerates neither way sticks (sign 0): held at zero velocity, the free joints' rows of
    D solved with its acceleration zero (the emulator finds the holding force another way)."""
    qd, vd = np.asarray(ref.q), np.asarray(ref.qdot)
    n_samples = qd.shape[0]
    x = np.concatenate([qd[0], vd[0]])

    def rhs(x: np.ndarray, u: np.ndarray, t: float, signs: np.ndarray) -> np.ndarray:
        q, v = x[:3], x[3:]
        force = u - (B_VISC * v + C_COUL * signs)
        if f1 is not None:
            force = force - f1(t)
        rest = force - ARM.coriolis(q, v) @ v - ARM.gravity(q)
        free = signs != 0
        qdd = np.zeros(3)
        qdd[free] = np.linalg.solve(ARM.inertia(q)[np.ix_(free, free)], rest[free])
        return np.concatenate([v, qdd])

    def rk4(x: np.ndarray, u: np.ndarray, t: float, h: float, signs: np.ndarray) -> np.ndarray:
        k1 = rhs(x, u, t, signs)
        k2 = rhs(x + 0.5 * h * k1, u, t + 0.5 * h, signs)
        k3 = rhs(x + 0.5 * h * k2, u, t + 0.5 * h, signs)
        k4 = rhs(x + h * k3, u, t + h, signs)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def directions(x: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        signs = np.sign(x[3:])
        at_rest = np.flatnonzero(signs == 0)
        for _ in range(3):  # rounds until no decision changes: one that moves frees another
            before = signs.copy()
            for j in at_rest:
                for trial in (1.0, -1.0):
                    signs[j] = trial
                    if trial * rhs(x, u, t, signs)[3 + j] > 0:
                        break
                else:
                    signs[j] = 0.0  # it sticks
            if np.array_equal(signs, before):
                break
        return signs

    def step(x: np.ndarray, u: np.ndarray, t: float, h: float) -> np.ndarray:
        for _ in range(MAX_CROSSINGS):
            signs = directions(x, u, t)
            end = rk4(x, u, t, h, signs)
            if not np.any(end[3:] * signs < 0):
                return end
            lo, hi, before, after = 0.0, h, x, end
            for _ in range(CROSSING_BISECTIONS):
                mid = 0.5 * (lo + hi)
                y = rk4(x, u, t, mid, signs)
                if np.any(y[3:] * signs < 0):
                    hi, after = mid, y
                else:
                    lo, before = mid, y
            x = before.copy()
            x[3:][after[3:] * signs < 0] = 0.0
            t, h = t + lo, h - lo
        return rk4(x, u, t, h, directions(x, u, t))

    e = np.empty((n_samples, 3))
    edot, command, applied = np.empty_like(e), np.empty_like(e), np.empty_like(e)
    for k in range(n_samples):
        t = k * TS
        e[k] = qd[k] - x[:3]
        edot[k] = vd[k] - x[3:]
        command[k] = kp * e[k] + kd * edot[k] + h_ff[k]
        applied[k] = np.clip(command[k], -u_max, u_max)
        x = step(x, applied[k], t, TS)
    return SimPass(e, edot, command, applied)


def f1_eq28(t: float) -> np.ndarray:
    return np.array([5.0, 5.0, 5.0]) * math.sin(5.0 * t)


UpdateFn = Callable[[int, SimPass, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def independent_run(
    ref: Reference,
    update: UpdateFn,
    passes: int = 2,
    u_max: tuple[float, ...] = NO_LIMIT,
    disturbance_from: int | None = None,
) -> list[tuple[SimPass, np.ndarray, np.ndarray, np.ndarray]]:
    """Run passes with the test's own learning update: (i, pass, H, kp, kd) -> (H', kp', kd')."""
    kp, kd = np.array(K), np.array(K)
    h_ff = np.zeros((ref.n_samples, 3))
    out = []
    for i in range(passes):
        f1 = f1_eq28 if disturbance_from is not None and i >= disturbance_from else None
        p = simulate_pass(ref, kp, kd, h_ff, np.asarray(u_max), f1)
        h_ff, kp, kd = update(i, p, h_ff, kp, kd)
        out.append((p, h_ff.copy(), kp.copy(), kd.copy()))
    return out


# ------------------------------------------------------------------------------ the system under test
def unbounded_supervisor(limits: ActuatorLimits) -> Supervisor:
    """Trips only on non-finite values: these tests are about learning, not about limits."""
    inf = (float("inf"),) * 3
    return Supervisor(SafetyLimits(tuple(-x for x in inf), inf, inf, inf, 0), limits)


def real_run(
    ref: Reference,
    law: LearningLaw,
    passes: int = 2,
    u_max: tuple[float, ...] = NO_LIMIT,
    disturbance_from: int | None = None,
) -> list[tuple[PassSignals, np.ndarray, tuple[float, ...], tuple[float, ...]]]:
    dist = Disturbance((Sinusoid(start_iteration=disturbance_from),)) if disturbance_from is not None else None
    emu = PlantEmulator(Plant(DeicingArm(), ViscousCoulombFriction(), dist), TS, substeps=1)
    limits = ActuatorLimits(u_max)
    out = []
    emu.open()
    emu.enable()
    try:
        for i in range(passes):
            assert emu.place(tuple(ref.q_rows[0]), tuple(ref.qdot_rows[0]))
            emu.cycle()  # the synchronisation point after a placement: no plant step
            emu.start_pass(i)
            clock = SteppedClock(TS)
            signals = run_pass(emu, law, ref, limits, unbounded_supervisor(limits), clock)
            assert clock.ticks == ref.n_samples
            law.end_pass(signals.record())
            assert law.iteration == i + 1
            out.append((signals, law.feedforward.copy(), law.kp, law.kd))
    finally:
        emu.close()
    return out


def assert_runs_agree(real: list, mine: list) -> None:
    for i, ((sig, h_real, kp_real, kd_real), (p, h_mine, kp_mine, kd_mine)) in enumerate(zip(real, mine)):
        np.testing.assert_allclose(sig.e, p.e, atol=TOL, rtol=0, err_msg=f"pass {i} e")
        np.testing.assert_allclose(sig.edot, p.edot, atol=TOL, rtol=0, err_msg=f"pass {i} edot")
        np.testing.assert_allclose(sig.command, p.command, atol=TOL, rtol=0, err_msg=f"pass {i} command")
        np.testing.assert_allclose(sig.applied, p.applied, atol=TOL, rtol=0, err_msg=f"pass {i} applied")
        np.testing.assert_allclose(h_real, h_mine, atol=TOL, rtol=0, err_msg=f"profile after pass {i}")
        np.testing.assert_allclose(kp_real, kp_mine, rtol=1e-15, err_msg=f"kp after pass {i}")
        np.testing.assert_allclose(kd_real, kd_mine, rtol=1e-15, err_msg=f"kd after pass {i}")
    assert len(real) == len(mine) == 2


def capped(factor: float, k: np.ndarray, cap: np.ndarray) -> np.ndarray:
    return np.minimum(factor * k, cap)


# ------------------------------------------------------------------------------ first two passes
def test_fixed_pd_matches_independent_simulation(ref: Reference) -> None:
    def update(i: int, p: SimPass, h: np.ndarray, kp: np.ndarray, kd: np.ndarray):
        return h, kp, kd  # no learning, no switching

    real = real_run(ref, FixedPd(ref.n_samples, K, K))
    mine = independent_run(ref, update)
    assert_runs_agree(real, mine)
    # deterministic plant, same start, no learning: the two passes are the same pass
    np.testing.assert_array_equal(real[0][0].e, real[1][0].e)
    assert np.abs(real[0][0].e).max() > 1e-3  # the experiment is not trivially error-free


def test_asl_pd_matches_independent_simulation(ref: Reference) -> None:
    schedule = GainSchedule("affine", beta=1.1, slope=0.1, kp_max=(40.0, 31.0, 40.0), kd_max=(40.0, 40.0, 32.0))
    cap_p, cap_d = np.array([40.0, 31.0, 40.0]), np.array([40.0, 40.0, 32.0])

    def update(i: int, p: SimPass, h: np.ndarray, kp: np.ndarray, kd: np.ndarray):
        beta = 1.1 + 0.1 * i
        return p.applied.copy(), capped(beta, kp, cap_p), capped(beta, kd, cap_d)

    real = real_run(ref, AslPd(ref.n_samples, K, K, schedule))
    mine = independent_run(ref, update)
    assert_runs_agree(real, mine)
    assert real[0][2] == pytest.approx((33.0, 31.0, 33.0))  # 1.1 * 30, capped on joint 2


def test_railc_matches_independent_simulation(ref: Reference) -> None:
    alpha = 0.8
    schedule = GainSchedule("geometric", beta=1.05, ratio=1.1)

    def update(i: int, p: SimPass, h: np.ndarray, kp: np.ndarray, kd: np.ndarray):
        tau_e = kp * p.e + kd * p.edot  # with the gains of the pass just run
        beta = 1.05 * 1.1**i
        return h + alpha * tau_e, beta * kp, beta * kd

    real = real_run(ref, Railc(ref.n_samples, K, K, schedule, alpha))
    mine = independent_run(ref, update)
    assert_runs_agree(real, mine)
    # learning changed the second pass
    assert np.abs(real[1][0].e - real[0][0].e).max() > 1e-4


def test_railc_with_disturbance_from_second_pass(ref: Reference) -> None:
    """f1 switched on by start_pass(1): pass 0 must not feel it, pass 1 must, and both must
    match the test's own plant with f1 = 5 sin(5t) subtracted inside every RK4 stage."""
    alpha = 0.8

    def update(i: int, p: SimPass, h: np.ndarray, kp: np.ndarray, kd: np.ndarray):
        return h + alpha * (kp * p.e + kd * p.edot), kp, kd

    real = real_run(ref, Railc(ref.n_samples, K, K, GainSchedule(), alpha), disturbance_from=1)
    mine = independent_run(ref, update, disturbance_from=1)
    assert_runs_agree(real, mine)
    undisturbed = independent_run(ref, update, disturbance_from=None)
    np.testing.assert_allclose(real[0][0].e, undisturbed[0][0].e, atol=TOL, rtol=0)
    assert np.abs(real[1][0].e - undisturbed[1][0].e).max() > 1e-3


@pytest.mark.parametrize("kind", ["P", "PD"])
def test_arimoto_matches_independent_simulation(ref: Reference, kind: str) -> None:
    gamma_p = np.array([40.0, 20.0, 30.0])
    gamma_d = np.array([5.0, 3.0, 4.0]) if kind == "PD" else np.zeros(3)

    def update(i: int, p: SimPass, h: np.ndarray, kp: np.ndarray, kd: np.ndarray):
        return h + gamma_p * p.e + gamma_d * p.edot, kp, kd  # feedback gains stay fixed

    law = ArimotoIlc(ref.n_samples, K, K, tuple(gamma_p), tuple(gamma_d))
    real = real_run(ref, law)
    mine = independent_run(ref, update)
    assert_runs_agree(real, mine)


def test_asl_pd_with_saturation_matches_independent_simulation(ref: Reference) -> None:
    """With tight limits the law must learn the clamped torque, as the test's plant does."""
    u_max = (8.0, 8.0, 20.0)
    schedule = GainSchedule()

    def update(i: int, p: SimPass, h: np.ndarray, kp: np.ndarray, kd: np.ndarray):
        return p.applied.copy(), kp, kd

    real = real_run(ref, AslPd(ref.n_samples, K, K, schedule), u_max=u_max)
    mine = independent_run(ref, update, u_max=u_max)
    assert_runs_agree(real, mine)
    for sig, profile, _, _ in real:
        mine_counts = [int(np.sum(np.abs(sig.command[:, j]) > u_max[j])) for j in range(3)]
        assert sig.saturated == tuple(mine_counts)
        assert sum(sig.saturated) > 0
        np.testing.assert_array_equal(profile, sig.applied)  # learned = what the actuator gave
        assert np.abs(profile - sig.command).max() > 1.0  # which is not what the law asked for
        assert np.all(np.abs(sig.applied) <= np.array(u_max))


# ------------------------------------------------------------------------------ law relations
def test_asl_pd_equals_railc_alpha_one_without_saturation(ref: Reference) -> None:
    """H^{i+1} = tau^i = tau_e^i + H^i: ASL-PD is RAILC with alpha = 1 when u is never clamped."""
    schedule = GainSchedule("constant", beta=1.2)
    asl = real_run(ref, AslPd(ref.n_samples, K, K, schedule))
    railc = real_run(ref, Railc(ref.n_samples, K, K, schedule, 1.0))
    for (sa, ha, kpa, kda), (sr, hr, kpr, kdr) in zip(asl, railc):
        assert sa.saturated == sr.saturated == (0, 0, 0)
        np.testing.assert_allclose(ha, hr, atol=1e-12, rtol=0)
        np.testing.assert_allclose(sa.e, sr.e, atol=1e-12, rtol=0)
        assert kpa == kpr and kda == kdr


def test_asl_pd_differs_from_railc_alpha_one_with_saturation(ref: Reference) -> None:
    u_max = (8.0, 8.0, 20.0)
    asl = real_run(ref, AslPd(ref.n_samples, K, K, GainSchedule()), passes=1, u_max=u_max)
    railc = real_run(ref, Railc(ref.n_samples, K, K, GainSchedule(), 1.0), passes=1, u_max=u_max)
    sig = asl[0][0]
    np.testing.assert_array_equal(railc[0][1], sig.command)  # RAILC(1) learns the unclamped u
    np.testing.assert_array_equal(asl[0][1], sig.applied)
    assert np.abs(asl[0][1] - railc[0][1]).max() > 1.0


# ------------------------------------------------------------------------------ hand-computed end_pass
def synthetic_record() -> PassRecord:
    """Two samples, two axes, numbers small enough to do by hand."""
    return PassRecord(
        e=np.array([[1.0, -2.0], [0.5, 0.0]]),
        edot=np.array([[0.0, 1.0], [-1.0, 2.0]]),
        command=np.array([[7.0, -8.0], [9.0, 10.0]]),
        applied=np.array([[5.0, -5.0], [5.0, 5.0]]),
    )


def test_fixed_pd_end_pass_by_hand() -> None:
    law = FixedPd(2, (2.0, 3.0), (1.0, 4.0))
    law.end_pass(synthetic_record())
    assert law.iteration == 1
    assert (law.kp, law.kd) == ((2.0, 3.0), (1.0, 4.0))
    np.testing.assert_array_equal(law.feedforward, np.zeros((2, 2)))


def test_asl_pd_end_pass_by_hand() -> None:
    law = AslPd(2, (2.0, 3.0), (1.0, 4.0), GainSchedule("constant", beta=2.0, kp_max=(10.0, 5.0)))
    law.end_pass(synthetic_record())
    np.testing.assert_array_equal(law.feedforward, [[5.0, -5.0], [5.0, 5.0]])  # applied, not command
    assert law.kp == (4.0, 5.0)  # 2*2 ; 2*3 = 6 capped at 5
    assert law.kd == (2.0, 8.0)  # no kd cap
    # the new profile is fed forward: with e = edot = 0, tick returns H(k)
    assert law.tick(1, [0.0, 0.0], [0.0, 0.0]) == [5.0, 5.0]


def test_railc_end_pass_by_hand_uses_the_gains_of_the_pass_just_run() -> None:
    law = Railc(2, (2.0, 3.0), (1.0, 4.0), GainSchedule("constant", beta=10.0), alpha=0.5)
    law.end_pass(synthetic_record())
    # tau_e = kp e + kd edot = [[2*1 + 0, 3*(-2) + 4*1], [2*0.5 - 1, 0 + 4*2]] = [[2, -2], [0, 8]]
    np.testing.assert_allclose(law.feedforward, [[1.0, -1.0], [0.0, 4.0]], rtol=1e-15)
    assert (law.kp, law.kd) == ((20.0, 30.0), (10.0, 40.0))
    law.end_pass(synthetic_record())
    # now with the switched gains: tau_e = [[20, -20], [0, 80]], H = H + 0.5 tau_e
    np.testing.assert_allclose(law.feedforward, [[11.0, -11.0], [0.0, 44.0]], rtol=1e-15)
    assert law.iteration == 2


def test_arimoto_end_pass_by_hand() -> None:
    law = ArimotoIlc(2, (2.0, 3.0), (1.0, 4.0), gamma_p=(10.0, 1.0), gamma_d=(0.0, 0.5))
    law.end_pass(synthetic_record())
    # H = gp e + gd edot = [[10, -2 + 0.5], [5, 0 + 1]]
    np.testing.assert_allclose(law.feedforward, [[10.0, -1.5], [5.0, 1.0]], rtol=1e-15)
    assert (law.kp, law.kd) == ((2.0, 3.0), (1.0, 4.0))  # feedback gains never switch
    law.end_pass(synthetic_record())
    np.testing.assert_allclose(law.feedforward, [[20.0, -3.0], [10.0, 2.0]], rtol=1e-15)


def test_tick_is_pd_plus_feedforward() -> None:
    law = Railc(2, (2.0, 3.0), (1.0, 4.0), GainSchedule(), alpha=1.0)
    law.load_state(LawState(3, (2.0, 3.0), (1.0, 4.0), np.array([[0.5, -0.5], [1.0, 2.0]])))
    assert law.tick(0, [1.0, 2.0], [3.0, -1.0]) == pytest.approx([2 + 3 + 0.5, 6 - 4 - 0.5])
    assert law.tick(1, [0.0, 0.0], [0.0, 0.0]) == pytest.approx([1.0, 2.0])
    assert law.state.iteration == 3


def test_law_construction_errors() -> None:
    with pytest.raises(ValueError, match="alpha"):
        Railc(2, (1.0,), (1.0,), GainSchedule(), alpha=0.0)
    with pytest.raises(ValueError, match="one gain per axis"):
        FixedPd(2, (1.0, 2.0), (1.0,))
    law = FixedPd(2, (1.0, 2.0), (1.0, 2.0))
    with pytest.raises(ValueError, match="profile shape"):
        law.load_state(LawState(0, (1.0, 2.0), (1.0, 2.0), np.zeros((2, 3))))


def test_state_round_trip() -> None:
    """A resumed law continues exactly where the stored one stopped."""
    a = Railc(2, (2.0, 3.0), (1.0, 4.0), GainSchedule("affine", beta=1.0, slope=0.5), alpha=0.5)
    a.end_pass(synthetic_record())
    b = Railc(2, (9.0, 9.0), (9.0, 9.0), GainSchedule("affine", beta=1.0, slope=0.5), alpha=0.5)
    b.load_state(a.state)
    a.end_pass(synthetic_record())
    b.end_pass(synthetic_record())
    np.testing.assert_array_equal(a.feedforward, b.feedforward)
    assert (a.iteration, a.kp, a.kd) == (b.iteration, b.kp, b.kd)
