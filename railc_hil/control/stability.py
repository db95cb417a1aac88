"""The sampled-data gain bound: how large PD gains a loop at period Ts tolerates.

A PD law evaluated once per sample and held (ZOH) acts on the plant as a discrete-time
feedback. Linearised about a frozen configuration q of the reference (inertia D(q), viscous
friction B), the error dynamics over one sample are x_{k+1} = (Phi - Gamma [Kp Kd]) x_k with
(Phi, Gamma) the exact ZOH discretisation of  D e'' = -B e' + u. The loop is stable at that
configuration iff the spectral radius is below 1; the bound is the worst case along the whole
reference. For a single inertia m and no friction this gives the familiar Kd Ts / m < 2, so
for this arm (lambda_min(D) = 0.046 in the (q2, d3) block) Kd stays below about 93 at 1 ms and
about 9 at 10 ms. See docs/gain-bound.md.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Inertial(Protocol):
    """What the bound needs of an arm model (railc_hil.model's manipulators have it)."""

    def inertia(self, q: np.ndarray) -> np.ndarray: ...


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring a Taylor series (|a| is small here)."""
    norm = np.linalg.norm(a, 1)
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    a = a / 2**squarings
    term = np.eye(len(a))
    total = term.copy()
    for k in range(1, 20):
        term = term @ a / k
        total += term
    for _ in range(squarings):
        total = total @ total
    return total


def zoh_spectral_radius(
    inertia: np.ndarray, viscous: np.ndarray, kp: np.ndarray, kd: np.ndarray, sample_time: float
) -> float:
    n = len(inertia)
    d_inv = np.linalg.inv(inertia)
    a = np.zeros((2 * n, 2 * n))
    a[:n, n:] = np.eye(n)
    a[n:, n:] = -d_inv @ np.diag(viscous)
    b = np.zeros((2 * n, n))
    b[n:, :] = d_inv
    aug = np.zeros((3 * n, 3 * n))
    aug[: 2 * n, : 2 * n] = a * sample_time
    aug[: 2 * n, 2 * n :] = b * sample_time
    e = _expm(aug)
    phi, gamma = e[: 2 * n, : 2 * n], e[: 2 * n, 2 * n :]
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
    return max(zoh_spectral_radius(model.inertia(q), viscous, kp, kd, sample_time) for q in configurations)


def gain_scale_bound(
    model: Inertial,
    configurations: np.ndarray,
    viscous: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    sample_time: float,
) -> float:
    """The largest s such that gains (s kp, s kd) keep every configuration stable (bisection)."""

    def stable(s: float) -> bool:
        return worst_spectral_radius(model, configurations, viscous, s * kp, s * kd, sample_time) < 1.0

    lo, hi = 0.0, 1.0
    while stable(hi):
        lo, hi = hi, 2 * hi
        if hi > 1e6:
            return float("inf")
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo
