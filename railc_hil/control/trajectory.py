"""Reference trajectories q_d, qdot_d, qddot_d on the loop's sample grid.

A ``Reference`` holds the three signals as (N, n) arrays for the once-per-pass vectorised work
and as lists of float lists for the per-tick path, where indexing a list is the cheapest
thing Python can do.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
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


def csv_columns(n_axes: int, joint_names: Sequence[str] | None = None) -> list[dict[str, list[str]]]:
    """The column schemes a CSV reference may use, each signal's columns in joint order: by index
    (q1..qn, qdot1.., qddot1..) and, given the joints' names, by name (<name>, <name>_dot,
    <name>_ddot: shoulder, shoulder_dot, shoulder_ddot)."""
    axes = range(1, n_axes + 1)
    schemes = [{p: [f"{p}{j}" for j in axes] for p in SIGNALS}]
    if joint_names is not None:
        schemes.append({p: [f"{name}{suffix}" for name in joint_names] for p, suffix in zip(SIGNALS, SUFFIXES)})
    return schemes


SIGNALS, SUFFIXES = ("q", "qdot", "qddot"), ("", "_dot", "_ddot")


def from_csv(path: Path, sample_time: float, n_axes: int, max_samples: int | None = None,
             joint_names: Sequence[str] | None = None) -> Reference:
    """Columns ``t, q1..qn`` and optionally ``qdot1..qdotn`` and ``qddot1..qddotn`` (SI units), or
    the same by the joints' names (``t, shoulder, elbow``, ``shoulder_dot``, ``shoulder_ddot``...;
    ``csv_columns``): a file names every joint one way, by index where both would fit.

    Missing derivatives are computed with second-order central differences (np.gradient),
    which is exact for the quadratic segments a planner typically emits and otherwise O(Ts^2).
    The grid must start at 0 and be uniform with the loop's sample time, because the learned
    profile is indexed by sample, not interpolated. Given derivatives must integrate to the
    signal they belong to (``CONSISTENCY``). Every other column, a column named twice and a
    partial set of derivatives are refused: otherwise a typo would silently be ignored, or the
    last of two columns would win. ``max_samples`` bounds the file before it is read.
    """
    where = f"reference {path}"
    rows = _csv_rows(Path(path), where, n_axes, max_samples)
    if not rows:
        raise TrajectoryError(f"{where}: file is empty")
    header = [h.strip() for h in rows[0]]
    columns = _check_columns(where, header, csv_columns(n_axes, joint_names))
    body = [(i + 2, r) for i, r in enumerate(rows[1:]) if r]
    for line, r in body:
        if len(r) != len(header):
            raise TrajectoryError(f"{where}: row {line} has {len(r)} values, the header {len(header)}")
    if max_samples is not None and len(body) > max_samples:
        raise TrajectoryError(f"{where}: {len(body)} rows, more than the {max_samples} samples a pass may have")
    try:
        data = np.array([[float(x) for x in r] for _, r in body], dtype=float).reshape(len(body), len(header))
    except ValueError as exc:
        raise TrajectoryError(f"{where}: non-numeric value ({exc})") from exc
    if data.shape[0] < 3:
        raise TrajectoryError(f"{where}: needs at least three data rows (the derivatives are second-order "
                             f"differences), has {data.shape[0]}")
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
    q = np.column_stack([col[name] for name in columns["q"]])

    def derivative(signal: str, of: np.ndarray, of_signal: str) -> np.ndarray:
        names = columns[signal]
        if names[0] not in col:
            return np.gradient(of, sample_time, axis=0, edge_order=2)
        given = np.column_stack([col[n] for n in names])
        _check_consistent(where, columns[of_signal], of, names, given, sample_time)
        return given

    qdot = derivative("qdot", q, "q")
    return Reference(sample_time, q, qdot, derivative("qddot", qdot, "qdot"))


CSV_BYTES_PER_SAMPLE_AXIS = 192  # bounds the file by max_samples: three values of up to 64 characters per axis
CONSISTENCY = 0.02  # integrated, a given derivative may miss its signal by 2 % of its range (+ 1e-4 of its size)


def _csv_rows(path: Path, where: str, n_axes: int, max_samples: int | None) -> list[list[str]]:
    """The file's rows as text: a regular UTF-8 file (a byte-order mark is allowed) of bounded size."""
    try:
        if not path.is_file():
            raise TrajectoryError(f"{where}: cannot read: " + ("not a regular file" if path.exists()
                                                              else "No such file or directory"))
        size = path.stat().st_size
        if max_samples is not None and size > (max_samples + 1) * (n_axes + 1) * CSV_BYTES_PER_SAMPLE_AXIS:
            raise TrajectoryError(f"{where}: {size} bytes, more than a reference of {max_samples} samples can take")
        raw = path.read_bytes()
    except OSError as exc:
        raise TrajectoryError(f"{where}: cannot read: {exc.strerror}") from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"{where}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
                             "a reference is a CSV file") from exc
    try:
        return list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:  # a NUL byte, a field larger than csv's limit
        raise TrajectoryError(f"{where}: not a usable CSV file: {exc}") from exc


def _check_columns(where: str, header: list[str], schemes: list[dict[str, list[str]]]) -> dict[str, list[str]]:
    """The scheme of ``csv_columns`` the header names its joints by (the first that knows every
    column), checked: t and every position, derivatives all or none."""
    twice = sorted({h for h in header if header.count(h) > 1})
    if twice:
        raise TrajectoryError(f"{where}: column {', '.join(twice)} appears more than once")
    known = [["t", *(c for p in SIGNALS for c in scheme[p])] for scheme in schemes]
    fit = [sum(h in names for h in header) for names in known]
    best = fit.index(max(fit))  # the scheme that knows the most of the header (index first)
    columns = schemes[best]
    missing = [c for c in ["t", *columns["q"]] if c not in header]
    if missing:
        raise TrajectoryError(f"{where}: missing columns {', '.join(missing)} (header: {', '.join(header)})")
    unknown = [h for h in header if h not in known[best]]
    if unknown:
        raise TrajectoryError(f"{where}: unknown column {', '.join(repr(h) for h in unknown)} "
                             f"(known: {' or '.join(', '.join(names) for names in known)})")
    for signal in ("qdot", "qddot"):
        have = [c for c in columns[signal] if c in header]
        if have and len(have) != len(columns[signal]):
            raise TrajectoryError(f"{where}: has {', '.join(have)} but not every one of "
                                 f"{', '.join(columns[signal])}")
    if columns["qddot"][0] in header and columns["qdot"][0] not in header:
        raise TrajectoryError(f"{where}: qddot columns need the qdot columns too")
    return columns


def _check_consistent(where: str, names: list[str], x: np.ndarray, dnames: list[str], xdot: np.ndarray,
                      ts: float) -> None:
    """``xdot`` integrated (trapezoid rule) must follow ``x`` within CONSISTENCY of x's range:
    robust to jumps in xdot (a bang-bang acceleration), unlike comparing differences."""
    integral = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum((xdot[1:] + xdot[:-1]) * ts / 2, axis=0)])
    off = np.abs(x - x[0] - integral)
    tolerance = CONSISTENCY * np.ptp(x, axis=0) + 1e-4 * np.maximum(1.0, np.max(np.abs(x), axis=0))
    bad = np.flatnonzero(np.max(off, axis=0) > tolerance)
    if bad.size:
        j = int(bad[0])
        k = int(np.argmax(off[:, j]))
        raise TrajectoryError(f"{where}: {dnames[j]} does not match {names[j]}: integrated it is off by "
                             f"{off[k, j]:.3g} at t = {k * ts:g} s (tolerance {tolerance[j]:.3g}, "
                             f"{CONSISTENCY:.0%} of the range of {names[j]})")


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


# ------------------------------------------------------------------------------ point to point
PROFILES = ("quintic", "minimum-jerk")
GRID_TOLERANCE = 1e-9  # a time within this many sample times of a sample is taken as that sample


def sample_count(sample_time: float, duration: float) -> int:
    """Samples of one pass, as ``sample_grid`` makes them."""
    return int(math.floor(duration / sample_time + GRID_TOLERANCE))


def first_sample_at(time: float, sample_time: float) -> int:
    """Index of the first sample at or after ``time`` (a sample within GRID_TOLERANCE of it counts)."""
    return int(math.ceil(time / sample_time - GRID_TOLERANCE))


def task_ends(moves: np.ndarray, dwells: np.ndarray) -> np.ndarray:
    """Per joint, when its last dwell ends: the moves and dwells summed in their order, (K, n) -> (n,)."""
    end = np.zeros(moves.shape[1])
    for move_k, dwell_k in zip(moves, dwells):
        end = end + move_k + dwell_k
    return end


@dataclass(frozen=True)
class _Piece:
    """One stretch of one joint's motion from sample ``first`` on: a polynomial in s = (t - t0) / T
    (``coefficients`` low order first), or a hold at ``coefficients[0]`` when T is 0."""

    first: int
    t0: float
    duration: float
    coefficients: np.ndarray


def _quintic(p0: float, v0: float, a0: float, p1: float, v1: float, a1: float, duration: float) -> np.ndarray:
    """Coefficients in s in [0, 1] of the quintic with position, velocity and acceleration (per
    second) p0, v0, a0 at s = 0 and p1, v1, a1 at s = 1, over ``duration`` s. From rest to rest it
    is p0 + (p1 - p0)(10 s^3 - 15 s^4 + 6 s^5)."""
    big_v0, big_a0, big_v1, big_a1 = v0 * duration, a0 * duration**2, v1 * duration, a1 * duration**2
    d0 = p1 - p0 - big_v0 - big_a0 / 2
    d1 = big_v1 - big_v0 - big_a0
    d2 = big_a1 - big_a0
    return np.array([p0, big_v0, big_a0 / 2,
                     10 * d0 - 4 * d1 + d2 / 2, -15 * d0 + 7 * d1 - d2, 6 * d0 - 3 * d1 + d2 / 2])


def _derivative(c: np.ndarray) -> np.ndarray:
    return c[1:] * np.arange(1, len(c))


def _at_one(c: np.ndarray, order: int) -> float:
    for _ in range(order):
        c = _derivative(c)
    return float(np.sum(c))


def _at_zero(c: np.ndarray, order: int) -> float:
    return float(c[order] * math.factorial(order))


def _through(positions: np.ndarray, durations: np.ndarray) -> list[np.ndarray]:
    """The minimum-jerk motion through ``positions`` (m + 1 of them, at rest at the first and the
    last) with the segment ``durations`` (m): quintic segments, C4 at the via points (the
    Euler-Lagrange conditions of the integral of jerk squared with free velocity and acceleration
    there), found as the via points' velocities and accelerations that make jerk and snap
    continuous. One segment: the rest-to-rest quintic."""
    m = len(durations)

    def segments(z: np.ndarray) -> list[np.ndarray]:
        v = np.concatenate([[0.0], z[0::2], [0.0]])
        a = np.concatenate([[0.0], z[1::2], [0.0]])
        return [_quintic(positions[i], v[i], a[i], positions[i + 1], v[i + 1], a[i + 1], durations[i])
                for i in range(m)]

    def mismatch(z: np.ndarray) -> np.ndarray:
        """Jerk and snap (per second) at the end of each segment less at the start of the next."""
        c = segments(z)
        out = []
        for i in range(m - 1):
            for order in (3, 4):
                out.append(_at_one(c[i], order) / durations[i] ** order
                           - _at_zero(c[i + 1], order) / durations[i + 1] ** order)
        return np.asarray(out)

    unknowns = 2 * (m - 1)
    if unknowns == 0:
        return segments(np.zeros(0))
    offset = mismatch(np.zeros(unknowns))
    matrix = np.column_stack([mismatch(unit) - offset for unit in np.eye(unknowns)])  # mismatch is affine
    return segments(np.linalg.solve(matrix, -offset))


def _joint_pieces(start: float, positions: np.ndarray, moves: np.ndarray, dwells: np.ndarray, profile: str,
                  sample_time: float) -> list[_Piece]:
    """One joint's motion as pieces: moves through the waypoints, a stop wherever it dwells (with
    ``quintic`` at every waypoint), a hold through each dwell and after the last waypoint."""
    pieces: list[_Piece] = []
    t = 0.0
    group = [start]  # positions of the moves since the last stop
    durations: list[float] = []
    group_t0 = 0.0
    last = len(positions) - 1
    for k, (p, move, dwell) in enumerate(zip(positions, moves, dwells)):
        group.append(float(p))
        durations.append(float(move))
        t = t + move
        if profile == "minimum-jerk" and dwell == 0.0 and k != last:
            continue  # a via point: the motion goes on through it
        t_seg = group_t0
        for c, duration in zip(_through(np.asarray(group), np.asarray(durations)), durations):
            pieces.append(_Piece(first_sample_at(t_seg, sample_time), t_seg, duration, c))
            t_seg = t_seg + duration
        pieces.append(_Piece(first_sample_at(t, sample_time), t, 0.0, np.array([float(p)])))
        t = t + dwell
        group, durations, group_t0 = [float(p)], [], t
    return pieces


def _evaluate(pieces: list[_Piece], times: np.ndarray) -> tuple[np.ndarray, ...]:
    """q, qdot, qddot of one joint on the grid: each sample from its piece's polynomial (a later
    piece starting at the same sample wins), holds exactly at their position and at rest."""
    q, qd, qdd = (np.zeros(len(times)) for _ in range(3))
    firsts = np.array([p.first for p in pieces])
    which = np.searchsorted(firsts, np.arange(len(times)), side="right") - 1
    for index in np.unique(which):
        piece, at = pieces[index], which == index
        if piece.duration == 0.0:
            q[at] = piece.coefficients[0]
            continue
        s = np.clip((times[at] - piece.t0) / piece.duration, 0.0, 1.0)
        c = piece.coefficients
        q[at] = np.polynomial.polynomial.polyval(s, c)
        qd[at] = np.polynomial.polynomial.polyval(s, _derivative(c)) / piece.duration
        qdd[at] = np.polynomial.polynomial.polyval(s, _derivative(_derivative(c))) / piece.duration**2
    return q, qd, qdd


def point_to_point(
    sample_time: float,
    duration: float,
    start: list[float],
    positions: list[list[float]],
    moves: list[list[float]],
    dwells: list[list[float]],
    profile: str = "quintic",
) -> Reference:
    """A task of waypoints: each joint starts at ``start`` at rest, moves to waypoint k's position
    in ``moves[k]`` s and dwells there ``dwells[k]`` s, each joint on its own times (the same
    times on every joint move them together), and holds its last waypoint to the end of the pass.

    ``quintic``: every waypoint is reached at rest, each move the rest-to-rest quintic
    10s^3 - 15s^4 + 6s^5, which is also the minimum-jerk rest-to-rest move. ``minimum-jerk``:
    the minimum-jerk motion through the waypoints, stopping only where a joint dwells and at the
    last one; where every waypoint has a dwell it is the same motion as ``quintic``. Either way
    each joint is at rest (velocity and acceleration exactly zero) at the pass's first sample,
    through every dwell and from its last waypoint on, and the pass must end after that."""
    if profile not in PROFILES:
        raise TrajectoryError(f"reference: profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    times = sample_grid(sample_time, duration)
    p, mv, dw = (np.asarray(x, dtype=float) for x in (positions, moves, dwells))
    n = len(start)
    if p.ndim != 2 or p.shape[0] < 1 or not (p.shape == mv.shape == dw.shape) or p.shape[1] != n:
        raise TrajectoryError(f"reference: waypoints need a position, move and dwell per joint ({n}) each")
    if not np.all(np.isfinite(p)) or not np.all(np.isfinite(mv)) or not np.all(np.isfinite(dw)):
        raise TrajectoryError("reference: waypoints must be finite")
    if np.any(mv < sample_time) or np.any(dw < 0):
        raise TrajectoryError(f"reference: every move must take at least a sample ({sample_time} s), every dwell >= 0")
    ends = task_ends(mv, dw)
    last = len(times) - 1
    if first_sample_at(float(np.max(ends)), sample_time) > last:
        raise TrajectoryError(f"reference: the waypoints take {np.max(ends):g} s, the pass's last sample is at "
                              f"{last * sample_time:g} s")
    columns = [_evaluate(_joint_pieces(float(start[j]), p[:, j], mv[:, j], dw[:, j], profile, sample_time), times)
               for j in range(n)]
    q, qd, qdd = (np.column_stack([c[i] for c in columns]) for i in range(3))
    return Reference(sample_time, q, qd, qdd)
