"""Least-squares identification of an arm's dynamic parameters from measured passes.

The rigid-body model is linear in the parameters an arm declares identifiable (``identifiable``:
the masses for the de-icing and the planar arm; D, C and G are sums of a term per mass), and
friction f = b qdot + c sgn(qdot) is linear in b and c. Fitting D qddot + C qdot + G + f = tau
needs accelerations, which a noisy encoder gives only as a second difference. So the fit uses
the momentum p = D(q) qdot instead: with Ddot = C + C' (Christoffel C),

    pdot = tau + C(q, qdot)' qdot - G(q) - f(qdot),

multiplied by a window phi(t) that vanishes with its slope at both ends of [t0, t0 + T] and
integrated (filtered on both sides, the modulating-function method), the derivative moves onto
the known window (sin^4 over T, ``window_weights``), int phi pdot = -int phidot p:

    int phi tau dt = -int phidot p dt - int phi (C' qdot - G) dt - b int phidot q dt + c sgn(qdot) int phi dt.

No acceleration and no velocity derivative appear; the viscous term uses the position itself.
The torque side is exact for a zero-order hold: tau_k is held over [t_k, t_{k+1}), so its
integral against phi is sum_k tau_k int_{t_k}^{t_{k+1}} phi. The other integrals are trapezoid
sums over the samples (phi and its slope vanish at the ends, so the rule is of high order).
Each window gives one equation per joint.

A joint's Coulomb force is known only while it moves one way: at rest it is whatever holds it
(anything in [-c, c]), and where it reverses inside a sample its sign there is unknown. So a
window in which joint j changes direction, or comes below a rest speed set by the velocity's
noise, gives no equation for joint j (the other joints' equations of that window stand: friction
acts on its own joint only). A parameter that the remaining equations cannot tell (all of its
column dropped, or in the null space of the others: a joint held still all along) is not fitted
but reported as unknown, and keeps the model's value in ``fitted``.

The joints' equations are weighted by the inverse of their residual variance (two passes of
least squares), and the standard errors are those of that weighted fit, from non-overlapping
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
    """One pass as the axes measured it, (N, n) arrays in SI units, row k at k Ts: the torque
    row k is what was held over [k Ts, (k+1) Ts)."""

    q: np.ndarray
    qdot: np.ndarray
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
    """(N, n, P) columns of p and h per identifiable parameter: the arm with that parameter
    doubled less the arm itself, over the parameter (exact for a dynamics linear in it). Checked
    on a few samples: the columns must add up to the arm's own terms."""
    names = arm.identifiable
    values = [float(getattr(arm.params, name)) for name in names]
    base_p, base_h = _momentum_terms(arm, q, v)
    cols_p, cols_h = [], []
    for name, value in zip(names, values):
        p, h = _momentum_terms(arm.with_parameters(**{name: 2 * value}), q, v)
        cols_p.append((p - base_p) / value)
        cols_h.append((h - base_h) / value)
    yp, yh = np.stack(cols_p, axis=2), np.stack(cols_h, axis=2)
    theta = np.asarray(values)
    scale = max(float(np.max(np.abs(base_p))), float(np.max(np.abs(base_h))), 1e-300)
    off = max(float(np.max(np.abs(yp @ theta - base_p))), float(np.max(np.abs(yh @ theta - base_h))))
    if off > LINEAR_TOLERANCE * scale:
        raise IdentificationError(f"identification: {type(arm).__name__}'s dynamics are not linear in "
                                  f"{', '.join(names)} (off by {off / scale:.2g} of their size)")
    return yp, yh


def window_weights(samples: int, sample_time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """phi = sin^4(pi s / T) and its slope at the window's samples s = 0, Ts, ..., T (T = samples Ts),
    and the integral of phi over each sample [s_k, s_{k+1}) (what a held torque is weighted by).

    sin^4, not sin^2: phi and its first three derivatives vanish at both ends, so the trapezoid
    sums' Euler-Maclaurin error is of order (Ts / T)^4; with sin^2 the slope's term leaves
    (pi^2 / 3) (Ts / T)^2, 0.13 % of the inertia over 50 samples, which biased m1 by 6 %."""
    t_window = samples * sample_time
    x = np.pi * np.arange(samples + 1) / samples
    phi = np.sin(x) ** 4
    slope = 4 * np.pi / t_window * np.sin(x) ** 3 * np.cos(x)
    antiderivative = t_window / np.pi * (3 * x / 8 - np.sin(2 * x) / 4 + np.sin(4 * x) / 32)
    return phi, slope, np.diff(antiderivative)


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
    passes: int = 0

    @classmethod
    def for_arm(cls, arm: IdentifiableArm) -> Equations:
        return cls(parameter_names(arm), arm.n)

    @property
    def count(self) -> int:
        return int(sum(len(r) for r in self.rhs))

    def add(self, arm: IdentifiableArm, measured: MeasuredPass, window: float = WINDOW) -> None:
        """The equations of one pass, in windows of ``window`` s (at least MIN_WINDOW_SAMPLES)."""
        q, v, tau, ts = (np.asarray(measured.q, float), np.asarray(measured.qdot, float),
                         np.asarray(measured.tau, float), measured.sample_time)
        n, n_mass = self.n_axes, len(self.names) - 2 * self.n_axes
        samples = max(MIN_WINDOW_SAMPLES, int(round(window / ts)))
        windows = (len(q) - 1) // samples
        if windows < 1:
            raise IdentificationError(f"identification: a pass of {len(q)} samples is shorter than one window "
                                      f"({samples + 1} samples of {ts:g} s)")
        used = windows * samples + 1
        q, v, tau = q[:used], v[:used], tau[:used]
        yp, yh = _mass_regressors(arm, q, v)
        phi, slope, held = window_weights(samples, ts)
        rest = np.maximum(REST_FACTOR * velocity_noise(v), 1e-9 * np.max(np.abs(v), axis=0) + 1e-12)
        for w in range(windows):
            k = slice(w * samples, (w + 1) * samples + 1)
            mass = -ts * (np.einsum("k,kjp->jp", slope, yp[k]) + np.einsum("k,kjp->jp", phi, yh[k]))  # (n, P_m)
            viscous = -ts * (slope @ q[k])  # (n,)
            sign = np.sign(v[k])
            moving = (np.min(np.abs(v[k]), axis=0) > rest) & np.all(sign == sign[:1], axis=0)
            torque = held @ tau[w * samples : (w + 1) * samples]  # (n,)
            for j in np.flatnonzero(moving):
                row = np.zeros(len(self.names))
                row[:n_mass] = mass[j]
                row[n_mass + j] = viscous[j]
                row[n_mass + n + j] = sign[0, j] * ts * phi.sum()
                self.rows.append(row[None])
                self.rhs.append(np.array([torque[j]]))
                self.joint.append(np.array([j]))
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
    counts = np.bincount(joint, minlength=n)
    enough = counts >= MIN_JOINT_EQUATIONS
    a, b, joint = a[enough[joint]], b[enough[joint]], joint[enough[joint]]
    nominal = np.asarray(nominal, float)
    free = _identifiable(a) if len(b) else np.zeros(p, bool)
    if len(b) < max(2 * int(free.sum()), 1):
        raise IdentificationError(f"identification: too few equations, {' + '.join(map(str, counts))} over the "
                                  f"joints (a joint's count only from {MIN_JOINT_EQUATIONS}, and twice the "
                                  f"{int(free.sum()) or p} parameters in all): longer or more passes, or more motion")
    rhs = b - a[:, ~free] @ nominal[~free]
    weight = np.ones(n)
    for _ in range(2):  # the second round weights each joint's rows by the inverse of its residual variance
        theta, residual, covariance = _weighted(a[:, free], rhs, np.sqrt(weight[joint]))
        variance = np.array([np.mean(residual[joint == j] ** 2) if np.any(joint == j) else np.nan for j in range(n)])
        floor = 1e-12 * np.nanmax(variance) + 1e-300  # a joint fitted exactly must not outweigh the rest 1e12-fold
        weight = 1.0 / np.maximum(np.nan_to_num(variance, nan=1.0), floor)
    values, errors = np.full(p, np.nan), np.full(p, np.nan)
    values[free], errors[free] = theta, np.sqrt(np.diag(covariance))
    per_joint = tuple(int(np.sum(joint == j)) for j in range(n))
    rms = tuple(float(np.sqrt(np.mean(residual[joint == j] ** 2))) if per_joint[j] else float("nan")
                for j in range(n))
    return Fit(equations.names, values, errors, len(b), per_joint, rms, equations.passes)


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


def fitted(arm: IdentifiableArm, friction: ViscousCoulombFriction | None, fit: Fit
           ) -> tuple[IdentifiableArm, ViscousCoulombFriction]:
    """The arm and friction with the fitted values, the model's where a parameter was not identified."""
    values = np.where(fit.identified, fit.values, nominal_values(arm, friction))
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
