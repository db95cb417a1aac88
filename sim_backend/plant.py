"""The in-process plant: the arm of railc_hil.model under ZOH torque, integrated by RK4.

The torque written in a sample is held for the whole sample (zero-order hold, as a drive
does); ``cycle`` advances the plant one sample with ``substeps`` fixed-step RK4 steps.
Friction and the external disturbance act inside the integration, as physical forces do.
"""

from __future__ import annotations

from railc_hil.assemble import make_arm, make_disturbance, make_friction
from railc_hil.axes import AxisFault, AxisGroup, AxisState, AxisStatus, CommandMode
from railc_hil.config import Config
from railc_hil.model.disturbance import SinusoidalDisturbance
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator, Vector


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
        net = self.friction.subtract if self.friction is not None else _no_friction

        def rate(x: list[float], u: Vector) -> list[float]:
            v = x[n:]
            return v + accel(x[:n], v, net(u, v))

        for _ in range(substeps):
            if dist is None:
                u0 = um = u1 = tau
            else:
                u0, um, u1 = dist.subtract(tau, t), dist.subtract(tau, t + half), dist.subtract(tau, t + h)
            d1 = rate(x, u0)
            d2 = rate([a + half * b for a, b in zip(x, d1)], um)
            d3 = rate([a + half * b for a, b in zip(x, d2)], um)
            d4 = rate([a + h * b for a, b in zip(x, d3)], u1)
            x = [a + k6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, d1, d2, d3, d4)]
            t += h
        self.q, self.qdot, self.t = tuple(x[:n]), tuple(x[n:]), t


def _no_friction(u: Vector, qdot: Vector) -> Vector:
    return u


class PlantEmulator(AxisGroup):
    """The plant as an axis group in torque mode, stepped in lockstep by ``cycle``."""

    command_mode = CommandMode.TORQUE

    def __init__(self, plant: Plant, sample_time: float, substeps: int = 1) -> None:
        super().__init__()
        if substeps < 1:
            raise ValueError(f"sim backend: substeps must be >= 1, got {substeps}")
        self.plant = plant
        self.n_axes = plant.model.n
        self.sample_time = sample_time
        self.substeps = substeps
        self._tau: Vector = (0.0,) * self.n_axes
        self._ok = (AxisFault.NONE,) * self.n_axes
        self._set_enabled(False)

    def prepare_pass(self, iteration: int) -> None:
        d = self.plant.disturbance
        self.plant.disturbance_on = d is not None and d.active(iteration)

    def ideal_reset(self, q: Vector, qdot: Vector) -> bool:
        self.plant.set_state(q, qdot, 0.0)
        self._ok = (AxisFault.NONE,) * self.n_axes
        return True

    def _open(self) -> None:
        self._tau = (0.0,) * self.n_axes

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

    def _read(self) -> AxisState:
        p = self.plant
        return AxisState(p.t, p.q, p.qdot, self._ok, self._status)

    def _write(self, command: Vector) -> None:
        self._tau = command

    def _cycle(self) -> None:
        tau = self._tau if self._enabled else (0.0,) * self.n_axes
        try:
            self.plant.step(tau, self.sample_time, self.substeps)
        except (ValueError, OverflowError, ZeroDivisionError):
            # the integration blew up (an unstable loop drove the state to inf): a real drive
            # would have tripped long before, so report a drive fault with no valid feedback
            nan = (float("nan"),) * self.n_axes
            self.plant.set_state(nan, nan, self.plant.t)
            self._ok = (AxisFault.DRIVE,) * self.n_axes


def create(config: Config) -> PlantEmulator:
    """Entry point ``sim``: the emulated de-icing arm described by the config's [plant]."""
    if config.backend.options:
        raise ValueError(f"backend.options: the sim backend takes none, got {sorted(config.backend.options)}")
    plant = Plant(make_arm(config), make_friction(config), make_disturbance(config))
    return PlantEmulator(plant, config.timing.sample_time, config.plant.substeps)
