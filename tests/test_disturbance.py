"""Friction (eq. 29) and the external disturbance (eq. 28): hand values, because these enter
every RK4 stage and a sign or index slip would only show up as "learning works a bit worse"."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from railc_hil.model import DeicingArm, Disturbance, Sinusoid, Step, ViscousCoulombFriction
from railc_hil.model.sampled import SampledArm
from sim_backend.plant import Plant, PlantEmulator


# ------------------------------------------------------------------------------ friction
def test_friction_defaults_are_eq_29() -> None:
    f = ViscousCoulombFriction()
    assert tuple(f.viscous) == (20.0, 4.0, 4.0)
    assert tuple(f.coulomb) == (0.8, 2.0, 2.0)


def model_friction(f: ViscousCoulombFriction, qdot: tuple[float, ...]) -> tuple[float, ...]:
    """eq. (29) as the controller's model evaluates it (its sampled step's friction)."""
    return tuple(SampledArm(DeicingArm(), f, 1e-3).friction_force(np.asarray([qdot], float))[0])


def test_friction_force_hand_values() -> None:
    # b v + c sgn(v): 20*1 + 0.8 ; 4*(-2) - 2 ; 4*0.5 + 2
    assert model_friction(ViscousCoulombFriction(), (1.0, -2.0, 0.5)) == pytest.approx((20.8, -10.0, 4.0))
    # 1*2 + 0.5 ; 2*(-1) - 0.25 ; 0
    f = ViscousCoulombFriction((1.0, 2.0, 3.0), (0.5, 0.25, 0.125))
    assert model_friction(f, (2.0, -1.0, 0.0)) == pytest.approx((2.5, -2.25, 0.0))


def test_friction_sgn_of_zero_is_zero_in_the_model() -> None:
    """The model's step gives a joint at rest no Coulomb force, for +0.0 and -0.0 alike (the
    emulator holds it instead: tests/test_plant_friction.py)."""
    assert model_friction(ViscousCoulombFriction(), (0.0, -0.0, 0.0)) == (0.0, 0.0, 0.0)


def test_friction_tiny_velocity_gets_full_coulomb() -> None:
    """The exact sign function: no smoothing band, so 1e-12 rad/s already gives the full c."""
    forces = model_friction(ViscousCoulombFriction(), (1e-12, -1e-12, 1e-12))
    assert forces == pytest.approx((0.8, -2.0, 2.0), abs=1e-10)


def test_friction_rejects_bad_coefficients() -> None:
    with pytest.raises(ValueError, match="one coefficient per joint"):
        ViscousCoulombFriction((1.0, 2.0), (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match=">= 0"):
        ViscousCoulombFriction((1.0, -2.0, 3.0), (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match=">= 0"):
        ViscousCoulombFriction((1.0, 2.0, 3.0), (1.0, 2.0, -0.1))


# ------------------------------------------------------------------------------ disturbance
def paper(**kw) -> Disturbance:
    return Disturbance((Sinusoid(**kw),))


def test_disturbance_defaults_are_eq_28() -> None:
    (term,) = Disturbance().terms
    assert isinstance(term, Sinusoid)
    assert term.amplitude == term.omega == (5.0, 5.0, 5.0)
    assert term.phase == (0.0, 0.0, 0.0)
    assert (term.start_iteration, term.stop_iteration) == (5, None)


def test_disturbance_active_from_start_iteration_on() -> None:
    d = paper(start_iteration=5)
    assert [d.active(i) for i in range(8)] == [False] * 5 + [True] * 3
    assert paper(start_iteration=0).active(0)


def test_a_term_switches_off_at_its_stop_iteration() -> None:
    d = Disturbance((Sinusoid(start_iteration=2, stop_iteration=4), Step(start_iteration=3, amplitude=(1.0, 0.0, 0.0))))
    acting = [d.in_pass(i) for i in range(6)]
    assert [a is not None and len(a.terms) for a in acting] == [False, False, 1, 2, 1, 1]
    assert acting[2].terms == d.terms[:1] and acting[4].terms == d.terms[1:]
    assert acting[3] is d  # every term acting: the disturbance itself (the compiled plant keeps it loaded)


def test_disturbance_force_hand_values() -> None:
    d = paper(amplitude=(5.0, -2.0, 1.0))
    assert d.force(0.0) == (0.0, -0.0, 0.0)
    assert d.force(math.pi / 10) == pytest.approx((5.0, -2.0, 1.0))  # sin(pi/2) = 1
    assert d.force(math.pi / 30) == pytest.approx((2.5, -1.0, 0.5))  # sin(pi/6) = 1/2
    assert d.force(3 * math.pi / 10) == pytest.approx((-5.0, 2.0, -1.0))  # sin(3pi/2) = -1


def test_per_joint_omega_phase_and_a_step_hand_values() -> None:
    d = Disturbance((
        Sinusoid(amplitude=(2.0, 1.0, 0.0), omega=(1.0, 2.0, 3.0), phase=(math.pi / 2, 0.0, 0.0)),
        Step(amplitude=(0.5, -3.0, 4.0), time=1.0),
    ))
    # before the step: 2 cos t, sin 2t, 0
    assert d.force(math.pi / 4) == pytest.approx((2 * math.cos(math.pi / 4), 1.0, 0.0))
    # from the step's time on (t = 1.0 itself included) it adds its amplitude
    assert d.force(1.0) == pytest.approx((2 * math.cos(1.0) + 0.5, math.sin(2.0) - 3.0, 4.0))
    assert d.force(0.999) == pytest.approx((2 * math.cos(0.999), math.sin(1.998), 0.0))


def test_disturbance_subtract_hand_values() -> None:
    d = paper(amplitude=(5.0, -2.0, 1.0))
    late, start = d.subtract([1.0, 1.0, 1.0], (math.pi / 10, 0.0))
    assert late == pytest.approx([-4.0, 3.0, 0.0])
    assert start == pytest.approx([1.0, 1.0, 1.0])


amplitudes = st.tuples(*(st.floats(-50.0, 50.0),) * 3)
sinusoids = st.builds(Sinusoid, amplitude=amplitudes, omega=st.tuples(*(st.floats(0.0, 30.0),) * 3),
                      phase=st.tuples(*(st.floats(-7.0, 7.0),) * 3))
steps = st.builds(Step, amplitude=amplitudes, time=st.floats(0.0, 7.0))


@settings(max_examples=200, deadline=None)
@given(terms=st.lists(st.one_of(sinusoids, steps), min_size=1, max_size=8), t=st.floats(0.0, 7.0),
       u=amplitudes)
def test_the_sum_is_the_hand_evaluation_of_its_terms(terms, t, u) -> None:
    by_hand = np.zeros(3)
    for term in terms:
        if isinstance(term, Sinusoid):
            by_hand += np.asarray(term.amplitude) * np.sin(np.asarray(term.omega) * t + np.asarray(term.phase))
        elif t >= term.time:
            by_hand += term.amplitude
    d = Disturbance(tuple(terms))
    np.testing.assert_allclose(d.force(t), by_hand, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(d.subtract(u, (t,))[0], np.asarray(u) - by_hand, rtol=1e-9, atol=1e-9)


def test_a_disturbance_has_one_to_eight_terms_of_one_size() -> None:
    with pytest.raises(ValueError, match="1 to 8 terms"):
        Disturbance(())
    with pytest.raises(ValueError, match="1 to 8 terms"):
        Disturbance((Step(),) * 9)
    with pytest.raises(ValueError, match="as many joints"):
        Disturbance((Step(), Step(amplitude=(1.0, 2.0))))


def test_shifted_advances_each_sinusoid_by_its_own_phase() -> None:
    d = Disturbance((Sinusoid(phase=(0.0, 1.0, 2.0)), Step(time=1.0), Sinusoid(phase=(0.5, 0.5, 0.5))))
    shifted = d.shifted([0.25, 1.0])
    assert shifted.terms[0].phase == (0.25, 1.25, 2.25)
    assert shifted.terms[1] is d.terms[1]
    assert shifted.terms[2].phase == (1.5, 1.5, 1.5)
    with pytest.raises(ValueError, match="2 sinusoids, 1 phases"):
        d.shifted([0.0])


def test_emulator_switches_disturbance_by_pass_index() -> None:
    """start_pass(i) is how the emulator learns the pass index; before start_iteration the
    plant must not feel f1, from it on it must, and a term with a stop_iteration goes off there."""
    first, second = Sinusoid(start_iteration=3), Step(amplitude=(1.0, 1.0, 1.0), start_iteration=4, stop_iteration=6)
    plant = Plant(DeicingArm(), None, Disturbance((first, second)))
    emu = PlantEmulator(plant, 1e-3)
    for i, terms in [(0, None), (2, None), (3, (first,)), (4, (first, second)), (6, (first,)), (1, None)]:
        emu.start_pass(i)
        assert (plant.acting.terms if plant.acting is not None else None) == terms
    emu_none = PlantEmulator(Plant(DeicingArm(), None, None), 1e-3)
    emu_none.start_pass(10)
    assert emu_none.plant.acting is None


def test_disturbance_acts_against_the_input_in_the_plant() -> None:
    """Over one short step from rest, an active f1 changes qdot by about -D^-1 f1(t) dt: so
    with tau = f1 held (at t where f1 is nearly constant) the disturbed plant matches the
    undisturbed plant with tau = 0; a step of the same force does the same."""
    t0 = math.pi / 2 / 1e-3  # sin(omega t0) = 1: f1 = amplitude
    q0, v0 = (0.1, 0.2, 0.3), (0.0, 0.0, 0.0)
    clean = Plant(DeicingArm(), None, None)
    clean.set_state(q0, v0, t0)
    clean.step((0.0, 0.0, 0.0), 1e-3, 1)
    for d in (paper(amplitude=(1.0, 2.0, 3.0), omega=(1e-3,) * 3, start_iteration=0),  # f1 ~ constant over 1 ms
              Disturbance((Step(amplitude=(1.0, 2.0, 3.0), time=1.0),))):
        disturbed = Plant(DeicingArm(), None, d)
        disturbed.act_in_pass(0)
        disturbed.set_state(q0, v0, t0)
        disturbed.step((1.0, 2.0, 3.0), 1e-3, 1)
        assert disturbed.qdot == pytest.approx(clean.qdot, abs=1e-9)
        assert disturbed.q == pytest.approx(clean.q, abs=1e-12)
