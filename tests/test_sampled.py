"""The controller's sampled model (railc_hil/model/sampled.py): the same step as the emulator,
inverse dynamics that the forward model undoes, operating points the model stays on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from railc_hil.control import trajectory
from railc_hil.model import ArmParameters, DeicingArm, ViscousCoulombFriction
from railc_hil.model.sampled import SampledArm, ServoArm
from sim_backend.plant import Plant

ARM = DeicingArm()
FRICTION = ViscousCoulombFriction()


def rest_start(ts: float) -> trajectory.Reference:
    """q_d = cos 2t on every joint: the velocity-mode configs' reference (starts at rest)."""
    return trajectory.sinusoid(ts, 2 * math.pi, [1.0] * 3, [2.0] * 3, [math.pi / 2] * 3, [0.0] * 3)


def test_batched_accelerations_equal_the_scalar_path() -> None:
    rng = np.random.default_rng(0)
    arm = DeicingArm(ArmParameters(m1=2.0, m2=3.1, m3=1.7, l1=0.2, l2=0.45))
    q, v, f = rng.normal(size=(50, 3)) * 2, rng.normal(size=(50, 3)) * 3, rng.normal(size=(50, 3)) * 20
    expected = [arm.acceleration(tuple(a), tuple(b), tuple(c)) for a, b, c in zip(q, v, f)]
    np.testing.assert_allclose(arm.accelerations(q, v, f), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("substeps", [1, 3])
def test_step_is_the_emulators_step(substeps: int) -> None:
    """Where no joint's velocity is zero or changes sign within the sample, the model's sample
    is the plant's (same RK4, same friction), batched. At a reversal they differ on purpose: the
    emulator locates the crossing inside its RK4 step (docs/model.md), the model keeps the exact
    sign at the stages (its reversals are the Coulomb correction's business)."""
    rng = np.random.default_rng(1)
    x, tau = rng.normal(size=(40, 6)), rng.normal(size=(40, 3)) * 10
    model = SampledArm(ARM, FRICTION, 1e-3, substeps)
    got = model.step(x, tau)
    plant = Plant(ARM, FRICTION, None)
    compared = 0
    for row, u, out in zip(x, tau, got):
        plant.set_state(row[:3], row[3:])
        plant.step(tuple(u), 1e-3, substeps)
        if np.all(np.sign(row[3:]) * np.sign(plant.qdot) > 0):
            np.testing.assert_allclose(out, [*plant.q, *plant.qdot], rtol=0, atol=1e-13)
            compared += 1
    assert compared >= 30, compared  # most random states do not reverse within 1 ms


def test_extra_force_acts_as_friction_does() -> None:
    rng = np.random.default_rng(2)
    x, tau, force = rng.normal(size=(5, 6)), rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    model = SampledArm(ARM, FRICTION, 1e-3)
    np.testing.assert_array_equal(model.step(x, tau, force), model.step(x, tau - force))


def test_inverse_dynamics_is_undone_by_the_forward_model() -> None:
    ref = rest_start(1e-3)
    model = SampledArm(ARM, FRICTION, 1e-3)
    tau = model.inverse_dynamics(ref.q, ref.qdot, ref.qddot)
    net = (tau - model.friction_force(ref.qdot))[1:]  # sample 0: the next test
    np.testing.assert_allclose(ARM.accelerations(ref.q[1:], ref.qdot[1:], net), ref.qddot[1:], atol=1e-10)
    assert np.max(np.abs(tau[:, 2] - ARM.params.m3 * ARM.params.g)) > 1  # more than gravity: it moves


def test_a_joint_leaving_rest_must_overcome_the_friction_that_opposes_its_acceleration() -> None:
    """q_d = cos 2t starts at rest (qdot_d(0) = 2 cos(pi/2) = 1.2e-16, rounding) accelerating at
    -4: the torque to start is the rigid body's plus the Coulomb force against that direction, not
    the sign of a rounding error (which would have the stuck joint pushed the wrong way by 2c)."""
    ref = rest_start(1e-3)
    assert 0 < ref.qdot[0][0] < 1e-15 and ref.qddot[0][0] < 0
    model = SampledArm(ARM, FRICTION, 1e-3)
    tau = model.inverse_dynamics(ref.q[:1], ref.qdot[:1], ref.qddot[:1])[0]
    rigid = ARM.inertia(ref.q[0]) @ ref.qddot[0] + ARM.coriolis(ref.q[0], ref.qdot[0]) @ ref.qdot[0] \
        + ARM.gravity(ref.q[0])
    np.testing.assert_allclose(tau - rigid, -np.asarray(FRICTION.coulomb), atol=1e-12)
    resting = model.inverse_dynamics(ref.q[:1], np.zeros((1, 3)), np.zeros((1, 3)))[0]
    np.testing.assert_allclose(resting, ARM.gravity(ref.q[0]), atol=1e-12)  # at rest, staying: gravity only


def test_held_torque_keeps_the_model_on_the_reference_better_than_the_start_value() -> None:
    """Holding the mean of the inverse dynamics at both ends of a sample takes the ZOH's
    half-sample lag out: one sample from the reference misses its velocity 3x less (rms, 2.2e-5
    against 7.3e-5; the rest is the Coulomb step inside the sample at each reversal)."""
    ref = rest_start(1e-3)
    model = SampledArm(ARM, FRICTION, 1e-3)
    x = np.hstack([ref.q, ref.qdot])

    def miss(tau: np.ndarray) -> float:
        return float(np.sqrt(np.mean((model.step(x[:-1], tau[:-1])[:, 3:] - ref.qdot[1:]) ** 2)))

    held = miss(model.held_torque(ref.q, ref.qdot, ref.qddot))
    assert held < 3e-5 and held < miss(model.inverse_dynamics(ref.q, ref.qdot, ref.qddot)) / 3


@pytest.mark.parametrize("ts", [1e-3, 1e-2])
def test_servo_operating_point_holds_the_arm_on_the_reference(ts: float) -> None:
    """The velocity-mode model under its operating-point command, no outer feedback, ends a
    whole pass within 1e-3 of the reference: the held commands are the ones the drives need."""
    ref = rest_start(ts)
    servo = ServoArm(SampledArm(ARM, FRICTION, ts), bandwidth=100.0, damping=0.7, period=1e-3)
    x, w = servo.operating_point(ref.q, ref.qdot, ref.qddot)
    np.testing.assert_allclose(x[0, 6:] - ref.q[0], ARM.gravity(ref.q[0]) / servo.kp)  # drive holding gravity
    state = x[:1]
    worst = 0.0
    for k in range(ref.n_samples - 1):
        state = servo.step(state, w[k : k + 1])
        worst = max(worst, float(np.max(np.abs(state[0, :3] - ref.q[k + 1]))))
    assert worst < 1e-3
    np.testing.assert_allclose(servo.feedforward(ref.q, ref.qdot, ref.qddot), w - ref.qdot)


def test_servo_refuses_a_drive_period_that_does_not_divide_the_sample() -> None:
    with pytest.raises(ValueError, match="divides the sample time"):
        ServoArm(SampledArm(ARM, FRICTION, 1e-3), 100.0, 0.7, 3e-4)


def test_the_models_coulomb_sign_is_zero_at_rest() -> None:
    v = np.array([[-1.0, -1e-9, 0.0]])
    force = SampledArm(ARM, ViscousCoulombFriction(viscous=(0.0, 0.0, 0.0), coulomb=(2.0, 2.0, 2.0)), 1e-3)
    assert force.friction_force(v).tolist() == [[-2.0, -2.0, 0.0]]


def test_identity_names_what_the_step_depends_on() -> None:
    a, b = SampledArm(ARM, FRICTION, 1e-3), SampledArm(ARM, ViscousCoulombFriction(coulomb=(0.8, 2.0, 2.5)), 1e-3)
    assert a.identity() != b.identity() and a.identity() == SampledArm(DeicingArm(), FRICTION, 1e-3).identity()
    assert ServoArm(a, 100.0, 0.7, 1e-3).identity()["loop"] == "velocity"
