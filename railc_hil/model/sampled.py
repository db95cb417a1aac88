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
emulator's plant: a real robot has only its model. Friction's Coulomb term may be smoothed
(``sign_width``) for the linearisation, where the exact sign has no useful derivative.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator


def smooth_sign(v: np.ndarray, width: float) -> np.ndarray:
    """sgn(v) with sgn(0) = 0 for width 0 (eq. (29) for a moving joint; the model does not hold a
    joint at rest as the emulator does), else tanh(v / width): a sign that a finite difference
    can differentiate, with slope 1/width through zero."""
    return np.sign(v) if width == 0 else np.tanh(v / width)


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
        sign_width: float = 0.0,
    ) -> None:
        if not (sample_time > 0 and substeps >= 1 and sign_width >= 0):
            raise ValueError("sampled model: need sample_time > 0, substeps >= 1, sign_width >= 0")
        self.model, self.friction = model, friction
        self.sample_time, self.substeps, self.sign_width = sample_time, substeps, sign_width
        self.n_axes = model.n
        self.n_state = 2 * model.n
        n = model.n
        self._viscous = np.asarray(friction.viscous if friction else [0.0] * n, float)
        self._coulomb = np.asarray(friction.coulomb if friction else [0.0] * n, float)

    # -- dynamics ----------------------------------------------------------------------------

    def friction_force(self, qdot: np.ndarray, sign_width: float | None = None) -> np.ndarray:
        width = self.sign_width if sign_width is None else sign_width
        return self._viscous * qdot + self._coulomb * smooth_sign(qdot, width)

    def _accelerations(self, q: np.ndarray, qdot: np.ndarray, force: np.ndarray) -> np.ndarray:
        batch = getattr(self.model, "accelerations", None)
        if batch is not None:
            return batch(q, qdot, force)
        return np.array([self.model.acceleration(a, b, c) for a, b, c in zip(q, qdot, force)], dtype=float)

    def _rate(self, x: np.ndarray, net: np.ndarray) -> np.ndarray:
        n = self.n_axes
        q, v = x[:, :n], x[:, n:]
        return np.hstack([v, self._accelerations(q, v, net - self.friction_force(v))])

    def integrate(self, x: np.ndarray, tau: np.ndarray, dt: float, force: np.ndarray | None = None) -> np.ndarray:
        """(q, qdot) after dt under torque tau held, classical RK4 in ``substeps`` steps;
        ``force`` is an extra joint force held against the motion, as friction acts."""
        net = tau if force is None else tau - force
        h = dt / self.substeps
        for _ in range(self.substeps):
            d1 = self._rate(x, net)
            d2 = self._rate(x + 0.5 * h * d1, net)
            d3 = self._rate(x + 0.5 * h * d2, net)
            d4 = self._rate(x + h * d3, net)
            x = x + (h / 6.0) * (d1 + 2.0 * (d2 + d3) + d4)
        return x

    def step(self, x: np.ndarray, w: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
        """The state one sample later under the held input w (the torque) and an extra joint
        force (a friction the model did not expect), batched."""
        return self.integrate(np.asarray(x, float), np.asarray(w, float), self.sample_time, force)

    # -- along a reference -------------------------------------------------------------------

    def inverse_dynamics(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """H0 = D(q) qddot + C(q, qdot) qdot + G(q) + f(qdot), (N, n), with the exact sign of
        the modelled Coulomb friction, in the direction the joint moves: where the
        reference is at rest (|qdot| below a billionth of a sample's change of it; a sinusoid at
        phase pi/2 starts at 1e-16 rad/s) it is leaving rest the way it accelerates, and the
        friction it has to overcome to start opposes that (a joint at rest is held by it)."""
        m = self.model
        rigid = [m.inertia(a) @ c + m.coriolis(a, b) @ b + m.gravity(a) for a, b, c in zip(q, qdot, qddot)]
        at_rest = np.abs(qdot) <= 1e-9 * np.abs(qddot) * self.sample_time
        direction = np.sign(np.where(at_rest, qddot, qdot))
        return np.asarray(rigid, float) + self._viscous * qdot + self._coulomb * direction

    def held_torque(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """The torque to hold over sample k, [k Ts, (k+1) Ts): the mean of the inverse dynamics
        at its two ends (the ZOH's half-sample lag taken out; at a velocity reversal it holds half
        the Coulomb step). The last sample extrapolates its own value."""
        tau = self.inverse_dynamics(q, qdot, qddot)
        return 0.5 * (tau + np.vstack([tau[1:], tau[-1:]]))

    def operating_point(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State and held input that keep the model on the reference: x* (N, 2n), w* (N, n)."""
        return np.hstack([q, qdot]), self.held_torque(q, qdot, qddot)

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
            "sign_width": self.sign_width,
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

    def step(self, x: np.ndarray, w: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
        n, h = self.n_axes, self.sample_time / self.periods
        x, w = np.asarray(x, float), np.asarray(w, float)
        qv, ref = x[:, : 2 * n], x[:, 2 * n :]
        for _ in range(self.periods):
            ref = ref + w * h
            tau = self.kp * (ref - qv[:, :n]) + self.kd * (w - qv[:, n:])
            qv = self.arm.integrate(qv, tau, h, force)
        return np.hstack([qv, ref])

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
