"""Norm-optimal ILC (Amann, Owens, Rogers 1996) on the linearised sampled closed loop.

Every other law here corrects H with the error it sees; this one asks the controller's model
how the whole next pass will respond to a change of H and picks the change that minimises

    J = sum_k |z^{i+1}_k|_Q^2 + |H^{i+1}_k - H^i_k|_R^2,   z = e + lambda edot,

along the pass. The model is the sampled closed loop (arm, friction, the PD and the ZOH; in
velocity mode also the position-mode drive), linearised once along the reference:

    dx_{k+1} = A_k dx_k + B_k dH_k,   A_k = df/dx - df/dw [Kp Kd 0],   dz_k = -C dx_k,

with f one sample of the loop under a held input w (what the loop writes: PD + H, plus qdot_d
in velocity mode) and C = [I, lambda I, 0]. With z^{i+1} = z^i - C dx, J is a finite-horizon
LQ tracking problem: a Riccati recursion gives gains K_k, L_k and the closed-loop matrices F_k
once (they depend on model, reference, gains, Ts and the weights only, so they are cached);
each update is one backward costate pass and one forward state pass, O(N) and no N x N matrix:

    s_k = C' Q z^i_k + F_k' s_{k+1},   dH_k = -K_k dx_k + L_k s_{k+1},   dx_{k+1} = F_k dx_k + B_k L_k s_{k+1}

and H^{i+1} = H^i + gamma dH (gamma <= 1 trades speed for robustness to the model's error).

Why z = e + lambda edot and not e: a held input reaches q only through two integrations, so
e alone has a sampling zero near -1 and its last samples are nearly uncontrollable; adding
lambda edot moves that zero to (lambda - Ts/2) / (lambda + Ts/2), inside the unit circle, and
z -> 0 still drives e -> 0 (e = z low-passed by 1 / (1 + lambda s)). The velocity used is the
derivative of the zero-phase filtered e of the completed pass, never the differenced velocity
the loop measured (it carries the position noise divided by Ts).

This module imports nothing of the model: the loop comes as anything with the ``SampledLoop``
shape (railc_hil/model/sampled.py has the arm's).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np

from railc_hil.control.enhanced import gaussian_kernel, zero_phase
from railc_hil.control.laws import FIXED, LearningFailed, LearningLaw, PassRecord
from railc_hil.control.schedule import Gains

SOLUTION_FORMAT = "railc-hil-noilc/3"  # bump when the solution's content, layout or operating point changes


class SampledLoop(Protocol):
    """One loop period of the controller's model, for a batch of states."""

    n_axes: int
    n_state: int  # the first 2 n_axes entries of a state are q and qdot
    sample_time: float
    velocity_command: bool  # the loop adds qdot_d to the law's output

    def step(self, x: np.ndarray, w: np.ndarray, force: np.ndarray | None = None, regime: Any = None) -> np.ndarray:
        """(B, n_state) states, (B, n_axes) held inputs and extra joint forces that act as
        friction does -> the states one sample later; in a fixed friction ``regime`` (one of
        ``regime``'s, rows as the batch's) the model is smooth in x and w."""
        ...

    def regime(self, x: np.ndarray, w: np.ndarray, next_velocity: np.ndarray, still: np.ndarray | None = None) -> Any:
        """The friction regime of samples (x_k, w_k) whose velocity at the sample's end is
        ``next_velocity``: which way friction acts and which joints it holds, where ``still``
        allows (it has ``repeat(times)`` and ``rows(start, stop)``)."""
        ...

    def velocities(self, x: np.ndarray) -> np.ndarray:
        """The joint velocities (B, n_axes) of states (B, n_state)."""
        ...

    def operating_point(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (N, n_state) and held inputs (N, n_axes) that keep the model on the reference."""
        ...

    def identity(self) -> dict[str, Any]:
        """Everything ``step`` depends on, JSON-able (the cache key)."""
        ...


class SolutionCache(Protocol):
    """Where solved gains are kept across restarts (railc_hil.store.Store has this shape)."""

    def cache_get(self, key: str) -> bytes | None: ...

    def cache_put(self, key: str, kind: str, data: bytes) -> None: ...


@dataclass(frozen=True)
class NoilcSettings:
    """The weights of J: per axis on z and on the change of H; lambda (s) of z = e + lambda
    edot, and mu (s), a separate weight mu^2 Q on edot (0: none)."""

    q: tuple[float, ...]
    r: tuple[float, ...]
    z_lambda: float
    mu: float = 0.0

    def __post_init__(self) -> None:
        if len(self.q) != len(self.r) or min(self.q) <= 0 or min(self.r) <= 0:
            raise ValueError("noilc: q and r need one value > 0 per axis")
        if self.z_lambda < 0 or self.mu < 0:
            raise ValueError("noilc: lambda and mu must be >= 0")

    def weight(self) -> np.ndarray:
        """W with |z|_Q^2 + mu^2 |edot|_Q^2 = [e; edot]' W [e; edot]."""
        q, lam = np.diag(self.q), self.z_lambda
        return np.block([[q, lam * q], [lam * q, (lam**2 + self.mu**2) * q]])


@dataclass(frozen=True)
class NoilcSolution:
    """The Riccati solution along one reference: everything an update needs, (N, ...) arrays.

    ``f`` = A - B K (N, nx, nx), ``k`` (N, n, nx), ``l`` = (R + B'PB)^-1 B' (N, n, nx),
    ``bl`` = B L (N, nx, nx), ``ctw`` = C'W (nx, 2n) with C the (q, qdot) rows of the state and W
    the weight on (e, edot) (``NoilcSettings.weight``); and the loop itself for the friction
    correction: ``a`` (N, nx, nx) and ``bd`` (N, nx, n), the response to a joint force. Row N-1
    of the gains is unused (its input acts after the pass) and holds zeros."""

    f: np.ndarray
    k: np.ndarray
    l: np.ndarray  # noqa: E741 (the textbook's name)
    bl: np.ndarray
    ctw: np.ndarray
    a: np.ndarray
    bd: np.ndarray

    ARRAYS: ClassVar[tuple[str, ...]] = ("f", "k", "l", "bl", "ctw", "a", "bd")

    @property
    def n_samples(self) -> int:
        return self.f.shape[0]

    def to_bytes(self) -> bytes:
        """NPZ bytes (numpy.savez, no pickle), the form the store keeps."""
        out = io.BytesIO()
        np.savez(out, format=np.array(SOLUTION_FORMAT), **{name: getattr(self, name) for name in self.ARRAYS})
        return out.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> NoilcSolution:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            if str(npz["format"]) != SOLUTION_FORMAT:
                raise ValueError(f"noilc: cached solution has format {npz['format']}, expected {SOLUTION_FORMAT}")
            return cls(**{name: npz[name] for name in cls.ARRAYS})


# -- linearisation and Riccati --------------------------------------------------------------------


LINEARISE_BLOCK = 2048  # samples linearised per batched call: bounds the probes' memory at any pass length


def linearise(
    loop: SampledLoop, x_op: np.ndarray, w_op: np.ndarray, still: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A_k = df/dx, B_k = df/dw and Bd_k = df/d(joint force) of one loop sample at
    (x_op[k], w_op[k]) for every k, by central differences, in the friction regime of the
    operating point (each stage's Coulomb sign held, joints at rest in their band held): a
    sign is never differentiated across zero. Steps: 1e-6 on states; 1e-4 of the input's size
    (at least 1e-4) on inputs and forces, large enough that their tiny position response
    stays clear of rounding. Batched in blocks of LINEARISE_BLOCK samples. ``still`` (N, n):
    where a joint may be held (a measured pass's stillness); None: wherever the model holds it."""
    n_samples, nx = x_op.shape
    nu = w_op.shape[1]
    velocity = loop.velocities(x_op)
    regime = loop.regime(x_op, w_op, np.vstack([velocity[1:], velocity[-1:]]), still)
    n_probe = nx + 2 * nu  # probe j moves one entry of (x, w, force)
    steps = np.concatenate([np.full(nx, 1e-6), np.full(2 * nu, 1e-4 * max(1.0, float(np.max(np.abs(w_op)))))])
    moves = np.diag(steps)
    moves = np.concatenate([moves, -moves])  # (2 n_probe, nx + 2 nu): every probe up, then down
    jac = np.empty((n_samples, nx, n_probe))
    for start in range(0, n_samples, LINEARISE_BLOCK):
        stop = min(start + LINEARISE_BLOCK, n_samples)
        x = (x_op[start:stop, None, :] + moves[None, :, :nx]).reshape(-1, nx)
        w = (w_op[start:stop, None, :] + moves[None, :, nx : nx + nu]).reshape(-1, nu)
        force = np.tile(moves[:, nx + nu :], (stop - start, 1))
        out = loop.step(x, w, force, regime.rows(start, stop).repeat(2 * n_probe))
        out = out.reshape(stop - start, 2 * n_probe, nx)
        jac[start:stop] = ((out[:, :n_probe] - out[:, n_probe:]) / (2 * steps[None, :, None])).transpose(0, 2, 1)
    # copies, so the solution that keeps b and bd does not keep the whole Jacobian alive
    return jac[:, :, :nx].copy(), jac[:, :, nx : nx + nu].copy(), jac[:, :, nx + nu :].copy()


def closed_loop(a: np.ndarray, b: np.ndarray, kp: Gains, kd: Gains) -> np.ndarray:
    """A of the loop with its PD: w = Kp e + Kd edot + H and e = q_d - q, so dw = -Kp dq - Kd dqdot + dH."""
    n = b.shape[2]
    pd = np.zeros((n, a.shape[1]))
    pd[:, :n] = np.diag(kp)
    pd[:, n : 2 * n] = np.diag(kd)
    return a - b @ pd


def output_matrix(n_axes: int, n_state: int) -> np.ndarray:
    """C with d(e, edot) = -C dx: the (q, qdot) rows of the state."""
    return np.eye(2 * n_axes, n_state)


def riccati(a: np.ndarray, b: np.ndarray, bd: np.ndarray, settings: NoilcSettings) -> NoilcSolution:
    """The backward Riccati recursion of the LQ tracking problem (module docstring), once;
    ``a`` is the closed loop's, ``bd`` is kept for the friction correction."""
    n_samples, nx, _ = a.shape
    nu = b.shape[2]
    c = output_matrix(nu, nx)
    ctw = c.T @ settings.weight()
    ctwc = ctw @ c
    r = np.diag(settings.r)
    f, k, l = np.zeros_like(a), np.zeros((n_samples, nu, nx)), np.zeros((n_samples, nu, nx))  # noqa: E741
    p = ctwc.copy()
    with np.errstate(over="ignore", invalid="ignore"):  # judged once, below
        for i in range(n_samples - 2, -1, -1):
            ai, bi = a[i], b[i]
            btp = bi.T @ p
            m = r + btp @ bi
            k[i] = np.linalg.solve(m, btp @ ai)
            l[i] = np.linalg.solve(m, bi.T)
            f[i] = ai - bi @ k[i]
            p = ctwc + ai.T @ p @ f[i]
            p = 0.5 * (p + p.T)
    if not (np.isfinite(k).all() and np.isfinite(l).all()):
        # a loop linearised at absurd gains overflows; a solution of NaNs must neither run nor
        # be cached in the store
        raise LearningFailed("the Riccati recursion overflowed: the gains are far outside what the model's "
                             "sampled loop can take (see docs/gain-bound.md)")
    return NoilcSolution(f, k, l, b @ l, ctw, a, bd)


@dataclass(frozen=True)
class Problem:
    """What a solution is solved from: the model's sampled loop, the reference it is
    linearised along (N, n arrays), the PD gains and the weights."""

    loop: SampledLoop
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    kp: Gains
    kd: Gains
    settings: NoilcSettings

    def solve(self, still: np.ndarray | None = None) -> NoilcSolution:
        """Linearise the closed loop along the reference (joints held only where ``still``
        allows, if given) and solve the Riccati recursion."""
        x_op, w_op = self.loop.operating_point(self.q, self.qdot, self.qddot)
        a, b, bd = linearise(self.loop, x_op, w_op, still)
        return riccati(closed_loop(a, b, self.kp, self.kd), b, bd, self.settings)

    def key(self, still: np.ndarray | None = None) -> str:
        """SHA-256 of everything the solution depends on: a changed model, reference, gain, Ts,
        weight or stillness gives a new key, so a cached solution can never be used for another
        loop."""
        h = hashlib.sha256()
        s = self.settings
        what = {"format": SOLUTION_FORMAT, "loop": self.loop.identity(), "kp": list(map(float, self.kp)),
                "kd": list(map(float, self.kd)), "q": list(s.q), "r": list(s.r), "z_lambda": s.z_lambda, "mu": s.mu,
                "still": None if still is None else list(still.shape)}
        h.update(json.dumps(what, sort_keys=True).encode())
        for array in (self.q, self.qdot, self.qddot):
            h.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
        if still is not None:
            h.update(np.packbits(still).tobytes())
        return h.hexdigest()


def working_bytes(n_state: int, n_axes: int) -> int:
    """Bytes per sample the law holds at its peak: the solution (f, a, B L of n_state^2 floats,
    K, L, Bd of n_state n_axes) once more for what building and updating it take beside it
    (the Jacobian, the recurrences' transition products). Measured: 1.65 KB a sample more than
    RAILC's run at N = 150 000 in torque mode (peak resident memory of `railc-hil run`), where
    this declares 2.6 KB; railc_hil/app/limits_check.py counts it against the pass's budget."""
    return 2 * 8 * (3 * n_state * n_state + 3 * n_state * n_axes)


CACHED_SAMPLES = 100_000  # solutions of longer passes are solved at each start instead: their bytes would
# double the law's memory at its peak (a solution is about 1.3 KB a sample in torque mode)


def cached_solve(cache: SolutionCache | None, problem: Problem, still: np.ndarray | None = None) -> NoilcSolution:
    """``problem.solve``, through ``cache`` when there is one (and the pass is at most
    CACHED_SAMPLES long): loaded if its key is there, else solved and put."""
    if cache is None or len(problem.q) > CACHED_SAMPLES:
        return problem.solve(still)
    key = problem.key(still)
    data = cache.cache_get(key)
    if data is not None:
        return NoilcSolution.from_bytes(data)
    solution = problem.solve(still)
    cache.cache_put(key, "noilc", solution.to_bytes())
    return solution


# -- the update -----------------------------------------------------------------------------------


def linear_recurrence(m: np.ndarray, g: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
    """x (N, n) with x_0 = x0 (default 0) and x_{k+1} = m_k x_k + g_k, from m (N-1, n, n), g (N-1, n).

    Every update is such a recurrence, and N Python steps of a 6 x 6 product cost ~15 ms. So in
    blocks of b ~ sqrt(N) steps: all blocks run side by side from a zero state, keeping their
    transition products, then one pass over the blocks joins them. 2 sqrt(N) vectorised steps,
    the same arithmetic up to rounding (the blocks' products of stable closed-loop matrices)."""
    steps, n = g.shape
    b = max(1, math.isqrt(steps))
    blocks = -(-steps // b)
    pad = blocks * b - steps  # identity steps with no input at the end
    m = np.concatenate([m, np.broadcast_to(np.eye(n), (pad, n, n))]).reshape(blocks, b, n, n)
    g = np.concatenate([g, np.zeros((pad, n))]).reshape(blocks, b, n)
    z = np.zeros((blocks, b + 1, n))  # each block's states from a zero start
    phi = np.empty((blocks, b + 1, n, n))  # and its transition from the block's start
    phi[:, 0] = np.eye(n)
    for j in range(b):
        z[:, j + 1] = np.einsum("bik,bk->bi", m[:, j], z[:, j]) + g[:, j]
        phi[:, j + 1] = m[:, j] @ phi[:, j]
    starts = np.empty((blocks + 1, n))
    starts[0] = 0.0 if x0 is None else x0
    for i in range(blocks):
        starts[i + 1] = phi[i, b] @ starts[i] + z[i, b]
    x = z[:, :b] + np.einsum("bjik,bk->bji", phi[:, :b], starts[:-1])
    return np.concatenate([x.reshape(-1, n), starts[-1:]])[: steps + 1]


def optimal_change(solution: NoilcSolution, y: np.ndarray) -> np.ndarray:
    """dH minimising |y - C dx|_W^2 + |dH|_R^2 over the pass, y = (e, edot) (N, 2n): the costate
    backward, the state forward."""
    c = y @ solution.ctw.T  # (N, nx): C'W y_k
    # s_{N-1} = c_{N-1}, s_k = c_k + F_k' s_{k+1}: in reversed time a recurrence from c_{N-1}
    s = linear_recurrence(solution.f[-2::-1].transpose(0, 2, 1), c[-2::-1], c[-1])[::-1]
    drive = np.einsum("kij,kj->ki", solution.bl[:-1], s[1:])  # B_k L_k s_{k+1}
    x = linear_recurrence(solution.f[:-1], drive)
    dh = np.zeros((solution.n_samples, solution.k.shape[1]))
    dh[:-1] = np.einsum("kij,kj->ki", solution.l[:-1], s[1:]) - np.einsum("kij,kj->ki", solution.k[:-1], x[:-1])
    return dh


@dataclass(frozen=True)
class CoulombCorrection:
    """The Coulomb friction the model expects, for the correction of ``corrected``: its
    coefficients (N·m or N per axis), the reference velocity (N, n) and the width (rad/s or
    m/s) of the smoothed sign it is evaluated with.

    Only about the reference's reversals and where it rests: at a reversal that comes a little
    early or late in a pass a 2c friction step moves, which the next pass does not repeat; a
    joint the reference holds still that something pushed met a friction the next, learned
    pass will not have. Where the reference leaves or reaches rest it does not reverse, a
    joint's friction is c as soon as it moves, and the smoothed sign's slope c / width at slow
    speeds would read every small velocity difference of a joint starting off as a large
    friction change (measured: on a rest-to-rest task it made the learning grow from 1e-6 to
    5e-5 in three passes)."""

    coulomb: tuple[float, ...]
    reference_velocity: np.ndarray
    width: float
    reversals: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.width > 0:
            raise ValueError(f"noilc: coulomb_width must be > 0, got {self.width}")
        near = reversal_neighbourhoods(self.reference_velocity, 3 * self.width)
        object.__setattr__(self, "reversals", near | reference_at_rest(self.reference_velocity))

    def change(self, velocity: np.ndarray) -> np.ndarray:
        """Friction at the pass's velocity less friction at the reference's, (N, n), about the
        reference's reversals and rests (zero elsewhere)."""
        c, w = np.asarray(self.coulomb), self.width
        return np.where(self.reversals, c * (np.tanh(velocity / w) - np.tanh(self.reference_velocity / w)), 0.0)


def reversal_neighbourhoods(velocity: np.ndarray, slow: float) -> np.ndarray:
    """(N, n): the samples slower than ``slow`` around each place the velocity changes sign
    from one sample to the next without resting in between."""
    crossing = velocity[:-1] * velocity[1:] < 0
    near = np.zeros(velocity.shape, dtype=bool)
    slow_samples = np.abs(velocity) < slow
    for j in range(velocity.shape[1]):
        for k in np.flatnonzero(crossing[:, j]):
            lo, hi = k, k + 1
            while lo > 0 and slow_samples[lo - 1, j]:
                lo -= 1
            while hi < len(velocity) - 1 and slow_samples[hi + 1, j]:
                hi += 1
            near[lo : hi + 1, j] = True
    return near


def response(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """States (N, nx) of dx_{k+1} = A_k dx_k + B_k u_k from dx_0 = 0."""
    return linear_recurrence(a[:-1], np.einsum("kij,kj->ki", b[:-1], u[:-1]))


def corrected(solution: NoilcSolution, y: np.ndarray, friction_change: np.ndarray) -> np.ndarray:
    """y = (e, edot) as it would have been had the pass met the friction of the linearisation's operating
    point: the pass's own Coulomb pattern (which the next, closer pass will not repeat) is
    taken out through the linear loop. A reversal that came early or late in this pass made a
    friction step the model's linearisation cannot see; left in y, the update would correct for
    a step that the next pass does not have."""
    x = response(solution.a, solution.bd, friction_change)
    return y + x[:, : y.shape[1]]


RESOLVE_SHARE = 0.01  # of the held samples that must change before the loop is linearised again


def reference_at_rest(qdot: np.ndarray) -> np.ndarray:
    """(N, n): samples over which the reference holds a joint still (at rest at both ends),
    the only places a joint may be held by its friction in the linearisation."""
    scale = np.max(np.abs(qdot), axis=0)
    rest = np.abs(qdot) <= 1e-9 * scale
    return rest & np.vstack([rest[1:], rest[-1:]])


def measured_still(q: np.ndarray, band: np.ndarray) -> np.ndarray:
    """(N, n): samples over which a measured joint did not move by more than ``band`` (per axis;
    0: not at all, as a held joint of the emulator or a quantised encoder that reads one count)."""
    moved = np.abs(np.diff(q, axis=0)) > band
    return ~np.vstack([moved, moved[-1:]])


class NoIlc(LearningLaw):
    """Norm-optimal ILC with a learning gain gamma (module docstring); the gains stay constant.

    Given the ``problem`` it was solved from (and the store's ``cache``), it re-linearises
    where the pass that ran disagrees with the model about which joints were held: the
    reference holds a joint still over a dwell, and the linearisation holds it there (no gain
    to its torque), unless the measured pass shows it moving (a disturbance pushed it out of
    its friction band), where the update must be able to push back."""

    name = "noilc"
    gain_name = "gamma"

    def __init__(
        self, n_samples: int, kp: Gains, kd: Gains, solution: NoilcSolution, gamma: float, sample_time: float,
        velocity_cutoff: float, coulomb: CoulombCorrection | None = None, problem: Problem | None = None,
        cache: SolutionCache | None = None, rest_velocity: Gains | None = None,
    ) -> None:
        if solution.n_samples != n_samples:
            raise ValueError(f"noilc: solution has {solution.n_samples} samples, the pass {n_samples}")
        if not 0 < gamma <= 2:
            raise ValueError(f"noilc: gamma must be in (0, 2], got {gamma}")
        if velocity_cutoff < 0 or velocity_cutoff >= 0.5 / sample_time:
            raise ValueError(f"noilc: velocity_cutoff must be in [0, Nyquist {0.5 / sample_time:g} Hz), "
                             f"got {velocity_cutoff}")
        self.solution, self.gamma, self.sample_time, self.coulomb = solution, gamma, sample_time, coulomb
        self.kernel = gaussian_kernel(velocity_cutoff, sample_time) if velocity_cutoff > 0 else None
        self.problem, self.cache = problem, cache
        self.rest = None if problem is None else reference_at_rest(problem.qdot)
        # a joint that moved less than this over a sample counts as held there
        slow = np.full(len(kp), 1e-4) if rest_velocity is None else np.asarray(rest_velocity, float)
        self.band = slow * sample_time
        self.still: np.ndarray | None = None  # the stillness the solution was linearised with (None: the model's)
        self.relinearised = 0  # passes after which the solution was solved again
        super().__init__(n_samples, kp, kd, FIXED)

    def _follow_the_pass(self, record: PassRecord) -> None:
        """Re-solve when the joints the pass held differ from those the solution holds (by more
        than RESOLVE_SHARE of the held samples: a sample more or less of a long dwell changes
        nothing the update needs)."""
        if self.problem is None or record.q is None or self.rest is None:
            return
        still = measured_still(record.q, self.band) & self.rest
        current = self.rest if self.still is None else self.still
        if (still != current).sum() <= RESOLVE_SHARE * max(current.sum(), still.sum()):
            return
        self.solution = cached_solve(self.cache, self.problem, still)
        self.still = still
        self.relinearised += 1

    def use_solution(self, problem: Problem, solution: NoilcSolution, coulomb: CoulombCorrection | None) -> None:
        """Learn from the next update on with another linearisation (a model re-fitted between
        passes: railc_hil/app/refit.py) and its Coulomb correction; the stillness is the new
        model's until a pass shows otherwise."""
        if solution.n_samples != self.solution.n_samples:
            raise ValueError(f"noilc: solution has {solution.n_samples} samples, the pass {self.solution.n_samples}")
        self.problem, self.solution, self.coulomb, self.still = problem, solution, coulomb, None

    def _next_profile(self, record: PassRecord) -> np.ndarray:
        self._follow_the_pass(record)
        e = record.e if self.kernel is None else zero_phase(record.e, self.kernel)
        edot = np.gradient(e, self.sample_time, axis=0)
        y = np.hstack([e, edot])
        if self.coulomb is not None:
            y = corrected(self.solution, y, self.coulomb.change(self.coulomb.reference_velocity - edot))
        return self.feedforward + self.gamma * optimal_change(self.solution, y)
