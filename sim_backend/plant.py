"""The in-process plant: the arm of railc_hil.model under ZOH torque, integrated by RK4.

The torque written in a sample is held for the whole sample (zero-order hold, as a drive
does); ``cycle`` advances the plant one sample with ``substeps`` fixed-step RK4 steps.
Friction and the external disturbance act inside the integration, as physical forces do.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

from mypy_extensions import mypyc_attr

from railc_hil.hal.axes import AxisFault, AxisGroup, AxisState, AxisStatus, CommandMode
from railc_hil.hal.description import EmulatorInfo
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.registry import BackendError, Emulator, validated_settings
from railc_hil.model.disturbance import Disturbance
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator, Vector
from railc_hil.model.plant_spec import PlantSpec, Scenario
from sim_backend.sim_options import Fault, SimSettings

_new_state = tuple.__new__

# Bisections that locate a velocity sign change inside an RK4 step: the crossing time to
# h / 2**30 (1e-12 s at 1 ms), so the velocity set to zero there is off by ~1e-11 rad/s.
CROSSING_BISECTIONS = 30
# Reversals located in one step; the rest of the step then keeps its start's directions.
MAX_CROSSINGS = 8


def _rk4(rate: Callable[[list[float], Vector], list[float]], x: list[float],
         inputs: tuple[Vector, Vector, Vector], h: float) -> list[float]:
    """One classical RK4 step of length h from x; inputs: u at the step's start, middle, end."""
    u0, um, u1 = inputs
    half = 0.5 * h
    k6 = h / 6.0
    d1 = rate(x, u0)
    d2 = rate([a + half * b for a, b in zip(x, d1)], um)
    d3 = rate([a + half * b for a, b in zip(x, d2)], um)
    d4 = rate([a + h * b for a, b in zip(x, d3)], u1)
    return [a + k6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, d1, d2, d3, d4)]


def _held(accel: Callable[[Vector, Vector, Vector], list[float]], q: Vector, v: Vector, f: list[float],
          held: list[int]) -> list[float]:
    """The acceleration with the joints ``held`` stuck: each one's friction is the force that keeps
    its acceleration at zero (force is linear in acceleration, qdd = D^-1 (f - C v - G), so a unit
    force on a held joint gives its column of D^-1, and the holding forces solve the held joints'
    rows: a principal block of D^-1, positive definite, eliminated without pivoting)."""
    a0 = accel(q, v, f)
    columns = []
    for j in held:
        pushed = list(f)
        pushed[j] += 1.0
        columns.append([b - a for a, b in zip(a0, accel(q, v, pushed))])
    k = len(held)
    m = [[columns[c][r] for c in range(k)] + [-a0[r]] for r in held]  # [M_SS | -a0_S]
    for i in range(k):
        for r in range(i + 1, k):
            ratio = m[r][i] / m[i][i]
            m[r] = [a - ratio * b for a, b in zip(m[r], m[i])]
    x = [0.0] * k
    for i in range(k - 1, -1, -1):
        x[i] = (m[i][k] - sum(m[i][c] * x[c] for c in range(i + 1, k))) / m[i][i]
    a = list(a0)
    for c in range(k):
        a = [p + x[c] * g for p, g in zip(a, columns[c])]
    for j in held:
        a[j] = 0.0
    return a


class _CoulombStep:
    """One RK4 step of the plant with viscous + Coulomb friction, across velocity reversals,
    with stiction.

    Within a segment each joint's Coulomb force has a fixed sign s_j: the sign of its velocity
    at the segment's start, or, for a joint at rest, the direction it accelerates in with the
    friction opposing that direction (Karnopp): +1 if it accelerates forwards against +c_j, -1 if
    backwards against -c_j. A joint at rest that does neither sticks (s_j = 0): it is held at
    zero velocity and acceleration by a friction force that is whatever that takes (at most c_j
    either way, or it would have moved), until a later step's start finds the force it would need
    above c_j and it breaks away. A real joint sticks so; without it a joint whose torque cannot
    move it would chatter about zero at the step's scale, and the sampled state would depend on
    that chatter (docs/model.md).
    """

    def __init__(self, n: int, accel: Callable[[Vector, Vector, Vector], list[float]],
                 friction: ViscousCoulombFriction) -> None:
        self.n, self.accel, self.friction = n, accel, friction
        self.viscous, self.coulomb = friction.viscous, friction.coulomb
        self._rates: dict[tuple[float, ...], Callable[[list[float], Vector], list[float]]] = {}

    def rate(self, signs: tuple[float, ...]) -> Callable[[list[float], Vector], list[float]]:
        """dx/dt with the Coulomb signs fixed, 0 for a held joint; made once per sign pattern
        (a step asks for the same few patterns again and again)."""
        cached = self._rates.get(signs)
        if cached is None:
            cached = self._rates[signs] = self._make_rate(signs)
        return cached

    def _make_rate(self, signs: tuple[float, ...]) -> Callable[[list[float], Vector], list[float]]:
        n, accel, viscous = self.n, self.accel, self.viscous
        forces = [c if g > 0.0 else (-c if g < 0.0 else 0.0) for c, g in zip(self.coulomb, signs)]
        held = [j for j, g in enumerate(signs) if g == 0.0]
        if held:

            def holding(x: list[float], u: Vector) -> list[float]:
                v = x[n:]
                f = [e - b * w - k for e, b, w, k in zip(u, viscous, v, forces)]
                return v + _held(accel, x[:n], v, f, held)

            return holding

        def moving(x: list[float], u: Vector) -> list[float]:
            v = x[n:]
            return v + accel(x[:n], v, [e - b * w - k for e, b, w, k in zip(u, viscous, v, forces)])

        return moving

    def directions(self, x: list[float], u0: Vector) -> tuple[float, ...]:
        """The Coulomb sign of each joint for the next segment, 0 for a joint that sticks.

        Joints at rest are decided in turn given the others' current decision (at first: those
        at rest held), and again until no decision changes (at most n rounds): a joint that
        starts to move changes what its neighbours need to be held, and may tear them loose."""
        n = self.n
        moving = tuple([1.0 if w > 0.0 else (-1.0 if w < 0.0 else 0.0) for w in x[n:]])
        if 0.0 not in moving:
            return moving  # every joint moving: the common case, one comprehension
        s = list(moving)
        for _ in range(n):
            before = tuple(s)
            for j in range(n):
                if moving[j] == 0.0:
                    s[j] = 1.0
                    if self.rate(tuple(s))(x, u0)[n + j] > 0.0:
                        continue
                    s[j] = -1.0
                    if self.rate(tuple(s))(x, u0)[n + j] < 0.0:
                        continue
                    s[j] = 0.0
            if tuple(s) == before:
                break
        return tuple(s)

    def __call__(self, x: list[float], t: float, h: float,
                 stage_inputs: Callable[[float, float], tuple[Vector, Vector, Vector]]) -> list[float]:
        """x after one step of length h from time t; stage_inputs(t, h): u at a step's start,
        middle and end."""
        n = self.n
        for _ in range(MAX_CROSSINGS):
            inputs = stage_inputs(t, h)
            s = self.directions(x, inputs[0])
            rate = self.rate(s)
            end = _rk4(rate, x, inputs, h)
            if not any(w * g < 0.0 for w, g in zip(end[n:], s)):
                return end
            lo, hi, at_lo, at_hi = 0.0, h, x, end  # a sign change in (lo, hi]
            for _ in range(CROSSING_BISECTIONS):
                mid = 0.5 * (lo + hi)
                y = _rk4(rate, x, stage_inputs(t, mid), mid)
                if any(w * g < 0.0 for w, g in zip(y[n:], s)):
                    hi, at_hi = mid, y
                else:
                    lo, at_lo = mid, y
            x = [0.0 if j >= n and at_hi[j] * s[j - n] < 0.0 else a for j, a in enumerate(at_lo)]
            t, h = t + lo, h - lo
        # as many reversals in one step as MAX_CROSSINGS (a joint turning about zero under a
        # torque at its band's edge): the rest of the step keeps the directions of its start
        inputs = stage_inputs(t, h)
        return _rk4(self.rate(self.directions(x, inputs[0])), x, inputs, h)


@mypyc_attr(allow_interpreted_subclasses=True)
class Plant:
    """State (q, qdot) of a manipulator with friction and disturbance, stepped under ZOH input.

    ``disturbance`` is all of it; ``acting`` the terms that act now (``act_in_pass``), None
    between passes and in a pass none of whose terms is switched on."""

    def __init__(
        self,
        model: Manipulator,
        friction: ViscousCoulombFriction | None,
        disturbance: Disturbance | None,
    ) -> None:
        self.model = model
        self.friction = friction
        self.disturbance = disturbance
        self.acting: Disturbance | None = None
        self._acting_for: tuple[Disturbance | None, int | None] = (None, None)  # what ``acting`` was made from
        self.t = 0.0
        self.q: tuple[float, ...] = (0.0,) * model.n
        self.qdot: tuple[float, ...] = (0.0,) * model.n
        self._coulomb: _CoulombStep | None = None  # made on the first step with friction

    @classmethod
    def from_spec(cls, spec: PlantSpec) -> Plant:
        return cls(spec.arm, spec.friction, spec.disturbance)

    def set_state(self, q: Vector, qdot: Vector, t: float = 0.0) -> None:
        self.q, self.qdot, self.t = tuple(q), tuple(qdot), t

    def act_in_pass(self, iteration: int | None) -> None:
        """From now on the disturbance's terms of pass ``iteration`` act (None: between passes,
        none). Cheap when nothing changed: the card emulator asks at every step."""
        d = self.disturbance
        if self._acting_for[0] is d and self._acting_for[1] == iteration:
            return
        self.acting = d.in_pass(iteration) if d is not None and iteration is not None else None
        self._acting_for = (d, iteration)

    def step(self, tau: Vector, dt: float, substeps: int) -> None:
        """Advance by dt with input tau held constant (classical RK4, ``substeps`` steps).

        The state is one list x = q + qdot, so each RK4 stage is one comprehension over 2n
        values rather than two over n (this function is most of the simulator's time). The
        external disturbance depends on time only, so it is taken off the input once per
        distinct stage time (three per step); viscous friction depends on the stage velocity.

        With friction, each RK4 step holds the Coulomb sign of every joint fixed (the
        direction it moves in at the step's start), so RK4 integrates a smooth field, and a
        velocity that changes sign inside the step ends a segment there: the crossing time
        is located by bisection, the joint's velocity set to zero, and the rest of the step
        integrated with the joint moving on or held (``_CoulombStep``). Evaluating the exact
        sign at the stages instead lets a sample-instant velocity of +eps or -eps flip the
        friction of a sixth of the step by 2c, a jump of the sampled state that the
        continuous plant does not have, and leaves a joint the friction can hold chattering.
        """
        n = self.model.n
        h = dt / substeps
        t = self.t
        x = [*self.q, *self.qdot]
        dist = self.acting
        friction = self.friction
        accel = self.model.acceleration

        def stage_inputs(t: float, h: float) -> tuple[Vector, Vector, Vector]:
            """u at a step's start, middle and end: tau less the disturbance at those times."""
            if dist is None:
                return tau, tau, tau
            u0, um, u1 = dist.subtract(tau, (t, t + 0.5 * h, t + h))
            return u0, um, u1

        if friction is None:

            def rate(x: list[float], u: Vector) -> list[float]:
                v = x[n:]
                return v + accel(x[:n], v, u)

            for _ in range(substeps):
                x = _rk4(rate, x, stage_inputs(t, h), h)
                t += h
        else:
            advance = self._coulomb
            if advance is None or advance.friction is not friction or advance.accel != accel:
                advance = self._coulomb = _CoulombStep(n, accel, friction)
            for _ in range(substeps):
                x = advance(x, t, h, stage_inputs)
                t += h
        self.q, self.qdot, self.t = tuple(x[:n]), tuple(x[n:]), t


@mypyc_attr(allow_interpreted_subclasses=True)
class EmulatedScenario:
    """Imperfections of the emulated measurement and reset ([plant.scenario]), seeded so a run
    is repeatable."""

    def __init__(self, cfg: Scenario, sample_time: float) -> None:
        self.cfg = cfg
        self.rng = random.Random(cfg.seed)
        self.sample_time = sample_time
        self._last_q: list[float] | None = None

    @property
    def measures_noise(self) -> bool:
        return self.cfg.position_noise > 0

    def start_pass(self) -> None:
        self._last_q = None

    def reset_offset(self, q: Vector) -> tuple[float, ...]:
        return tuple(x + self.rng.uniform(-b, b) for x, b in zip(q, self.cfg.reset_error))

    def disturbance_phase(self) -> float:
        return self.rng.uniform(0.0, 2 * math.pi) if self.cfg.random_disturbance_phase else 0.0

    def measure(self, q: Vector, qdot: Vector) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Noisy q; qdot as the backward difference of noisy q when so configured (the first
        sample of a pass has no predecessor and reports the true qdot)."""
        sigma = self.cfg.position_noise
        noisy = [x + self.rng.gauss(0.0, sigma) for x in q]
        if self.cfg.velocity_from_position and self._last_q is not None:
            measured_v = tuple((a - b) / self.sample_time for a, b in zip(noisy, self._last_q))
        else:
            measured_v = tuple(qdot)
        self._last_q = noisy
        return tuple(noisy), measured_v


@mypyc_attr(allow_interpreted_subclasses=True)
class PlantEmulator(AxisGroup):
    """The plant as an axis group in torque mode, stepped in lockstep by ``cycle``; being the
    emulator, it is its own EmulatorControl (``emulator``), with no wire in between."""

    command_mode = CommandMode.TORQUE

    def __init__(
        self,
        plant: Plant,
        sample_time: float,
        substeps: int = 1,
        faults: list[Fault] | None = None,
        scenario: EmulatedScenario | None = None,
    ) -> None:
        super().__init__()
        if substeps < 1:
            raise ValueError(f"sim backend: substeps must be >= 1, got {substeps}")
        for f in faults or []:
            if f.axis >= plant.model.n:
                raise BackendError(f"emulator.faults: axis {f.axis} does not exist ({plant.model.n} axes)")
        self.plant = plant
        self.n_axes = plant.model.n
        self.sample_time = sample_time
        self.substeps = substeps
        self.faults = list(faults or [])
        self.scenario = scenario
        self._base_disturbance = plant.disturbance
        self._pending: list[Fault] = []
        self._active: list[Fault] = []
        self._samples = 0
        self._tau: Vector = (0.0,) * self.n_axes
        self._zero: Vector = (0.0,) * self.n_axes
        self._ok = (AxisFault.NONE,) * self.n_axes
        self._placed = False  # the next cycle reports the placed state without a step
        self._set_enabled(False)

    # -- EmulatorControl -------------------------------------------------------------------
    @property
    def emulator(self) -> EmulatorControl:
        return self

    def start_pass(self, iteration: int) -> None:
        """Tick 0 of pass ``iteration``: pass time restarts at zero (the disturbance repeats per
        pass), faults of this pass count samples from here."""
        d = self._base_disturbance
        if self.scenario is not None:
            self.scenario.start_pass()
            if d is not None:
                self.plant.disturbance = d.shifted([self.scenario.disturbance_phase() for _ in range(d.sinusoids)])
        self.plant.act_in_pass(iteration)
        self.plant.t = 0.0
        self._samples = 0
        self._pending = [f for f in self.faults if f.iteration == iteration]
        self._active = []

    def end_pass(self) -> None:
        """The pass's injected faults end with it (the next reset must not feel them)."""
        self._pending = []
        self._active = []

    def place(self, q: Vector, qdot: Vector) -> bool:
        self.plant.set_state(q if self.scenario is None else self.scenario.reset_offset(q), qdot, 0.0)
        self._placed = True
        return True

    # -- AxisGroup ---------------------------------------------------------------------------
    def _hold(self) -> None:
        """Nothing: the plant does not move between cycles."""

    def _open(self) -> None:
        self._tau = (0.0,) * self.n_axes
        self._placed = False
        self._ok = (AxisFault.NONE,) * self.n_axes

    def _enable(self) -> None:
        self._set_enabled(True)

    def _disable(self) -> None:
        self._set_enabled(False)
        self._tau = (0.0,) * self.n_axes

    def _close(self) -> None:
        self._set_enabled(False)

    def _set_enabled(self, on: bool) -> None:
        self._enabled = on
        flags = AxisStatus.READY | (AxisStatus.ENABLED if on else AxisStatus.NONE)
        self._status = (flags,) * self.n_axes

    @property
    def enabled(self) -> bool:
        return self._enabled

    @property
    def torque(self) -> Vector:
        """The torque the plant is receiving now (zero unless enabled)."""
        return self._tau if self._enabled else (0.0,) * self.n_axes

    def _read(self) -> AxisState:
        p = self.plant
        if self._pending:  # a fault is active from the read of its sample on
            due = [f for f in self._pending if f.sample <= self._samples]
            self._active += due
            self._pending = [f for f in self._pending if f not in due]
        q_meas, qdot_meas = p.q, p.qdot
        if self.scenario is not None and self.scenario.measures_noise:
            q_meas, qdot_meas = self.scenario.measure(p.q, p.qdot)
        if not self._active:  # tuple.__new__ itself: a third of the NamedTuple's own __new__, every tick
            return _new_state(AxisState, (p.t, q_meas, qdot_meas, self._ok, self._status, True))
        q, faults, fresh = list(q_meas), list(self._ok), True
        for f in self._active:
            if f.kind == "nan-feedback":
                q[f.axis] = float("nan")
            elif f.kind == "stale-feedback":
                fresh = False
            elif f.kind == "drive-fault":
                faults[f.axis] |= AxisFault.DRIVE
        return AxisState(p.t, tuple(q), qdot_meas, tuple(faults), self._status, fresh)

    def _write(self, command: Vector) -> None:
        self._tau = command

    def _cycle(self) -> None:
        if self._placed:  # the synchronisation point after place(): nothing to step
            self._placed = False
            return
        tau = self._tau if self._enabled else self._zero
        if self._active:
            tau = list(tau)
            for f in self._active:
                if f.kind == "push":
                    tau[f.axis] += f.value
        self._samples += 1
        try:
            self.plant.step(tau, self.sample_time, self.substeps)
        except (ValueError, OverflowError, ZeroDivisionError):
            # the integration blew up (an unstable loop drove the state to inf): a real drive
            # would have tripped long before, so report a drive fault with no valid feedback
            nan = (float("nan"),) * self.n_axes
            self.plant.set_state(nan, nan, self.plant.t)
            self._ok = (AxisFault.DRIVE,) * self.n_axes


def create(info: EmulatorInfo[PlantSpec]) -> PlantEmulator:
    """Backend ``sim``: the plant the PlantSpec asks for ([plant] of the config), faults from [emulator]."""
    hardware, spec = info.hardware, info.plant
    if hardware.options:
        raise BackendError(f"backend.options: the sim backend takes none (its faults are [emulator]'s), got "
                           f"{', '.join(hardware.options)}")
    settings = validated_settings(SimSettings, info)
    if spec.arm.n != hardware.n_joints:
        raise BackendError(f"sim backend: the plant has {spec.arm.n} joints, the description {hardware.n_joints}")
    from sim_backend.native_build import NativeBuildError  # here: native_plant imports this module
    from sim_backend.native_plant import plant_for

    try:
        plant = plant_for(spec)
    except NativeBuildError as exc:
        raise BackendError(f"plant.integrator = 'native': {exc}") from exc
    scenario = EmulatedScenario(spec.scenario, hardware.sample_time) if not spec.scenario.is_ideal else None
    return PlantEmulator(plant, hardware.sample_time, spec.substeps, settings.faults, scenario)


EMULATOR = Emulator(create=create)  # entry point ``sim`` of railc_hil.emulators: the backend is the emulator
