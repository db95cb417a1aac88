"""Least-squares identification of an arm's dynamic parameters from measured passes.

The rigid-body model is linear in the parameters an arm declares identifiable (``identifiable``:
the masses for the de-icing and the planar arm; D, C and G are sums of a term per mass), and
friction f = b qdot + c sgn(qdot) is linear in b and c. Fitting D qddot + C qdot + G + f = tau
needs accelerations, which a noisy encoder gives only as a second difference. So the fit uses
the momentum p = D(q) qdot instead: with Ddot = C + C' (Christoffel C),

    pdot = tau + h - f,   h = C(q, qdot)' qdot - G(q),

integrated from half a sample before sample k to half a sample after it, where the zero-order
hold gives the torque exactly (tau_{k-1} held to t_k, tau_k after it):

    p_{k+1/2} - p_{k-1/2} - int h dt + b (q_{k+1/2} - q_{k-1/2}) + c sgn(qdot) Ts = (tau_{k-1} + tau_k) Ts / 2.

At the half-samples the positions give everything: qdot_{k+1/2} = (q_{k+1} - q_k) / Ts and
q_{k+1/2} = (q_k + q_{k+1}) / 2, each inside one sample, where the motion under a held torque is
smooth; int h is a trapezoid over the two half-samples. No acceleration and no velocity the
axes report: a drive's velocity, or the loop's backward difference, lags the sample instant by
half a sample or more, and a lag between momentum and torque biases the fit (10 ms, 1e-5 rad
noise, rest-to-rest moves: m1 off by 20-35 % with the backward difference, 4-6 % this way).
These per-sample equations are summed with the weights of a window phi = sin^4 over T
(``window_weights``: the mean of phi over each sample), filtered on both sides: phi vanishing
at both ends, sum_k phi_k (p_{k+1/2} - p_{k-1/2}) = -sum_k p_{k+1/2} (phi_{k+1} - phi_k), so the
encoder's noise in p is averaged over the window instead of entering at its ends. Each window
gives one equation per joint.

A joint's Coulomb force is known only while it moves one way: at rest it is whatever holds it
(anything in [-c, c]), and where it reverses inside a sample its sign there is unknown. So a
window in which joint j changes direction, or is slower at a sample than its velocity changes
over a neighbouring sample (it may have stopped inside that sample, and been held there,
unseen), or than a rest speed set by the velocity's noise, gives no equation for joint j (the
other joints' equations of that window stand: friction acts on its own joint only). A parameter
that the remaining equations cannot tell (all of its column dropped, or in the null space of
the others: a joint held still all along) is not fitted but reported as unknown, and keeps the
model's value in ``fitted``.

Each pass's equations of each joint are weighted by the inverse of their residual variance (two
rounds of least squares): a pass that the model explains less well, under a force it does not
have, weighs less. The standard errors are those of that weighted fit, from non-overlapping
windows (residuals taken as independent between windows).

Imports nothing above the model: an arm with a parameter dataclass and ``identifiable``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from railc_hil.model.friction import ViscousCoulombFriction

# s, each window's length: long enough to average encoder noise (1e-5 rad at 1 ms: m1 within 0.4 %
# at 0.2 s, 9 % at 0.05 s), short enough that most windows hold no reversal (docs/identification.md)
WINDOW = 0.2
MIN_WINDOW_SAMPLES = 8  # a window shorter than this is too coarse for its trapezoid sums
MIN_JOINT_EQUATIONS = 6  # a joint's equations below this are dropped: three per friction coefficient
REST_FACTOR = 5.0  # a joint is taken to be at rest where |qdot| < this x its velocity noise
LINEAR_TOLERANCE = 1e-8  # relative: an arm's declared parameters must enter its dynamics linearly
LINEARITY_PROBES = 16  # samples the linearity is checked at


class IdentificationError(ValueError):
    """The data cannot give the fit (too few samples, nothing identifiable, an arm that is not
    linear in what it declares): one line saying which."""


class IdentifiableArm(Protocol):
    """What identification needs of an arm (railc_hil.model's arms have it)."""

    n: int
    params: Any  # a dataclass holding the parameters named in ``identifiable``
    identifiable: tuple[str, ...]  # parameters the dynamics are linear in, with no term free of them

    def inertia(self, q: np.ndarray) -> np.ndarray: ...

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray: ...

    def gravity(self, q: np.ndarray) -> np.ndarray: ...

    def with_parameters(self, **values: float) -> IdentifiableArm: ...


@dataclass(frozen=True)
class MeasuredPass:
    """One pass as the axes measured it, (N, n) arrays in SI units, row k at k Ts: the positions,
    and the torque held over [k Ts, (k+1) Ts). The axes' velocities are not needed (module)."""

    q: np.ndarray
    tau: np.ndarray
    sample_time: float


def parameter_names(arm: IdentifiableArm) -> tuple[str, ...]:
    """The fit's parameters in order: the arm's identifiable ones, then viscous[j], coulomb[j]."""
    n = arm.n
    return (*arm.identifiable, *(f"viscous[{j}]" for j in range(n)), *(f"coulomb[{j}]" for j in range(n)))


def _momentum_terms(arm: IdentifiableArm, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p = D(q) v and h = C(q, v)' v - G(q) at each sample, (N, n) each."""
    p = np.array([arm.inertia(a) @ b for a, b in zip(q, v)])
    h = np.array([arm.coriolis(a, b).T @ b - arm.gravity(a) for a, b in zip(q, v)])
    return p, h


def _mass_regressors(arm: IdentifiableArm, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, n, P) columns of p and h per identifiable parameter: the terms of the arm with that
    parameter doubled less the arm's own, over the parameter, which for a dynamics linear in its
    parameters (and free of a term without them) is the arm with that parameter alone at 1. The
    arm's own terms are those columns times the parameters; checked on a few samples."""
    names = arm.identifiable
    values = np.array([float(getattr(arm.params, name)) for name in names])
    probe = np.linspace(0, len(q) - 1, min(len(q), LINEARITY_PROBES)).astype(int)
    base_p, base_h = _momentum_terms(arm, q[probe], v[probe])
    cols_p, cols_h = [], []
    for name, value in zip(names, values):
        p, h = _momentum_terms(arm.with_parameters(**{name: 2 * value}), q, v)
        cols_p.append(p / value)
        cols_h.append(h / value)
    yp, yh = np.stack(cols_p, axis=2), np.stack(cols_h, axis=2)
    # p(2 theta_i) / theta_i = Y_i + p(theta) / theta_i: take the arm's own share out of every column
    share_p, share_h = np.einsum("kjp,p->kj", yp, values), np.einsum("kjp,p->kj", yh, values)
    total = 1.0 + len(names)  # sum_i theta_i (Y_i + p / theta_i) = p + P p
    own_p, own_h = share_p / total, share_h / total
    yp -= own_p[:, :, None] / values
    yh -= own_h[:, :, None] / values
    scale = max(float(np.max(np.abs(base_p))), float(np.max(np.abs(base_h))), 1e-300)
    off = max(float(np.max(np.abs(own_p[probe] - base_p))), float(np.max(np.abs(own_h[probe] - base_h))))
    if off > LINEAR_TOLERANCE * scale:
        raise IdentificationError(f"identification: {type(arm).__name__}'s dynamics are not linear in "
                                  f"{', '.join(names)} (off by {off / scale:.2g} of their size)")
    return yp, yh


def window_weights(samples: int) -> np.ndarray:
    """The weight of each sample's equation in a window of ``samples`` samples: the mean of
    phi = sin^4(pi s / T) over the sample (it and its first three derivatives vanish at both ends)."""
    x = np.pi * np.arange(samples + 1) / samples
    antiderivative = (3 * x / 8 - np.sin(2 * x) / 4 + np.sin(4 * x) / 32) / np.pi * samples
    return np.diff(antiderivative)


def velocity_noise(qdot: np.ndarray) -> np.ndarray:
    """A robust estimate of each joint's velocity noise (std): the median absolute second
    difference, which a smooth motion hardly moves, scaled as for white noise."""
    if len(qdot) < 3:
        return np.zeros(qdot.shape[1])
    d2 = qdot[2:] - 2 * qdot[1:-1] + qdot[:-2]
    return 1.4826 * np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0) / math.sqrt(6.0)


@dataclass
class Equations:
    """The fit's equations so far, one row per window and moving joint: ``rows`` (m, P),
    ``rhs`` (m,), ``joint`` (m,) of each row. ``add`` appends a pass."""

    names: tuple[str, ...]
    n_axes: int
    rows: list[np.ndarray] = field(default_factory=list)
    rhs: list[np.ndarray] = field(default_factory=list)
    joint: list[np.ndarray] = field(default_factory=list)
    source: list[np.ndarray] = field(default_factory=list)  # the pass (0, 1, ... as added) of each row
    passes: int = 0

    @classmethod
    def for_arm(cls, arm: IdentifiableArm) -> Equations:
        return cls(parameter_names(arm), arm.n)

    @property
    def count(self) -> int:
        return int(sum(len(r) for r in self.rhs))

    def add(self, arm: IdentifiableArm, measured: MeasuredPass, window: float = WINDOW) -> None:
        """The equations of one pass, in windows of ``window`` s (at least MIN_WINDOW_SAMPLES)."""
        q, tau, ts = np.asarray(measured.q, float), np.asarray(measured.tau, float), measured.sample_time
        if not (np.isfinite(q).all() and np.isfinite(tau).all()):
            raise IdentificationError("identification: a pass with non-finite positions or torques")
        n, n_mass = self.n_axes, len(self.names) - 2 * self.n_axes
        samples = max(MIN_WINDOW_SAMPLES, int(round(window / ts)))
        windows = (len(q) - 2) // samples  # over the N - 2 inner samples, each with its half-samples around
        if windows < 1:
            raise IdentificationError(f"identification: a pass of {len(q)} samples is shorter than one window "
                                      f"({samples + 2} samples of {ts:g} s)")
        q, tau = q[: windows * samples + 2], tau[: windows * samples + 2]
        q_mid, v_mid = 0.5 * (q[1:] + q[:-1]), np.diff(q, axis=0) / ts  # at the half-samples k + 1/2
        yp, yh = _mass_regressors(arm, q_mid, v_mid)
        # about sample k, over [k - 1/2, k + 1/2]: p_{k+1/2} - p_{k-1/2} - int h (trapezoid) per mass,
        # q_{k+1/2} - q_{k-1/2} for b, and the held torque's exact integral (tau_{k-1} + tau_k) Ts / 2
        mass = np.diff(yp, axis=0) - 0.5 * ts * (yh[1:] + yh[:-1])  # (N - 2, n, P_m)
        travel = np.diff(q_mid, axis=0)
        impulse = 0.5 * ts * (tau[:-2] + tau[1:-1])
        weight = window_weights(samples)
        rest = np.maximum(REST_FACTOR * velocity_noise(v_mid), 1e-9 * np.max(np.abs(v_mid), axis=0) + 1e-12)
        # a joint slower than its velocity changes over a neighbouring sample may have stopped inside that
        # sample and gone on the same way (held there by less than c), unseen by the samples
        change = np.abs(np.diff(v_mid, axis=0))
        reach = np.vstack([change[:1], np.maximum(change[1:], change[:-1]), change[-1:]])
        slow = np.abs(v_mid) <= rest + reach
        for w in range(windows):
            k = slice(w * samples, (w + 1) * samples)  # the window's samples; half-samples k .. k + samples
            around = slice(w * samples, (w + 1) * samples + 1)
            sign = np.sign(v_mid[around])
            moving = ~np.any(slow[around], axis=0) & np.all(sign == sign[:1], axis=0)
            rows_mass = np.einsum("k,kjp->jp", weight, mass[k])  # (n, P_m)
            viscous = weight @ travel[k]
            torque = weight @ impulse[k]
            for j in np.flatnonzero(moving):
                row = np.zeros(len(self.names))
                row[:n_mass] = rows_mass[j]
                row[n_mass + j] = viscous[j]
                row[n_mass + n + j] = sign[0, j] * ts * weight.sum()
                self.rows.append(row[None])
                self.rhs.append(np.array([torque[j]]))
                self.joint.append(np.array([j]))
                self.source.append(np.array([self.passes]))
        self.passes += 1


@dataclass(frozen=True)
class Fit:
    """The fitted parameters (NaN where not identified), their standard errors, and what the fit
    rests on: equations used, per joint, and each joint's residual RMS (N·m·s or N·s)."""

    names: tuple[str, ...]
    values: np.ndarray
    std_errors: np.ndarray
    equations: int
    per_joint: tuple[int, ...]
    residual_rms: tuple[float, ...]
    passes: int

    @property
    def identified(self) -> np.ndarray:
        return np.isfinite(self.values)

    def value(self, name: str) -> float:
        return float(self.values[self.names.index(name)])

    def std_error(self, name: str) -> float:
        return float(self.std_errors[self.names.index(name)])


def nominal_values(arm: IdentifiableArm, friction: ViscousCoulombFriction | None) -> np.ndarray:
    """The model's own values of the fit's parameters (friction 0 where the model has none)."""
    n = arm.n
    fr = friction or ViscousCoulombFriction((0.0,) * n, (0.0,) * n)
    return np.array([*(float(getattr(arm.params, name)) for name in arm.identifiable), *fr.viscous, *fr.coulomb],
                    float)


def solve(equations: Equations, nominal: Sequence[float]) -> Fit:
    """Weighted least squares over the equations; parameters they cannot tell apart are left
    out (NaN), held at ``nominal`` in the others' fit. A joint with fewer than
    MIN_JOINT_EQUATIONS equations gives none: two windows would fit its friction exactly and
    say nothing of how well."""
    p, n = len(equations.names), equations.n_axes
    if not equations.rows:
        raise IdentificationError("identification: no equations (no window in which a joint moved one way)")
    a = np.concatenate(equations.rows)
    b = np.concatenate(equations.rhs)
    joint = np.concatenate(equations.joint)
    source = np.concatenate(equations.source)
    counts = np.bincount(joint, minlength=n)
    enough = counts >= MIN_JOINT_EQUATIONS
    a, b, joint, source = a[enough[joint]], b[enough[joint]], joint[enough[joint]], source[enough[joint]]
    nominal = np.asarray(nominal, float)
    free = _identifiable(a) if len(b) else np.zeros(p, bool)
    if len(b) < max(2 * int(free.sum()), 1):
        raise IdentificationError(f"identification: too few equations, {' + '.join(map(str, counts))} over the "
                                  f"joints (a joint's count only from {MIN_JOINT_EQUATIONS}, and twice the "
                                  f"{int(free.sum()) or p} parameters in all): longer or more passes, or more motion")
    rhs = b - a[:, ~free] @ nominal[~free]
    weight = np.ones(len(b))
    for _ in range(2):  # the second round weights the rows by the inverse of their group's residual variance
        theta, residual, covariance = _weighted(a[:, free], rhs, np.sqrt(weight))
        weight = 1.0 / _group_variance(residual, joint, source)
    values, errors = np.full(p, np.nan), np.full(p, np.nan)
    values[free], errors[free] = theta, np.sqrt(np.diag(covariance))
    per_joint = tuple(int(np.sum(joint == j)) for j in range(n))
    rms = tuple(float(np.sqrt(np.mean(residual[joint == j] ** 2))) if per_joint[j] else float("nan")
                for j in range(n))
    return Fit(equations.names, values, errors, len(b), per_joint, rms, equations.passes)


def _group_variance(residual: np.ndarray, joint: np.ndarray, source: np.ndarray) -> np.ndarray:
    """Each row's residual variance: its joint's in its pass where that pass gave the joint
    MIN_JOINT_EQUATIONS rows, else its joint's over all passes. Per pass, so that a pass the
    model explains less well (a force it lacks, such as the disturbance from pass 5) weighs less
    than the others instead of pulling the fit; floored so that a group fitted exactly does not
    outweigh the rest 1e12-fold."""
    variance = np.empty(len(residual))
    for j in np.unique(joint):
        mine = joint == j
        variance[mine] = np.mean(residual[mine] ** 2)
        for i in np.unique(source[mine]):
            group = mine & (source == i)
            if np.sum(group) >= MIN_JOINT_EQUATIONS:
                variance[group] = np.mean(residual[group] ** 2)
    return np.maximum(variance, 1e-12 * np.max(variance) + 1e-300)


def _identifiable(a: np.ndarray) -> np.ndarray:
    """Columns the equations determine: not all zero, and with no part in the null space of the
    column-normalised matrix (a joint that never moved one way leaves its friction there)."""
    norms = np.linalg.norm(a, axis=0)
    free = norms > 0
    while free.any():
        scaled = a[:, free] / norms[free]
        _, s, vt = np.linalg.svd(scaled, full_matrices=False)
        null = vt[s < 1e-9 * s[0]]
        if not len(null):
            return free
        worst = int(np.argmax(np.linalg.norm(null, axis=0)))  # drop the most undetermined parameter, then again
        free[np.flatnonzero(free)[worst]] = False
    return free


def _weighted(a: np.ndarray, b: np.ndarray, sw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares of (a, b) with rows scaled by ``sw``: theta, the unweighted residual
    b - a theta, and theta's covariance (the weighted residual's variance per degree of freedom
    times (A'WA)^-1, inverted on unit columns for its conditioning)."""
    aw, bw = a * sw[:, None], b * sw
    norms = np.linalg.norm(aw, axis=0)
    unit = aw / norms
    theta = np.linalg.lstsq(unit, bw, rcond=None)[0] / norms
    residual = b - a @ theta
    dof = max(1, len(b) - a.shape[1])
    sigma2 = float(np.sum((residual * sw) ** 2)) / dof
    return theta, residual, sigma2 * np.linalg.inv(unit.T @ unit) / np.outer(norms, norms)


def usable(arm: IdentifiableArm, fit: Fit) -> np.ndarray:
    """The parameters a model can take from the fit: identified, and a mass above zero (a joint
    the passes barely move, such as q1 at 10 ms on a rest-to-rest task, can fit a negative one
    within its standard error; measured m1 = -0.069 kg)."""
    physical = np.ones(len(fit.values), bool)
    physical[: len(arm.identifiable)] = fit.values[: len(arm.identifiable)] > 0
    return fit.identified & physical


def implausible(arm: IdentifiableArm, fit: Fit) -> list[str]:
    """Why the fit cannot be the arm: a mass at or below zero or a friction coefficient below
    zero, the marks of a force the model lacks taken up by its parameters. Measured: on
    task-dwell-10ms (plant 0.7 / 0.7 / 1.4 x the model's masses) the fit of pass 0 was exact, and
    with the disturbance on from pass 5 the re-fit drifted over 20 passes (m1 from 2.1 to 4.1 kg,
    q1's Coulomb force to -2.1 N·m, q2's viscous friction 10 against 4); the law re-linearised
    on it tripped q2's velocity limit in every other pass from pass 24."""
    m = len(arm.identifiable)
    pairs = enumerate(zip(fit.names, fit.values))
    return [f"{name} {value:.4g} {'<= 0' if k < m else '< 0'}" for k, (name, value) in pairs
            if np.isfinite(value) and (value <= 0 if k < m else value < 0)]


def fitted(arm: IdentifiableArm, friction: ViscousCoulombFriction | None, fit: Fit
           ) -> tuple[IdentifiableArm, ViscousCoulombFriction]:
    """The arm and friction with the fitted values, the model's where a parameter is not usable."""
    values = np.where(usable(arm, fit), fit.values, nominal_values(arm, friction))
    n, m = arm.n, len(arm.identifiable)
    masses = {name: float(x) for name, x in zip(arm.identifiable, values[:m])}
    viscous = tuple(max(0.0, float(x)) for x in values[m : m + n])
    coulomb = tuple(max(0.0, float(x)) for x in values[m + n :])
    return arm.with_parameters(**masses), ViscousCoulombFriction(viscous, coulomb)


def identify(arm: IdentifiableArm, friction: ViscousCoulombFriction | None, passes: Sequence[MeasuredPass],
             window: float = WINDOW) -> Fit:
    """The fit of ``arm``'s identifiable parameters and its friction from measured passes."""
    equations = Equations.for_arm(arm)
    for measured in passes:
        equations.add(arm, measured, window)
    return solve(equations, nominal_values(arm, friction))
