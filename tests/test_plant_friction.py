"""The emulator's Coulomb friction at rest and across velocity reversals (sim_backend/plant.py).

A joint whose velocity passes through zero under a torque that keeps it moving is a smooth
event of the continuous plant: the state a step later depends continuously on when the
crossing happens. So a step from a velocity of +eps and one from -eps must end almost alike,
the difference of order eps, not the 2c-over-a-stage jump of an RK4 step that takes the
exact sign of friction at its stages.

A joint at rest whose torque the friction can hold (the force it takes, at most c_j) stays at
rest, exactly: that is the solution of eq. (29)'s discontinuous ODE (Filippov's), which an RK4
step with sgn(0) = 0 does not give (it chatters about zero). The holding force is checked here
against the constrained dynamics solved with numpy's inertia matrix, not the plant's method.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

import sim_backend.plant
from railc_hil.model import DeicingArm, ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator, Vector
from railc_hil.model.planar_arm import PlanarTwoLinkArm
from sim_backend.plant import Plant

ARMS = {"deicing": (DeicingArm(), ViscousCoulombFriction()),
        "planar": (PlanarTwoLinkArm(), ViscousCoulombFriction((4.0, 4.0), (2.0, 2.0)))}
BOUND = 1e-8  # on every q (rad, m) and qdot (rad/s, m/s) after one step; eps <= 1e-10


def acceleration_at_rest(arm: Manipulator, friction: ViscousCoulombFriction, q: Vector, qdot: list[float],
                         tau: Vector, j: int, sign: float) -> float:
    """Joint j's acceleration with qdot_j = 0 and its Coulomb force at +c_j (sign 1) or -c_j."""
    u = [x - b * w - c * (sign if i == j else math.copysign(1.0, w))
         for i, (x, b, c, w) in enumerate(zip(tau, friction.viscous, friction.coulomb, qdot))]
    return arm.acceleration(q, qdot, u)[j]


@settings(max_examples=200, deadline=None)
@given(
    name=st.sampled_from(sorted(ARMS)),
    data=st.data(),
    eps=st.floats(1e-14, 1e-10),
    dt=st.sampled_from([1e-3, 1e-2]),
)
def test_a_step_through_a_velocity_reversal_is_continuous_in_the_crossing_time(name: str, data: st.DataObject,
                                                                             eps: float, dt: float) -> None:
    arm, friction = ARMS[name]
    n = arm.n
    # |q_2| <= 1 rad keeps the de-icing arm's base inertia from vanishing (near cos q_2 = -l1/l2 the
    # viscous rate b_1/D_11 exceeds RK4's stability bound at 10 ms, a blow-up, not a crossing)
    q = data.draw(st.tuples(*(st.floats(-1.0, 1.0),) * n), label="q")
    moving = st.one_of(st.floats(0.05, 2.0), st.floats(-2.0, -0.05))
    qdot = list(data.draw(st.tuples(*(moving,) * n), label="qdot"))
    tau = data.draw(st.tuples(*(st.floats(-60.0, 60.0),) * n), label="tau")
    j = data.draw(st.integers(0, n - 1), label="joint")
    qdot[j] = 0.0
    forwards = acceleration_at_rest(arm, friction, q, qdot, tau, j, 1.0)
    backwards = acceleration_at_rest(arm, friction, q, qdot, tau, j, -1.0)
    # it moves through: the same direction with the Coulomb force opposing it, by a margin
    assume(forwards * backwards > 0.0 and min(abs(forwards), abs(backwards)) > 1.0)
    ends = []
    for v in (eps, -eps):
        plant = Plant(arm, friction, None)
        qdot[j] = v
        plant.set_state(q, qdot)
        plant.step(tau, dt, 1)
        ends.append((*plant.q, *plant.qdot))
    assert max(abs(a - b) for a, b in zip(*ends)) <= BOUND, ends


def holding_forces(arm: Manipulator, q: Vector, tau: Vector, held: list[int],
                   sliding: list[float] | None = None) -> dict[int, float]:
    """Friction forces on the ``held`` joints that keep them at rest at q under tau, the other
    joints free at zero velocity, each with its Coulomb force ``sliding`` (none if not given):
    the free rows solve for their accelerations, the held rows then give the forces."""
    q = np.asarray(q, float)
    d = arm.inertia(q)
    rest = np.asarray(tau, float) - arm.gravity(q) - (0.0 if sliding is None else np.asarray(sliding))
    free = [j for j in range(arm.n) if j not in held]
    qdd = np.zeros(arm.n)
    if free:
        qdd[free] = np.linalg.solve(d[np.ix_(free, free)], rest[free])
    return {j: float(-(rest[j] - d[j] @ qdd)) for j in held}


def at_rest_under(arm: Manipulator, q: Vector, tau: Vector, friction: ViscousCoulombFriction, dt: float,
                  steps: int) -> Plant:
    """The plant after ``steps`` steps of dt under tau from rest at q."""
    plant = Plant(arm, friction, None)
    plant.set_state(q, (0.0,) * arm.n)
    for _ in range(steps):
        plant.step(tau, dt, 1)
    return plant


@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(sorted(ARMS)), data=st.data(), dt=st.sampled_from([1e-3, 1e-2]))
def test_a_torque_the_friction_can_hold_leaves_the_arm_exactly_at_rest(name: str, data: st.DataObject,
                                                                       dt: float) -> None:
    arm, friction = ARMS[name]
    q = data.draw(st.tuples(*(st.floats(-1.0, 1.0),) * arm.n), label="q")
    within = data.draw(st.tuples(*(st.floats(-0.99, 0.99),) * arm.n), label="fraction of c")
    tau = tuple(g + w * c for g, w, c in zip(arm.gravity(np.asarray(q)), within, friction.coulomb))
    plant = at_rest_under(arm, q, tau, friction, dt, 20)
    assert plant.q == tuple(q) and plant.qdot == (0.0,) * arm.n


@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(sorted(ARMS)), data=st.data())
def test_joints_left_at_rest_are_those_their_coulomb_force_can_hold(name: str, data: st.DataObject) -> None:
    """From rest under any torque: every joint still at rest after a step is one its friction can
    hold, the others moving as they went, and every joint that moved is one it could not."""
    arm, friction = ARMS[name]
    q = data.draw(st.tuples(*(st.floats(-1.0, 1.0),) * arm.n), label="q")
    push = data.draw(st.tuples(*(st.floats(-3.0, 3.0),) * arm.n), label="torque beyond gravity, in c")
    tau = tuple(g + w * c for g, w, c in zip(arm.gravity(np.asarray(q)), push, friction.coulomb))
    plant = at_rest_under(arm, q, tau, friction, 1e-4, 1)
    held = [j for j in range(arm.n) if plant.qdot[j] == 0.0]
    assume(len(held) < arm.n)  # all held: test_a_torque_the_friction_can_hold_leaves_the_arm_exactly_at_rest
    event(f"{len(held)} of {arm.n} held")
    sliding = [c * math.copysign(1.0, v) if v != 0.0 else 0.0 for c, v in zip(friction.coulomb, plant.qdot)]
    # the free joints moved for 1e-4 s: their velocity terms are O(1e-4) against c's O(1)
    for j, force in holding_forces(arm, q, tau, held, sliding).items():
        assert abs(force) <= friction.coulomb[j] * (1 + 1e-3) + 1e-3, (j, force, plant.qdot)
    for j in range(arm.n):
        if j not in held:  # would holding it too take more than its Coulomb force?
            others = [0.0 if i == j else f for i, f in enumerate(sliding)]
            force = holding_forces(arm, q, tau, [*held, j], others)[j]
            assert abs(force) >= friction.coulomb[j] * (1 - 1e-3) - 1e-3, (j, force, plant.qdot)


def test_a_step_past_its_reversals_still_holds_a_joint_at_rest(monkeypatch: pytest.MonkeyPatch) -> None:
    """A step that has used up its MAX_CROSSINGS keeps the directions of the rest's start, held
    joints included (the exact-sign stages it fell back to before made a held joint chatter)."""
    monkeypatch.setattr(sim_backend.plant, "MAX_CROSSINGS", 0)
    arm, friction = ARMS["deicing"]
    q = (0.2, 0.4, 0.1)
    tau = tuple(g + 0.9 * c for g, c in zip(arm.gravity(np.asarray(q)), friction.coulomb))
    plant = at_rest_under(arm, q, tau, friction, 1e-3, 50)
    assert plant.q == q and plant.qdot == (0.0, 0.0, 0.0)


def test_a_joint_breaks_away_when_its_torque_leaves_the_band() -> None:
    """The elbow of the planar arm at rest under gravity plus a torque ramping through its
    Coulomb force: it starts to move in the step after the ramp passes c, not before."""
    arm, friction = ARMS["planar"]
    q = (0.3, -0.4)
    gravity = arm.gravity(np.asarray(q))
    c = friction.coulomb[1]
    plant = Plant(arm, friction, None)
    plant.set_state(q, (0.0, 0.0))
    dt, ramp = 1e-3, 0.0137  # N·m per step (off the grid of c, so no step sits on the boundary)
    hold_shoulder = holding_forces(arm, q, gravity, [0])[0]
    assert abs(hold_shoulder) < 1e-9  # gravity alone: nothing to hold
    for k in range(400):
        extra = k * ramp
        plant.step((gravity[0], gravity[1] + extra), dt, 1)
        moved = plant.qdot != (0.0, 0.0)
        if moved:
            break
    # the elbow needs its own c plus the shoulder's share: both held until one of them gives
    forces = holding_forces(arm, q, (gravity[0], gravity[1] + extra - ramp), [0, 1])
    assert all(abs(f) <= fc for f, fc in zip(forces.values(), friction.coulomb)), forces
    forces = holding_forces(arm, q, (gravity[0], gravity[1] + extra), [0, 1])
    assert any(abs(f) > fc for f, fc in zip(forces.values(), friction.coulomb)), forces
    assert moved and extra >= c - ramp
