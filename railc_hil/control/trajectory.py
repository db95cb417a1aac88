"""Reference trajectories q_d, qdot_d, qddot_d on the loop's sample grid.

A ``Reference`` holds the three signals as (N, n) arrays for the once-per-pass vectorised work
and as lists of float lists for the per-tick path, where indexing a list is the cheapest
thing Python can do.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class TrajectoryError(ValueError):
    """A reference that cannot be used by the loop; the message names the problem."""


@dataclass(frozen=True)
class Reference:
    sample_time: float
    q: np.ndarray  # (N, n)
    qdot: np.ndarray
    qddot: np.ndarray
    q_rows: list[list[float]] = field(init=False, repr=False, compare=False)
    qdot_rows: list[list[float]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.q.shape == self.qdot.shape == self.qddot.shape) or self.q.ndim != 2:
            raise TrajectoryError("reference: q, qdot and qddot must be (N, n) arrays of one shape")
        if self.q.shape[0] < 2:
            raise TrajectoryError("reference: needs at least two samples")
        for name in ("q", "qdot", "qddot"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise TrajectoryError(f"reference: {name} has non-finite values")
        object.__setattr__(self, "q_rows", self.q.tolist())
        object.__setattr__(self, "qdot_rows", self.qdot.tolist())

    @property
    def n_samples(self) -> int:
        return self.q.shape[0]

    @property
    def n_axes(self) -> int:
        return self.q.shape[1]

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_samples) * self.sample_time


def sample_grid(sample_time: float, duration: float) -> np.ndarray:
    """Tick times k*Ts for k = 0 .. floor(duration/Ts) - 1: one pass covers [0, N*Ts)."""
    if sample_time <= 0 or duration <= sample_time:
        raise TrajectoryError(f"reference: need 0 < sample_time < duration, got {sample_time}, {duration}")
    n = int(math.floor(duration / sample_time + 1e-9))
    return np.arange(n) * sample_time


def sinusoid(
    sample_time: float,
    duration: float,
    amplitude: list[float],
    omega: list[float],
    phase: list[float],
    offset: list[float],
) -> Reference:
    """q_j = offset_j + A_j sin(omega_j t + phase_j); the paper's is A = 1, omega = 2,
    phase = (0, pi/2, 0): sin 2t, cos 2t, sin 2t."""
    t = sample_grid(sample_time, duration)[:, None]
    a, w, ph, off = (np.asarray(x, dtype=float)[None, :] for x in (amplitude, omega, phase, offset))
    arg = w * t + ph
    return Reference(sample_time, off + a * np.sin(arg), a * w * np.cos(arg), -a * w * w * np.sin(arg))


def _smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic 10s^3 - 15s^4 + 6s^5 and its first two derivatives: C2, zero slope and curvature
    at both ends, so the step satisfies Assumption 1 (q_d in C^2)."""
    s = np.clip(s, 0.0, 1.0)
    return (
        s**3 * (10 - 15 * s + 6 * s**2),
        30 * s**2 * (1 - s) ** 2,
        60 * s * (1 - s) * (1 - 2 * s),
    )


def periodic_step(
    sample_time: float,
    duration: float,
    amplitude: list[float],
    period: float,
    rise_time: float,
) -> Reference:
    """The paper's experiment: each joint steps 0 -> A_j -> 0 once per period, each edge a
    quintic blend of ``rise_time``; the first half-period rises, the second falls."""
    if not 0 < rise_time <= period / 2:
        raise TrajectoryError(f"reference: rise_time must be in (0, period/2], got {rise_time}")
    t = sample_grid(sample_time, duration)
    phase = np.mod(t, period)
    half = period / 2
    rising = phase < half
    s = np.where(rising, phase, phase - half) / rise_time
    p, dp, ddp = _smoothstep(s)
    shape = np.where(rising, p, 1 - p)
    slope = np.where(rising, dp, -dp) / rise_time
    curve = np.where(rising, ddp, -ddp) / rise_time**2
    a = np.asarray(amplitude, dtype=float)[None, :]
    return Reference(sample_time, shape[:, None] * a, slope[:, None] * a, curve[:, None] * a)


def from_csv(path: Path, sample_time: float, n_axes: int) -> Reference:
    """Columns ``t, q1..qn`` and optionally ``qdot1..qdotn`` and ``qddot1..qddotn`` (SI units).

    Missing derivatives are computed with second-order central differences (np.gradient),
    which is exact for the quadratic segments a planner typically emits and otherwise O(Ts^2).
    The grid must start at 0 and be uniform with the loop's sample time, because the learned
    profile is indexed by sample, not interpolated.
    """
    where = f"reference {path}"
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise TrajectoryError(f"{where}: cannot read: {exc.strerror}") from exc
    if not rows:
        raise TrajectoryError(f"{where}: file is empty")
    header = [h.strip() for h in rows[0]]
    needed = ["t"] + [f"q{j + 1}" for j in range(n_axes)]
    missing = [c for c in needed if c not in header]
    if missing:
        raise TrajectoryError(f"{where}: missing columns {', '.join(missing)} (header: {', '.join(header)})")
    body = [(i + 2, r) for i, r in enumerate(rows[1:]) if r]
    for line, r in body:
        if len(r) != len(header):
            raise TrajectoryError(f"{where}: row {line} has {len(r)} values, the header {len(header)}")
    try:
        data = np.array([[float(x) for x in r] for _, r in body], dtype=float)
    except ValueError as exc:
        raise TrajectoryError(f"{where}: non-numeric value ({exc})") from exc
    if data.shape[0] < 2:
        raise TrajectoryError(f"{where}: needs at least two data rows")
    bad = np.argwhere(~np.isfinite(data))
    if bad.size:
        r, c = bad[0]
        raise TrajectoryError(f"{where}: non-finite value in row {r + 2}, column {header[c]}")
    col = {name: data[:, i] for i, name in enumerate(header)}
    t = col["t"]
    steps = np.diff(t)
    if abs(t[0]) > 1e-9 or np.max(np.abs(steps - sample_time)) > 1e-6 * max(sample_time, 1e-3):
        worst = int(np.argmax(np.abs(steps - sample_time)))
        raise TrajectoryError(
            f"{where}: time grid must start at 0 and step by the loop period {sample_time} s; "
            f"t[0] = {t[0]}, step {worst + 1} is {steps[worst]}"
        )
    q = np.column_stack([col[f"q{j + 1}"] for j in range(n_axes)])

    def derivative(prefix: str, of: np.ndarray) -> np.ndarray:
        names = [f"{prefix}{j + 1}" for j in range(n_axes)]
        if all(n in col for n in names):
            return np.column_stack([col[n] for n in names])
        return np.gradient(of, sample_time, axis=0, edge_order=2)

    qdot = derivative("qdot", q)
    return Reference(sample_time, q, qdot, derivative("qddot", qdot))


def move(start: list[float], end: list[float], sample_time: float, duration: float, hold: float) -> Reference:
    """A rest-to-rest quintic move from ``start`` to ``end`` in ``duration``, then ``hold`` s at
    ``end``: the reset move between passes (peak speed 15/8 |end - start| / duration)."""
    n_move = max(1, int(math.ceil(duration / sample_time)))
    n_hold = max(1, int(math.ceil(hold / sample_time)))
    s = np.minimum(np.arange(n_move + n_hold) / n_move, 1.0)
    p, dp, ddp = _smoothstep(s)
    a, b = np.asarray(start, float)[None, :], np.asarray(end, float)[None, :]
    span = b - a
    t_move = n_move * sample_time
    return Reference(
        sample_time, a + p[:, None] * span, dp[:, None] * span / t_move, ddp[:, None] * span / t_move**2
    )
