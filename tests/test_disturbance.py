"""Friction (eq. 29) and the external disturbance (eq. 28): hand values, because these enter
every RK4 stage and a sign or index slip would only show up as "learning works a bit worse"."""

from __future__ import annotations

import math

import numpy as np
import pytest

from railc_hil.model import DeicingArm, SinusoidalDisturbance, ViscousCoulombFriction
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
def test_disturbance_defaults_are_eq_28() -> None:
    d = SinusoidalDisturbance()
    assert tuple(d.amplitude) == (5.0, 5.0, 5.0)
    assert d.omega == 5.0
    assert d.start_iteration == 5


def test_disturbance_active_from_start_iteration_on() -> None:
    d = SinusoidalDisturbance(start_iteration=5)
    assert [d.active(i) for i in range(8)] == [False] * 5 + [True] * 3
    assert SinusoidalDisturbance(start_iteration=0).active(0)


def test_disturbance_force_hand_values() -> None:
    d = SinusoidalDisturbance(amplitude=(5.0, -2.0, 1.0), omega=5.0)
    assert d.force(0.0) == (0.0, -0.0, 0.0)
    assert d.force(math.pi / 10) == pytest.approx((5.0, -2.0, 1.0))  # sin(pi/2) = 1
    assert d.force(math.pi / 30) == pytest.approx((2.5, -1.0, 0.5))  # sin(pi/6) = 1/2
    assert d.force(3 * math.pi / 10) == pytest.approx((-5.0, 2.0, -1.0))  # sin(3pi/2) = -1


def test_disturbance_subtract_hand_values() -> None:
    d = SinusoidalDisturbance(amplitude=(5.0, -2.0, 1.0), omega=5.0)
    late, start = d.subtract([1.0, 1.0, 1.0], (math.pi / 10, 0.0))
    assert late == pytest.approx([-4.0, 3.0, 0.0])
    assert start == pytest.approx([1.0, 1.0, 1.0])


def test_emulator_switches_disturbance_by_pass_index() -> None:
    """start_pass(i) is how the emulator learns the pass index; before start_iteration the
    plant must not feel f1, from it on it must."""
    plant = Plant(DeicingArm(), None, SinusoidalDisturbance(start_iteration=3))
    emu = PlantEmulator(plant, 1e-3)
    for i, on in [(0, False), (2, False), (3, True), (4, True), (1, False)]:
        emu.start_pass(i)
        assert plant.disturbance_on is on
    emu_none = PlantEmulator(Plant(DeicingArm(), None, None), 1e-3)
    emu_none.start_pass(10)
    assert emu_none.plant.disturbance_on is False


def test_disturbance_acts_against_the_input_in_the_plant() -> None:
    """Over one short step from rest, an active f1 changes qdot by about -D^-1 f1(t) dt: so
    with tau = f1 held (at t where f1 is nearly constant) the disturbed plant matches the
    undisturbed plant with tau = 0."""
    d = SinusoidalDisturbance(amplitude=(1.0, 2.0, 3.0), omega=1e-3)  # f1 ~ constant over 1 ms
    t0 = math.pi / 2 / 1e-3  # sin(omega t0) = 1: f1 = amplitude
    q0, v0 = (0.1, 0.2, 0.3), (0.0, 0.0, 0.0)
    disturbed = Plant(DeicingArm(), None, d)
    disturbed.disturbance_on = True
    disturbed.set_state(q0, v0, t0)
    disturbed.step((1.0, 2.0, 3.0), 1e-3, 1)
    clean = Plant(DeicingArm(), None, None)
    clean.set_state(q0, v0, t0)
    clean.step((0.0, 0.0, 0.0), 1e-3, 1)
    assert disturbed.qdot == pytest.approx(clean.qdot, abs=1e-9)
    assert disturbed.q == pytest.approx(clean.q, abs=1e-12)
