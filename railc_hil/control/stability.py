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


def zoh_discretisation(inertia: np.ndarray, viscous: np.ndarray, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of  D e'' = -B e' + u  under ZOH: the part of the sampled loop that does not
    depend on the gains, so a search over gains computes it once per configuration."""
    n = len(inertia)
    d_inv = np.linalg.inv(inertia)
    aug = np.zeros((3 * n, 3 * n))
    aug[:n, n : 2 * n] = np.eye(n) * sample_time
    aug[n : 2 * n, n : 2 * n] = -d_inv @ np.diag(viscous) * sample_time
    aug[n : 2 * n, 2 * n :] = d_inv * sample_time
    e = _expm(aug)
    return e[: 2 * n, : 2 * n], e[: 2 * n, 2 * n :]


class SampledLoops:
    """The sampled error dynamics at each configuration, stacked: one batched eigenvalue call per
    gain pair instead of a matrix exponential and an eigenvalue call per configuration and pair
    (the gain bound's bisection asks for about 40 pairs; `run` checks the gains at start)."""

    def __init__(self, model: Inertial, configurations: np.ndarray, viscous: np.ndarray, sample_time: float) -> None:
        pairs = [zoh_discretisation(model.inertia(q), viscous, sample_time) for q in configurations]
        self.phi = np.stack([p for p, _ in pairs])
        self.gamma = np.stack([g for _, g in pairs])

    def worst_radius(self, kp: np.ndarray, kd: np.ndarray) -> float:
        """max over configurations of the spectral radius of Phi - Gamma [Kp Kd]."""
        gains = np.hstack([np.diag(kp), np.diag(kd)])
        return float(np.max(np.abs(np.linalg.eigvals(self.phi - self.gamma @ gains))))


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
    return SampledLoops(model, configurations, viscous, sample_time).worst_radius(kp, kd)


def gain_scale_bound(
    model: Inertial,
    configurations: np.ndarray,
    viscous: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    sample_time: float,
) -> float:
    """The largest s such that gains (s kp, s kd) keep every configuration stable (bisection)."""
    loops = SampledLoops(model, configurations, viscous, sample_time)

    def stable(s: float) -> bool:
        return loops.worst_radius(s * kp, s * kd) < 1.0

    lo, hi = 0.0, 1.0
    while stable(hi):
        lo, hi = hi, 2 * hi
        if hi > 1e6:
            return float("inf")
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo
