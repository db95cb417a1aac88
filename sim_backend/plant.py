"""The in-process plant: the arm of railc_hil.model under ZOH torque, integrated by RK4.

The torque written in a sample is held for the whole sample (zero-order hold, as a drive
does); ``cycle`` advances the plant one sample with ``substeps`` fixed-step RK4 steps.
Friction and the external disturbance act inside the integration, as physical forces do.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from railc_hil.hal.axes import AxisFault, AxisGroup, AxisState, AxisStatus, CommandMode
from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.registry import BackendError, validated_options
from railc_hil.model.disturbance import SinusoidalDisturbance
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator, Vector
from railc_hil.model.plant_spec import PlantSpec, Scenario


class Plant:
    """State (q, qdot) of a manipulator with friction and disturbance, stepped under ZOH input."""

    def __init__(
        self,
        model: Manipulator,
        friction: ViscousCoulombFriction | None,
        disturbance: SinusoidalDisturbance | None,
    ) -> None:
        self.model = model
        self.friction = friction
        self.disturbance = disturbance
        self.disturbance_on = False
        self.t = 0.0
        self.q: Vector = (0.0,) * model.n
        self.qdot: Vector = (0.0,) * model.n

    @classmethod
    def from_spec(cls, spec: PlantSpec) -> Plant:
        return cls(spec.arm, spec.friction, spec.disturbance)

    def set_state(self, q: Vector, qdot: Vector, t: float = 0.0) -> None:
        self.q, self.qdot, self.t = tuple(q), tuple(qdot), t

    def step(self, tau: Vector, dt: float, substeps: int) -> None:
        """Advance by dt with input tau held constant (classical RK4, ``substeps`` steps).

        The state is one list x = q + qdot, so each RK4 stage is one comprehension over 2n
        values rather than two over n (this function is most of the simulator's time). The
        external disturbance depends on time only, so it is taken off the input once per
        distinct stage time (three per step); friction depends on the stage velocity.
        """
        n = self.model.n
        h = dt / substeps
        half = 0.5 * h
        k6 = h / 6.0
        t = self.t
        x = [*self.q, *self.qdot]
        accel = self.model.acceleration
        dist = self.disturbance if self.disturbance_on else None
        friction = self.friction

        if friction is None:

            def rate(x: list[float], u: Vector) -> list[float]:
                v = x[n:]
                return v + accel(x[:n], v, u)

        else:
            net = friction.subtract

            def rate(x: list[float], u: Vector) -> list[float]:
                v = x[n:]
                return v + accel(x[:n], v, net(u, v))

        for _ in range(substeps):
            if dist is None:
                u0 = um = u1 = tau
            else:
                u0, um, u1 = dist.subtract(tau, (t, t + half, t + h))
            d1 = rate(x, u0)
            d2 = rate([a + half * b for a, b in zip(x, d1)], um)
            d3 = rate([a + half * b for a, b in zip(x, d2)], um)
            d4 = rate([a + h * b for a, b in zip(x, d3)], u1)
            x = [a + k6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, d1, d2, d3, d4)]
            t += h
        self.q, self.qdot, self.t = tuple(x[:n]), tuple(x[n:]), t


class Fault(BaseModel):
    """A fault the emulator injects from sample ``sample`` of pass ``iteration`` on.

    nan-feedback: axis reads NaN; stale-feedback: samples are marked not fresh; drive-fault:
    the axis reports a drive fault; push: an external force ``value`` (N·m / N) acts on the axis.
    """

    model_config = ConfigDict(extra="forbid")
    kind: Literal["nan-feedback", "stale-feedback", "drive-fault", "push"]
    iteration: int = Field(ge=0)
    sample: int = Field(ge=0)
    axis: int = Field(ge=0, default=0)
    value: float = 0.0


class SimOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    faults: list[Fault] = []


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
                raise BackendError(f"backend.options.faults: axis {f.axis} does not exist ({plant.model.n} axes)")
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
        self.plant.disturbance_on = d is not None and d.active(iteration)
        if self.scenario is not None:
            self.scenario.start_pass()
            if d is not None:
                self.plant.disturbance = replace(d, phase=self.scenario.disturbance_phase())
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
        if not self._active:
            return AxisState(p.t, q_meas, qdot_meas, self._ok, self._status)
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


def create(info: HardwareInfo) -> PlantEmulator:
    """Entry point ``sim``: the plant the description's PlantSpec asks for ([plant] of the config)."""
    options = validated_options(SimOptions, info)
    spec: PlantSpec = info.plant
    if spec.arm.n != info.n_joints:
        raise BackendError(f"sim backend: the plant has {spec.arm.n} joints, the description {info.n_joints}")
    from sim_backend.native_build import NativeBuildError  # here: native_plant imports this module
    from sim_backend.native_plant import make_plant

    try:
        plant = make_plant(spec.integrator, spec.arm, spec.friction, spec.disturbance)
    except NativeBuildError as exc:
        raise BackendError(f"plant.integrator = 'native': {exc}") from exc
    scenario = EmulatedScenario(spec.scenario, info.sample_time) if not spec.scenario.is_ideal else None
    return PlantEmulator(plant, info.sample_time, spec.substeps, options.faults, scenario)
