"""The sampled-data gain bound: how large PD gains a loop at period Ts tolerates.

A PD law evaluated once per sample and held (ZOH) acts on the plant as a discrete-time
feedback. Linearised about a frozen configuration q of the reference (inertia D(q), viscous
friction B), the error dynamics over one sample are x_{k+1} = (Phi - Gamma [Kp Kd]) x_k with
(Phi, Gamma) the exact ZOH discretisation of  D e'' = -B e' + u. The loop is stable at that
configuration iff the spectral radius is below 1; the bound is the worst case along the whole
reference. For a single inertia m and no friction this gives the familiar Kd Ts / m < 2, so
for this arm (lambda_min(D) = 0.046 in the (q2, d3) block) Kd stays below about 93 at 1 ms and
about 9 at 10 ms. See docs/gain-bound.md.

An arm the controller does not know exactly is a family of such loops: one per configuration
and per point of a box of masses (``mass_box``). ``SampledLoops`` holds any such family as
stacked (Phi, Gamma) pairs whose state starts with (q, qdot), whatever else it carries (a
velocity-mode drive's reference), so the same checks serve the torque loop and the drives'.
A PID (the reset move) adds its integral as n more states (``closed``).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

STABLE = 1.0  # a spectral radius below this converges


class Inertial(Protocol):
    """What the bound needs of an arm model (railc_hil.model's manipulators have it)."""

    def inertia(self, q: np.ndarray) -> np.ndarray: ...


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack (..., k, k) by scaling and squaring a Taylor series: one
    squaring count for the whole stack (its largest norm), so it runs batched."""
    norm = float(np.max(np.abs(a).sum(axis=-2))) if a.size else 0.0
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    a = a / 2**squarings
    term = np.broadcast_to(np.eye(a.shape[-1]), a.shape).copy()
    total = term.copy()
    for k in range(1, 20):
        term = term @ a / k
        total += term
    for _ in range(squarings):
        total = total @ total
    return total


def zoh_discretisation(inertia: np.ndarray, viscous: np.ndarray, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of  D e'' = -B e' + u  under ZOH, for one inertia (n, n) or a stack (M, n, n):
    the part of the sampled loop that does not depend on the gains, so a search over gains
    computes it once per configuration."""
    d = np.asarray(inertia, float)
    single = d.ndim == 2
    d = d[None] if single else d
    m, n = d.shape[0], d.shape[1]
    d_inv = np.linalg.inv(d)
    aug = np.zeros((m, 3 * n, 3 * n))
    aug[:, :n, n : 2 * n] = np.eye(n) * sample_time
    aug[:, n : 2 * n, n : 2 * n] = -d_inv @ np.diag(viscous) * sample_time
    aug[:, n : 2 * n, 2 * n :] = d_inv * sample_time
    e = expm(aug)
    phi, gamma = e[:, : 2 * n, : 2 * n], e[:, : 2 * n, 2 * n :]
    return (phi[0], gamma[0]) if single else (phi, gamma)


def mass_box(n_masses: int, low: float, high: float, levels: int = 3) -> np.ndarray:
    """Scale vectors (P, n_masses) of a box: every mass independently at ``levels`` values from
    ``low`` to ``high`` (3: the corners, the middle of every edge and face, the centre)."""
    values = np.linspace(low, high, levels) if high > low else np.array([low])
    return np.array(list(itertools.product(values, repeat=n_masses)), float)


@dataclass(frozen=True)
class WorstCase:
    """Where a family's binding loop is: its point of the mass box (the scale of each mass) and
    its configuration (index into the configurations the family was built at)."""

    mass_scale: tuple[float, ...]
    configuration: int
    radius: float


class SampledLoops:
    """Sampled loops stacked, (M, nx, nx) and (M, nx, n): one batched eigenvalue call per gain
    set instead of a matrix exponential and an eigenvalue call per loop (the bound's bisection
    asks for tens of sets; `run` checks the gains at start). ``origin[i]`` = (point of the mass
    box, configuration) of loop i; ``scales`` the box's points."""

    def __init__(self, phi: np.ndarray, gamma: np.ndarray, origin: np.ndarray, scales: np.ndarray) -> None:
        self.phi, self.gamma, self.origin, self.scales = phi, gamma, origin, scales
        self.n_axes = gamma.shape[2]

    @classmethod
    def of_arm(cls, model: Inertial, configurations: np.ndarray, viscous: np.ndarray, sample_time: float,
               scales: np.ndarray | None = None, scaled: Callable[[np.ndarray], Inertial] | None = None
               ) -> SampledLoops:
        """The exact ZOH loops of ``model`` at each configuration, and of ``scaled(s)`` (the arm
        with its masses scaled by s) for each row s of ``scales`` when given."""
        models = [model] if scales is None or scaled is None else [scaled(s) for s in scales]
        inertia = np.stack([m.inertia(q) for m in models for q in configurations])
        origin = _origins(len(models), len(configurations))
        # the loop depends on the configuration only through D(q): each distinct inertia once
        _, first = np.unique(np.round(inertia, 12).reshape(len(inertia), -1), axis=0, return_index=True)
        first = np.sort(first)
        phi, gamma = zoh_discretisation(inertia[first], viscous, sample_time)
        points = np.ones((1, len(viscous))) if scales is None else np.asarray(scales, float)
        return cls(phi, gamma, origin[first], points)

    @classmethod
    def linearised(cls, steps: Sequence[Callable[[np.ndarray, np.ndarray], np.ndarray]],
                   states: Sequence[np.ndarray], scales: np.ndarray) -> SampledLoops:
        """Loops of any sampled model by central differences: ``steps[p]`` is one sample of the
        model at box point p (batched states (B, nx), held inputs (B, n) -> states), linearised
        at each of its operating states ``states[p]`` (C, nx) under a zero input; the first 2n
        entries of a state are (q, qdot). For loops with no closed form (the arm behind
        velocity-mode drives)."""
        phi, gamma = [], []
        n = scales.shape[1]
        for step, x_op in zip(steps, states):
            c, nx = x_op.shape
            h = np.full(nx + n, 1e-6)
            probe = np.concatenate([np.diag(h), -np.diag(h)])  # (2 (nx + n), nx + n): each entry up, then down
            x = (x_op[:, None, :] + probe[None, :, :nx]).reshape(-1, nx)
            w = np.tile(probe[:, nx:], (c, 1))
            out = step(x, w).reshape(c, 2, nx + n, nx)
            jac = ((out[:, 0] - out[:, 1]) / (2 * h[None, :, None])).transpose(0, 2, 1)  # (C, nx, nx + n)
            phi.append(jac[:, :, :nx])
            gamma.append(jac[:, :, nx:])
        return cls(np.concatenate(phi), np.concatenate(gamma), _origins(len(steps), len(states[0])),
                   np.asarray(scales, float))

    def closed(self, kp: np.ndarray, kd: np.ndarray, ki: np.ndarray | None = None,
               sample_time: float = 0.0, which: np.ndarray | None = None) -> np.ndarray:
        """The closed loops with u = -(Kp q + Kd qdot) on the state's deviation; with ``ki`` a PID
        whose integral I_k = I_{k-1} + Ts q_k is part of the command at k (as the reset's is), on
        the state (x_k, I_{k-1}) of the joints whose ki is not zero."""
        phi, gamma = (self.phi, self.gamma) if which is None else (self.phi[which], self.gamma[which])
        n, nx = self.n_axes, phi.shape[1]
        gains = np.zeros((n, nx))
        gains[:, :n] = np.diag(kp) + (0.0 if ki is None else np.diag(ki) * sample_time)
        gains[:, n : 2 * n] = np.diag(kd)
        loop = phi - gamma @ gains
        used = [] if ki is None else [j for j in range(n) if ki[j] != 0]  # a zero ki's integral feeds nothing back
        if not used:
            return loop
        m = len(used)
        top = np.concatenate([loop, -gamma[:, :, used] * np.asarray(ki, float)[used]], axis=2)
        integral = np.zeros((len(phi), m, nx + m))
        integral[:, np.arange(m), used] = sample_time
        integral[:, :, nx:] = np.eye(m)
        return np.concatenate([top, integral], axis=1)

    def radii(self, kp: np.ndarray, kd: np.ndarray, ki: np.ndarray | None = None, sample_time: float = 0.0,
              which: np.ndarray | None = None) -> np.ndarray:
        """Spectral radius of each closed loop (of ``which`` loops only, when given)."""
        return np.max(np.abs(np.linalg.eigvals(self.closed(kp, kd, ki, sample_time, which))), axis=1)

    def worst(self, radii: np.ndarray, which: np.ndarray | None = None) -> WorstCase:
        """The loop of the largest radius among ``radii`` (of the loops ``which``)."""
        k = int(np.argmax(radii))
        point, configuration = self.origin[k if which is None else which[k]]
        return WorstCase(tuple(float(s) for s in self.scales[point]), int(configuration), float(radii[k]))

    def worst_radius(self, kp: np.ndarray, kd: np.ndarray) -> float:
        """max over loops of the spectral radius of Phi - Gamma [Kp Kd]."""
        return float(np.max(self.radii(kp, kd)))

    def scale_bound(self, kp: np.ndarray, kd: np.ndarray, ki: np.ndarray | None = None,
                    sample_time: float = 0.0) -> tuple[float, WorstCase | None]:
        """The largest s such that gains s (kp, kd[, ki]) keep every loop stable, and the loop that
        binds there (None: no bound below 1e6). Bisection; a loop stable at some s is taken to be
        stable below it, so each step asks only the loops that were unstable at the upper end."""

        def unstable(s: float, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            r = self.radii(s * kp, s * kd, None if ki is None else s * ki, sample_time, which)
            return which[r >= STABLE], r[r >= STABLE]

        everyone = np.arange(len(self.phi))
        lo, hi = 0.0, 1.0
        active, r = unstable(hi, everyone)
        while active.size == 0:
            lo, hi = hi, 2 * hi
            if hi > 1e6:
                return float("inf"), None
            active, r = unstable(hi, everyone)
        binding = self.worst(r, active)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            found, r_mid = unstable(mid, active)
            if found.size:
                hi, active, binding = mid, found, self.worst(r_mid, found)
            else:
                lo = mid
            if hi - lo <= 1e-9 * hi:
                break
        return lo, binding


def _origins(points: int, configurations: int) -> np.ndarray:
    """(point, configuration) of each loop, point-major as the loops are stacked."""
    return np.array([(p, c) for p in range(points) for c in range(configurations)], int).reshape(-1, 2)


def zoh_spectral_radius(
    inertia: np.ndarray, viscous: np.ndarray, kp: np.ndarray, kd: np.ndarray, sample_time: float
) -> float:
    phi, gamma = zoh_discretisation(inertia, viscous, sample_time)
    closed = phi - gamma @ np.hstack([np.diag(kp), np.diag(kd)])
    return float(np.max(np.abs(np.linalg.eigvals(closed))))


def worst_spectral_radius(
    model: Inertial,
    configurations: np.ndarray,
    viscous: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    sample_time: float,
) -> float:
    return SampledLoops.of_arm(model, configurations, viscous, sample_time).worst_radius(kp, kd)


def gain_scale_bound(
    model: Inertial,
    configurations: np.ndarray,
    viscous: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    sample_time: float,
) -> float:
    """The largest s such that gains (s kp, s kd) keep every configuration stable (bisection)."""
    return SampledLoops.of_arm(model, configurations, viscous, sample_time).scale_bound(kp, kd)[0]
