"""The controller's model of the arm, sampled: what one loop period does to a batch of states.

A model-based learning law (railc_hil/control/noilc.py) needs the loop as the controller sees
it, one sample at a time: the command is held for a sample (zero-order hold) and the arm moves
under it, with its friction. This module gives that step for a whole batch of states at once
(the linearisation along a pass evaluates it a hundred thousand times) and the inverse dynamics
along a reference (the feed-forward a perfect model would need). Two loops exist:

- ``SampledArm``: torque mode, the input is the joint torque / force.
- ``ServoArm``: velocity mode (the DMC2610), the input is a velocity command that a position-mode
  drive integrates into its position reference and tracks with PD on the joint.

It is the controller's model, built from the configured nominal arm and friction, never the
emulator's plant: a real robot has only its model.

For the linearisation the step can also run in a fixed ``FrictionRegime``: the Coulomb sign at
every RK4 stage taken from an operating point and held there, and joints that the operating
point has at rest inside their friction band held (zero velocity, no gain to their torque). A
sign is then never differentiated across zero: the exact sign's finite difference at a joint
at rest is c / step, which made every dwell of a rest-to-rest task a loop of spectral radius
in the thousands (docs/learning.md, "Joints at rest").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator


@dataclass(frozen=True)
class FrictionRegime:
    """How friction acts in one sample of each row of a batch, fixed for a linearisation.

    ``signs`` (stages, B, n): the Coulomb sign at each RK4 stage evaluation of the step (a
    stage's own velocity sign at the operating point; a joint leaving rest takes the way it
    moves by the sample's end). ``held`` (B, n): joints at rest that their friction holds over
    the whole sample: their velocity is zero, their acceleration is zero, and the torque on
    them only changes the force the friction holds them with."""

    signs: np.ndarray
    held: np.ndarray

    def repeat(self, times: int) -> FrictionRegime:
        """Each row ``times`` times in a row (the probes of one sample share its regime)."""
        return FrictionRegime(np.repeat(self.signs, times, axis=1), np.repeat(self.held, times, axis=0))

    def rows(self, start: int, stop: int) -> FrictionRegime:
        return FrictionRegime(self.signs[:, start:stop], self.held[start:stop])


def at_rest(v: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Velocities that are zero for the model's purposes: within a billionth of the joint's
    velocity scale (a reference's exact zeros, a sinusoid's 1e-16 at phase pi/2)."""
    return np.abs(v) <= 1e-9 * scale


def _describe_model(model: Manipulator) -> dict[str, Any]:
    """A JSON-able identity of the model, for cache keys: its class and parameters."""
    params = getattr(model, "params", None)
    if params is None or not dataclasses.is_dataclass(params):
        raise ValueError(f"sampled model: {type(model).__name__} has no parameter dataclass to name it by")
    return {"class": type(model).__name__, "params": dataclasses.asdict(params)}


class SampledArm:
    """The arm under a torque held for one sample, integrated by ``substeps`` RK4 steps.

    State x = (q, qdot), (B, 2n); input w = torque / force, (B, n)."""

    velocity_command = False  # the loop adds nothing to the law's output in torque mode

    def __init__(
        self,
        model: Manipulator,
        friction: ViscousCoulombFriction | None,
        sample_time: float,
        substeps: int = 1,
    ) -> None:
        if not (sample_time > 0 and substeps >= 1):
            raise ValueError("sampled model: need sample_time > 0 and substeps >= 1")
        self.model, self.friction = model, friction
        self.sample_time, self.substeps = sample_time, substeps
        self.n_axes = model.n
        self.n_state = 2 * model.n
        n = model.n
        self._viscous = np.asarray(friction.viscous if friction else [0.0] * n, float)
        self._coulomb = np.asarray(friction.coulomb if friction else [0.0] * n, float)

    # -- dynamics ----------------------------------------------------------------------------

    def friction_force(self, qdot: np.ndarray) -> np.ndarray:
        """Eq. (29) with sgn(0) = 0: the model does not hold a joint at rest as the emulator does
        (a held joint is the friction regime's, not the force's)."""
        return self._viscous * qdot + self._coulomb * np.sign(qdot)

    def _free_accelerations(self, q: np.ndarray, qdot: np.ndarray, force: np.ndarray) -> np.ndarray:
        batch = getattr(self.model, "accelerations", None)
        if batch is not None:
            return batch(q, qdot, force)
        return np.array([self.model.acceleration(a, b, c) for a, b, c in zip(q, qdot, force)], dtype=float)

    def holding(
        self, q: np.ndarray, qdot: np.ndarray, force: np.ndarray, held: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Accelerations with the ``held`` joints kept still, and the force that keeps them so.

        A held joint's friction takes whatever force keeps its acceleration zero. Acceleration
        is affine in force (qddot = D^-1 (force - C qdot - G)), so D^-1's columns are the
        changes a unit force makes, and the holding forces solve (D^-1)_SS lambda_S = -a_S on
        the held set S; the free joints then move under the held ones' reaction."""
        free = self._free_accelerations(q, qdot, force)
        holding = np.zeros_like(free)
        rows = np.flatnonzero(held.any(axis=1))
        if rows.size == 0:
            return free, holding
        q, qdot, force, mask, base = q[rows], qdot[rows], force[rows], held[rows], free[rows]
        n = self.n_axes
        columns = np.stack([self._free_accelerations(q, qdot, force + np.eye(n)[j]) - base for j in range(n)], axis=2)
        both = mask[:, :, None] & mask[:, None, :]
        system = np.where(both, columns, np.eye(n)[None])
        lam = np.linalg.solve(system, np.where(mask, -base, 0.0)[:, :, None])[:, :, 0]
        accel = base + np.einsum("bij,bj->bi", columns, lam)
        free[rows] = np.where(mask, 0.0, accel)
        holding[rows] = lam
        return free, holding

    def _rate(self, x: np.ndarray, net: np.ndarray, signs: np.ndarray | None, held: np.ndarray | None) -> np.ndarray:
        n = self.n_axes
        q, v = x[:, :n], x[:, n:]
        coulomb = self.friction_force(v) - self._viscous * v if signs is None else self._coulomb * signs
        friction = self._viscous * v + coulomb
        if held is None or not held.any():
            return np.hstack([v, self._free_accelerations(q, v, net - friction)])
        return np.hstack([v, self.holding(q, v, net - friction, held)[0]])

    def integrate(
        self, x: np.ndarray, tau: np.ndarray, dt: float, force: np.ndarray | None = None,
        signs: np.ndarray | None = None, held: np.ndarray | None = None, stage_velocities: list | None = None,
    ) -> np.ndarray:
        """(q, qdot) after dt under torque tau held, classical RK4 in ``substeps`` steps;
        ``force`` is an extra joint force held against the motion, as friction acts. ``signs``
        (one row of Coulomb signs per stage, consumed in order) replaces the sign of the
        velocity; ``held`` joints start and stay at zero velocity; ``stage_velocities``
        collects each stage's velocities (how a regime is taken from an operating point)."""
        net = tau if force is None else tau - force
        h = dt / self.substeps
        n = self.n_axes
        if held is not None and held.any():
            x = x.copy()
            x[:, n:][held] = 0.0
        stage_signs = iter(signs) if signs is not None else None

        def rate(state: np.ndarray) -> np.ndarray:
            if stage_velocities is not None:
                stage_velocities.append(state[:, n:])
            return self._rate(state, net, None if stage_signs is None else next(stage_signs), held)

        for _ in range(self.substeps):
            d1 = rate(x)
            d2 = rate(x + 0.5 * h * d1)
            d3 = rate(x + 0.5 * h * d2)
            d4 = rate(x + h * d3)
            x = x + (h / 6.0) * (d1 + 2.0 * (d2 + d3) + d4)
        return x

    @property
    def stages(self) -> int:
        """RK4 stage evaluations in one sample (the first axis of a regime's signs)."""
        return 4 * self.substeps

    def step(
        self, x: np.ndarray, w: np.ndarray, force: np.ndarray | None = None, regime: FrictionRegime | None = None
    ) -> np.ndarray:
        """The state one sample later under the held input w (the torque) and an extra joint
        force (a friction the model did not expect), batched; in a fixed friction ``regime``
        for a linearisation."""
        if regime is None:
            return self.integrate(np.asarray(x, float), np.asarray(w, float), self.sample_time, force)
        return self.integrate(np.asarray(x, float), np.asarray(w, float), self.sample_time, force, regime.signs,
                              regime.held)

    def regime(
        self, x: np.ndarray, w: np.ndarray, next_velocity: np.ndarray, still: np.ndarray | None = None
    ) -> FrictionRegime:
        """The friction regime of each sample of an operating point: state x_k (B, 2n) under
        the held input w_k, its velocity at the sample's end ``next_velocity`` (B, n). Held: the
        joints the model holds there (at rest inside their band), or, given ``still`` (B, n),
        the joints a measured pass showed still (its friction held them, wherever that was)."""
        n = self.n_axes
        v = x[:, n : 2 * n]
        held = self.held(x[:, :n], v, w, next_velocity)
        if still is not None:
            held &= still
        seen: list[np.ndarray] = []
        self.integrate(x, w, self.sample_time, held=held, stage_velocities=seen)
        return FrictionRegime(self.stage_signs(seen, next_velocity, held), held)

    def held(self, q: np.ndarray, v: np.ndarray, w: np.ndarray, next_velocity: np.ndarray) -> np.ndarray:
        """Joints at rest at both ends of the sample whose holding force is inside the Coulomb
        band |f| <= c (a joint without Coulomb friction is never held: nothing holds it)."""
        scale = np.maximum(np.max(np.abs(v), axis=0), np.max(np.abs(next_velocity), axis=0))
        still = at_rest(v, scale) & at_rest(next_velocity, scale) & (self._coulomb > 0)
        if not still.any():
            return still
        zero = np.where(still, 0.0, v)
        _, lam = self.holding(q, zero, w - self.friction_force(zero), still)
        return still & (np.abs(lam) <= self._coulomb)

    def stage_signs(self, seen: list[np.ndarray], next_velocity: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Each stage's own velocity sign; a stage at rest takes the way the joint moves by the
        sample's end (it leaves rest that way); held joints have none (their force is the hold)."""
        stages = np.stack(seen)
        scale = np.max(np.abs(stages), axis=(0, 1))
        signs = np.where(at_rest(stages, scale), np.sign(next_velocity)[None], np.sign(stages))
        return np.where(held[None], 0.0, signs)

    # -- along a reference -------------------------------------------------------------------

    def _rigid(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """D(q) qddot + C(q, qdot) qdot + G(q) + viscous friction, (N, n): all but the Coulomb term."""
        m = self.model
        rigid = [m.inertia(a) @ c + m.coriolis(a, b) @ b + m.gravity(a) for a, b, c in zip(q, qdot, qddot)]
        return np.asarray(rigid, float) + self._viscous * qdot

    def inverse_dynamics(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """H0 = D(q) qddot + C(q, qdot) qdot + G(q) + f(qdot), (N, n), with the exact sign of
        the modelled Coulomb friction, in the direction the joint moves: where the
        reference is at rest (|qdot| below a billionth of a sample's change of it; a sinusoid at
        phase pi/2 starts at 1e-16 rad/s) it is leaving rest the way it accelerates, and the
        friction it has to overcome to start opposes that (a joint at rest is held by it)."""
        rest = np.abs(qdot) <= 1e-9 * np.abs(qddot) * self.sample_time
        direction = np.sign(np.where(rest, qddot, qdot))
        return self._rigid(q, qdot, qddot) + self._coulomb * direction

    def held_torque(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """The torque to hold over sample k, [k Ts, (k+1) Ts): the mean of the rigid body's and
        the viscous torque at its two ends (the ZOH's half-sample lag taken out), plus the
        Coulomb force the joint meets during the sample: all of it where it moves one way
        throughout, also while it leaves or arrives at rest (half of it there would leave a
        joint that must start stuck in its band for a sample), none over a reversal, whose two
        halves cancel, nor where it rests (its friction holds it). The last sample extrapolates
        its own value."""
        rigid = self._rigid(q, qdot, qddot)
        rigid = 0.5 * (rigid + np.vstack([rigid[1:], rigid[-1:]]))
        scale = np.max(np.abs(qdot), axis=0)
        moving = ~at_rest(qdot, scale)
        here = np.where(moving, np.sign(qdot), 0.0)
        there = np.vstack([here[1:], here[-1:]])
        both = moving & np.vstack([moving[1:], moving[-1:]])
        return rigid + self._coulomb * np.where(both, 0.5 * (here + there), here + there)

    def operating_point(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State and held input that keep the model on the reference: x* (N, 2n), w* (N, n)."""
        return np.hstack([q, qdot]), self.held_torque(q, qdot, qddot)

    def velocities(self, x: np.ndarray) -> np.ndarray:
        """The joint velocities of states (B, 2n)."""
        return x[:, self.n_axes : 2 * self.n_axes]

    def feedforward(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """The model-based first profile H^0: the held torque of the inverse dynamics."""
        return self.held_torque(q, qdot, qddot)

    @property
    def coulomb(self) -> tuple[float, ...]:
        return tuple(self._coulomb.tolist())

    def identity(self) -> dict[str, Any]:
        """Everything the sampled step depends on, JSON-able (cache keys)."""
        return {
            "loop": "torque",
            "model": _describe_model(self.model),
            "viscous": self._viscous.tolist(),
            "coulomb": self._coulomb.tolist(),
            "sample_time": self.sample_time,
            "substeps": self.substeps,
        }


class ServoArm:
    """The arm behind position-mode drives that take a velocity command (the DMC2610's pulse
    trains into step/direction servos): per drive period h the drive's position reference
    advances by w h and it applies tau = kp (ref - q) + kd (w - qdot) to the arm.

    State x = (q, qdot, ref), (B, 3n); input w = the velocity command held over the sample.
    The drive's gains follow its tuning as natural frequency ``bandwidth`` (rad/s) and
    ``damping`` on each joint's own inertia at q = 0 (docs/dmc2610.md); encoder and pulse
    quantisation are left out of the model."""

    velocity_command = True  # the loop adds qdot_d to the law's output (railc_hil/loop.py)

    def __init__(self, arm: SampledArm, bandwidth: float, damping: float, period: float) -> None:
        ratio = arm.sample_time / period
        if not (bandwidth > 0 and damping >= 0 and period > 0) or abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError("servo model: need bandwidth > 0, damping >= 0 and a drive period that divides the "
                             f"sample time, got {bandwidth}, {damping}, {period} for Ts {arm.sample_time}")
        self.arm = arm
        self.bandwidth, self.damping, self.period = bandwidth, damping, period
        self.periods = int(round(ratio))
        self.sample_time = arm.sample_time
        self.n_axes = arm.n_axes
        self.n_state = 3 * arm.n_axes
        own = np.diag(arm.model.inertia(np.zeros(arm.n_axes)))
        self.kp, self.kd = bandwidth**2 * own, 2 * damping * bandwidth * own

    def step(
        self, x: np.ndarray, w: np.ndarray, force: np.ndarray | None = None, regime: FrictionRegime | None = None
    ) -> np.ndarray:
        if regime is None:
            return self._periods(x, w, force)
        return self._periods(x, w, force, regime.signs, regime.held)

    def _periods(
        self, x: np.ndarray, w: np.ndarray, force: np.ndarray | None, signs: np.ndarray | None = None,
        held: np.ndarray | None = None, stage_velocities: list | None = None,
    ) -> np.ndarray:
        """One sample: the drive periods, each advancing the reference and integrating the arm
        (its stages' signs and held joints as ``SampledArm.integrate`` takes them)."""
        n, h = self.n_axes, self.sample_time / self.periods
        x, w = np.asarray(x, float), np.asarray(w, float)
        qv, ref = x[:, : 2 * n], x[:, 2 * n :]
        stages = self.arm.stages
        for period in range(self.periods):
            ref = ref + w * h
            tau = self.kp * (ref - qv[:, :n]) + self.kd * (w - qv[:, n:])
            part = None if signs is None else signs[period * stages : (period + 1) * stages]
            qv = self.arm.integrate(qv, tau, h, force, part, held, stage_velocities)
        return np.hstack([qv, ref])

    @property
    def stages(self) -> int:
        return self.periods * self.arm.stages

    def regime(
        self, x: np.ndarray, w: np.ndarray, next_velocity: np.ndarray, still: np.ndarray | None = None
    ) -> FrictionRegime:
        """As the arm's (``SampledArm.regime``), over the drive periods of a sample; the model
        holds a joint when the drive's first-period torque is inside its band."""
        n = self.n_axes
        q, v, ref = x[:, :n], x[:, n : 2 * n], x[:, 2 * n :]
        tau = self.kp * (ref + w * self.sample_time / self.periods - q) + self.kd * (w - v)
        held = self.arm.held(q, v, tau, next_velocity)
        if still is not None:
            held &= still
        seen: list[np.ndarray] = []
        self._periods(x, w, None, held=held, stage_velocities=seen)
        return FrictionRegime(self.arm.stage_signs(seen, next_velocity, held), held)

    def velocities(self, x: np.ndarray) -> np.ndarray:
        return x[:, self.n_axes : 2 * self.n_axes]

    def operating_point(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The held command w*_k that makes the drives' mean torque over sample k the arm's held
        torque, the arm on the reference (q advancing at qdot_d(k) within the sample), and the
        drive reference it implies, starting from a drive holding the arm at rest at q(0)."""
        m = self.periods
        h = self.sample_time / m
        tau = self.arm.held_torque(q, qdot, qddot)
        kp, kd = self.kp, self.kd
        offset = self.arm.model.gravity(q[0]) / kp  # ref - q of a drive holding the arm still
        gain = kp * h * (m + 1) / 2 + kd
        ref = np.empty_like(q)
        w = np.empty_like(q)
        r = q[0] + offset
        for k in range(len(q)):
            ref[k] = r
            # mean over the m drive periods of kp (r + (j+1) w h - q - j qdot h) + kd (w - qdot) = tau
            w[k] = (tau[k] - kp * (r - q[k]) + kp * qdot[k] * h * (m - 1) / 2 + kd * qdot[k]) / gain
            r = r + w[k] * self.sample_time
        return np.hstack([q, qdot, ref]), w

    def feedforward(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """H^0 in velocity mode: the held command of the operating point less the qdot_d the loop adds."""
        return self.operating_point(q, qdot, qddot)[1] - qdot

    @property
    def coulomb(self) -> tuple[float, ...]:
        return self.arm.coulomb

    def identity(self) -> dict[str, Any]:
        return {**self.arm.identity(), "loop": "velocity", "bandwidth": self.bandwidth, "damping": self.damping,
                "period": self.period}
