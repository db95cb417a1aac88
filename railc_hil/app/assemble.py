"""Turn a validated config into the loop's parts (reference, law, limits) and the plant's
(arm, friction, disturbance), so every consumer builds them the same way."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from railc_hil.app import limits_check
from railc_hil.app.config import N_AXES, Config, ConfigError, CsvReference, SinusoidReference, StepReference
from railc_hil.control import trajectory
from railc_hil.control.enhanced import EnhancedRailc
from railc_hil.control.guard import DivergenceGuard
from railc_hil.control.laws import ArimotoIlc, AslPd, FixedPd, LearningLaw, Railc
from railc_hil.control.schedule import GainSchedule
from railc_hil.control.stability import gain_scale_bound, worst_spectral_radius
from railc_hil.data.store import Store
from railc_hil.hal.axes import AxisGroup
from railc_hil.hal.registry import create_backend
from railc_hil.model import ArmParameters, DeicingArm, SinusoidalDisturbance, ViscousCoulombFriction
from railc_hil.runtime.loop import Clock, RealTimeClock, SampleHook, SteppedClock
from railc_hil.runtime.realtime import prepare_process
from railc_hil.runtime.safety import ActuatorLimits, SafetyLimits, Supervisor
from railc_hil.runtime.session import OnPass, OnStatus, Recorder, Rig, Session, SessionHooks

LAWS = ("pd", "asl-pd", "railc", "arimoto-p", "arimoto-pd", "railc-lead", "railc-q", "railc-adaptive")


def make_reference(config: Config) -> trajectory.Reference:
    ref, ts, tf = config.reference, config.timing.sample_time, config.timing.duration
    if isinstance(ref, SinusoidReference):
        return trajectory.sinusoid(ts, tf, ref.amplitude, ref.omega, ref.phase, ref.offset)
    if isinstance(ref, StepReference):
        return trajectory.periodic_step(ts, tf, ref.amplitude, ref.period, ref.rise_time)
    assert isinstance(ref, CsvReference)
    return trajectory.from_csv(ref.path, ts, N_AXES, limits_check.max_samples(N_AXES))


def make_schedule(config: Config) -> GainSchedule:
    s = config.schedule
    return GainSchedule(s.kind, s.beta, s.slope, s.ratio, _tuple_or_none(s.kp_max), _tuple_or_none(s.kd_max))


def _tuple_or_none(values: list[float] | None) -> tuple[float, ...] | None:
    return None if values is None else tuple(values)


def make_law(config: Config, n_samples: int) -> LearningLaw:
    kp, kd = tuple(config.gains.kp), tuple(config.gains.kd)
    lc = config.learning
    if lc.law == "pd":
        return FixedPd(n_samples, kp, kd)
    if lc.law == "asl-pd":
        return AslPd(n_samples, kp, kd, make_schedule(config))
    if lc.law == "railc":
        return Railc(n_samples, kp, kd, make_schedule(config), lc.alpha)
    if lc.law.startswith("arimoto"):
        gamma_d = tuple(lc.gamma_d) if lc.law == "arimoto-pd" else (0.0,) * N_AXES
        return ArimotoIlc(n_samples, kp, kd, tuple(lc.gamma_p), gamma_d)
    q_cutoff = lc.q_cutoff if lc.law in ("railc-q", "railc-adaptive") else 0.0
    adaptive = (lc.alpha_min, lc.alpha_max, lc.alpha_grow, lc.alpha_shrink) if lc.law == "railc-adaptive" else None
    try:
        return EnhancedRailc(lc.law, n_samples, kp, kd, make_schedule(config), lc.alpha, config.timing.sample_time,
                             lc.lead, q_cutoff, adaptive)
    except ValueError as exc:
        raise ConfigError([f"learning: {exc}"]) from exc


def make_guard(config: Config) -> DivergenceGuard | None:
    g = config.learning.guard
    return DivergenceGuard(g.grow_passes, g.shrink, g.recover_aborts) if g.enabled else None


def make_limits(config: Config) -> ActuatorLimits:
    return ActuatorLimits(tuple(config.limits.command))


def make_supervisor(config: Config, limits: ActuatorLimits) -> Supervisor:
    s = config.safety
    return Supervisor(
        SafetyLimits(
            tuple(s.position_min), tuple(s.position_max), tuple(s.velocity_max), tuple(s.following_error_max),
            s.stale_cycles,
        ),
        limits,
    )


def make_clock(config: Config) -> Clock:
    """The configured clock; a real-time one also asks the OS for what the config wants."""
    c, ts = config.clock, config.timing.sample_time
    if c.kind == "stepped":
        return SteppedClock(ts)
    prepare_process(c.priority, c.cpu, c.lock_memory)
    return RealTimeClock(ts, c.spin, c.max_consecutive_overruns)


def with_overrides(config: Config, iterations: int | None = None, law: str | None = None) -> Config:
    """The config with command-line overrides applied (validated like the file)."""
    update = config.model_dump()
    if iterations is not None:
        update["run"]["iterations"] = iterations
    if law is not None:
        update["learning"]["law"] = law
    return Config.model_validate(update)


def make_arm(config: Config) -> DeicingArm:
    return DeicingArm(ArmParameters(**config.plant.arm.model_dump()))


def make_friction(config: Config) -> ViscousCoulombFriction | None:
    f = config.plant.friction
    return ViscousCoulombFriction(tuple(f.viscous), tuple(f.coulomb)) if f.enabled else None


def make_disturbance(config: Config) -> SinusoidalDisturbance | None:
    d = config.plant.disturbance
    return SinusoidalDisturbance(tuple(d.amplitude), d.omega, d.start_iteration) if d.enabled else None


def linearised_loop(config: Config, reference: trajectory.Reference) -> dict:
    """Arguments of railc_hil.control.stability for this config: the arm at configurations of
    the reference every 50 ms, the plant's viscous friction, the configured gains and Ts."""
    step = max(1, int(round(0.05 / reference.sample_time)))
    friction = config.plant.friction
    return {
        "model": make_arm(config),
        "configurations": reference.q[::step],
        "viscous": np.asarray(friction.viscous if friction.enabled else [0.0] * N_AXES, float),
        "kp": np.asarray(config.gains.kp, float),
        "kd": np.asarray(config.gains.kd, float),
        "sample_time": reference.sample_time,
    }


def spectral_radius(config: Config, reference: trajectory.Reference) -> float:
    """Worst spectral radius of the sampled loop at the configured gains (>= 1: diverges)."""
    return worst_spectral_radius(**linearised_loop(config, reference))


def stable_gain_scale(config: Config, reference: trajectory.Reference) -> float:
    """The largest factor on the configured gains that keeps the sampled loop stable."""
    return gain_scale_bound(**linearised_loop(config, reference))


def make_rig(config: Config, axes: AxisGroup | None = None) -> Rig:
    """The backend (unless given: callers create it first, so a bad backend fails before a run is
    recorded), with the configured limits, supervisor, clock and reset."""
    limits = make_limits(config)
    return Rig(axes if axes is not None else create_backend(config), limits, make_supervisor(config, limits),
               make_clock(config), config.reset, make_arm(config).gravity, limits_check.max_samples(N_AXES))


def make_session(
    config: Config,
    reference: trajectory.Reference,
    law: LearningLaw,
    store: Store | None = None,
    run_id: int | None = None,
    on_pass: OnPass | None = None,
    keepalive: Callable[[], None] | None = None,
    on_sample: SampleHook | None = None,
    on_status: OnStatus | None = None,
    axes: AxisGroup | None = None,
) -> Session:
    """A session of the configured rig around a law and a reference, recording into ``store``
    under ``run_id`` when both are given; ``on_sample`` and ``on_status`` are telemetry's hooks."""
    recorder = Recorder(store, run_id, config.store.signal_retention) if store is not None and run_id is not None \
        else None
    return Session(make_rig(config, axes), law, reference, SessionHooks(on_pass, on_status, on_sample, keepalive),
                   recorder, make_guard(config))
