"""Turn a validated config into the loop's parts (reference, law, limits) and the plant's
(arm, friction, disturbance), so every consumer builds them the same way."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Literal

from railc_hil import compiled
from railc_hil.app import limits_check
from railc_hil.app.config import (
    Config,
    ConfigError,
    CsvReference,
    DisturbanceSection,
    PointToPointReference,
    SinusoidReference,
    SinusoidTerm,
    StepReference,
)
from railc_hil.app.config_types import FrictionSection
from railc_hil.control import trajectory
from railc_hil.control.guard import DivergenceGuard
from railc_hil.control.law_spec import LawContext
from railc_hil.control.laws import LawState, LearningLaw
from railc_hil.control.noilc import CoulombCorrection, NoilcSolution, Problem, SolutionCache
from railc_hil.control.noilc_law import linearisation
from railc_hil.control.schedule import GainSchedule
from railc_hil.data.spill import pass_bytes
from railc_hil.data.store import Store
from railc_hil.data.store_patience import Patience
from railc_hil.hal import registry
from railc_hil.hal.axes import AxisGroup, CommandMode
from railc_hil.hal.description import EmulatorInfo, HardwareInfo
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.model import Manipulator, ViscousCoulombFriction
from railc_hil.model.disturbance import Disturbance, Sinusoid, Step, Term
from railc_hil.model.plant_spec import PlantSpec
from railc_hil.model.sampled import SampledArm, ServoArm
from railc_hil.runtime.loop import Clock, RealTimeClock, SampleHook, SteppedClock
from railc_hil.runtime.realtime import prepare_process
from railc_hil.runtime.safety import ActuatorLimits, SafetyLimits, Supervisor
from railc_hil.runtime.session import OnLearned, OnPass, OnProfile, OnStatus, Recorder, Rig, Session, SessionHooks


def make_reference(config: Config) -> trajectory.Reference:
    ref, ts, tf = config.reference, config.timing.sample_time, config.timing.duration
    if isinstance(ref, SinusoidReference):
        return trajectory.sinusoid(ts, tf, ref.amplitude, ref.omega, ref.phase, ref.offset)
    if isinstance(ref, StepReference):
        return trajectory.periodic_step(ts, tf, ref.amplitude, ref.period, ref.rise_time)
    if isinstance(ref, PointToPointReference):
        w = ref.waypoints
        return trajectory.point_to_point(ts, tf, ref.start, [p.position for p in w], [p.move for p in w],
                                         [p.dwell for p in w], ref.profile)
    assert isinstance(ref, CsvReference)
    return trajectory.from_csv(ref.path, ts, config.n_joints,
                               limits_check.max_samples(config.n_joints, limits_check.law_bytes(config)),
                               [j.name for j in config.joints])


def make_schedule(config: Config) -> GainSchedule:
    s = config.schedule
    return GainSchedule(s.kind, s.beta, s.slope, s.ratio, _tuple_or_none(s.kp_max), _tuple_or_none(s.kd_max))


def _tuple_or_none(values: list[float] | None) -> tuple[float, ...] | None:
    return None if values is None else tuple(values)


def make_law(
    config: Config, n_samples: int, cache: SolutionCache | None = None, reference: trajectory.Reference | None = None
) -> LearningLaw:
    """The configured law (its LawSpec, railc_hil/app/laws.py), starting from H^0 = 0 or the
    model's inverse dynamics. The model-based parts need the reference (made from the config
    unless given); a law's solved gains come through ``cache`` (the store) when there is one, so
    a restart loads them instead of solving again."""
    lc = config.learning
    if lc.needs_model and reference is None:
        reference = make_reference(config)
    if reference is not None and reference.n_samples != n_samples:
        raise ValueError(f"make_law: {n_samples} samples asked for, the reference has {reference.n_samples}")
    spec = lc.spec
    model_loop = None
    if spec.needs_model:
        assert reference is not None
        model_loop = functools.partial(make_model_loop, config, reference)
    context = LawContext(lc.settings(), n_samples, config.timing.sample_time, tuple(config.gains.kp),
                         tuple(config.gains.kd), make_schedule(config), config.n_joints, reference, model_loop, cache)
    try:
        law = spec.build(context)
    except ValueError as exc:
        raise ConfigError([f"{spec.settings_path}: {exc}"]) from exc
    if lc.initial == "inverse-dynamics":
        assert reference is not None
        h0 = make_model_loop(config, reference).feedforward(reference.q, reference.qdot, reference.qddot)
        law.load_state(LawState(0, law.kp, law.kd, h0))
    return law


def make_model_loop(config: Config, reference: trajectory.Reference) -> SampledArm | ServoArm:
    """The controller's model of the sampled loop: the configured (nominal) arm and friction,
    behind the modelled drives in velocity mode. Never the emulator's plant (mass_scale and the
    other scenario settings are the plant's, unknown to the controller)."""
    arm = SampledArm(make_arm(config), make_friction(config), reference.sample_time, 1)  # one RK4 step a sample
    if config.learning.command_mode == "torque":
        return arm
    s = config.learning.servo
    try:
        return ServoArm(arm, s.bandwidth, s.damping, s.period)
    except ValueError as exc:
        raise ConfigError([f"learning.servo: {exc}"]) from exc


def noilc_linearisation(config: Config, cache: SolutionCache | None, reference: trajectory.Reference
                        ) -> tuple[Problem, NoilcSolution, CoulombCorrection | None]:
    """noilc's problem and solution along the reference for the config's model (solved, or from
    ``cache``), and its Coulomb correction: again for a model re-fitted between passes."""
    return linearisation(config.learning.noilc, make_model_loop(config, reference), reference,
                         tuple(config.gains.kp), tuple(config.gains.kd), cache)


def make_guard(config: Config) -> DivergenceGuard | None:
    g = config.learning.guard
    return DivergenceGuard(g.grow_passes, g.shrink, g.recover_aborts, g.growth_threshold) if g.enabled else None


def make_limits(config: Config) -> ActuatorLimits:
    return ActuatorLimits(tuple(config.limits.command), [j.name for j in config.joints])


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


def make_arm(config: Config) -> Manipulator:
    """The controller's model of the arm ([model], its ArmSpec): what the gain bound, the reset's
    gravity compensation and model-based learning use. Never the emulator's plant."""
    return config.model.arm()


def _friction(section: FrictionSection) -> ViscousCoulombFriction | None:
    return ViscousCoulombFriction(tuple(section.viscous), tuple(section.coulomb)) if section.enabled else None


def make_friction(config: Config) -> ViscousCoulombFriction | None:
    """The model's friction ([model.friction])."""
    return _friction(config.model.friction)


def make_plant_spec(config: Config) -> PlantSpec:
    """What an emulator simulates ([plant], each part defaulting to the model's)."""
    plant = config.plant
    disturbance = make_disturbance(plant.disturbance)
    friction = _friction(plant.friction) if plant.friction is not None else make_friction(config)
    arm = make_arm(config)
    if any(s != 1.0 for s in plant.scenario.mass_scale):  # model mismatch: the plant differs from [model]
        arm = arm.with_masses_scaled(plant.scenario.mass_scale)
    return PlantSpec(arm, friction, disturbance, plant.scenario, plant.substeps, plant.integrator)


def make_disturbance(section: DisturbanceSection) -> Disturbance | None:
    """The plant's disturbance ([plant.disturbance]): the table's own sinusoid, then its terms in
    their order, each left out where its amplitude is zero on every joint; None when none is left."""
    if not section.enabled:
        return None
    terms: list[Term] = []
    for t in (section, *section.terms):
        if not any(t.amplitude):
            continue
        if isinstance(t, DisturbanceSection | SinusoidTerm):
            terms.append(Sinusoid(t.start_iteration, t.stop_iteration, tuple(t.amplitude), tuple(t.omega),
                                  tuple(t.phase)))
        else:
            terms.append(Step(t.start_iteration, t.stop_iteration, tuple(t.amplitude), t.time))
    return Disturbance(tuple(terms)) if terms else None


def describe_disturbance(config: Config) -> list[str]:
    """The emulated plant's disturbance as it acts, for `config show` (every config has a [plant],
    the default one if the file has none; real drives never read it): a heading, then one line per
    term."""
    d = make_disturbance(config.plant.disturbance)
    if d is None:
        return ["[plant.disturbance] as it acts on the emulated plant: none"]
    units = " / ".join(dict.fromkeys("N·m" if j.kind == "revolute" else "N" for j in config.joints))
    phase = "; each sinusoid's phase shifted by a random angle drawn anew each pass (plant.scenario)" \
        if config.plant.scenario.random_disturbance_phase else ""
    heading = f"[plant.disturbance] as it acts on the emulated plant, the sum of ({units}, t in s into the pass" \
        f"{phase}):"
    return [heading, *(f"  {line}" for line in d.describe([j.name for j in config.joints]))]


def hardware_info(config: Config) -> HardwareInfo:
    """The robot description a backend is created from."""
    return HardwareInfo(config.joints, config.timing.sample_time, tuple(config.limits.command),
                        config.clock.kind == "realtime", config.backend.options)


def emulator_info(config: Config) -> EmulatorInfo[PlantSpec]:
    """What the plant emulator of ``backend.name`` is given: that description, [plant], [emulator]."""
    return EmulatorInfo(hardware_info(config), make_plant_spec(config), config.emulator)


def create_backend(config: Config) -> AxisGroup:
    return registry.create_backend(config.backend.name, hardware_info(config), emulator_info(config))


def emulator_control(config: Config) -> EmulatorControl | None:
    """The side channel of a plant emulator behind the backend's wire when its [emulator] names one."""
    return registry.emulator_control(config.backend.name, emulator_info(config))


def make_rig(config: Config, axes: AxisGroup | None = None,
             emulator: EmulatorControl | None | Literal["find"] = "find") -> Rig:
    """The backend (unless given: callers create it first, so a bad backend fails before a run is
    recorded), with the configured limits, supervisor, clock and reset, and the side channel of a
    plant emulator behind the backend's wire (``emulator``: the one a caller found already, None
    for none, or found here)."""
    limits = make_limits(config)
    return Rig(axes if axes is not None else create_backend(config), limits, make_supervisor(config, limits),
               make_clock(config), config.reset, make_arm(config).gravity,
               emulator_control(config) if emulator == "find" else emulator,
               max_reset_samples=limits_check.max_samples(config.n_joints))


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
    emulator: EmulatorControl | None | Literal["find"] = "find",
    on_learned: OnLearned | None = None,
    on_profile: OnProfile | None = None,
) -> Session:
    """A session of the configured rig around a law and a reference, recording into ``store``
    under ``run_id`` when both are given; ``on_sample``, ``on_status`` and ``on_profile`` are
    telemetry's hooks."""
    compiled.warn_if_interpreted()
    rig = make_rig(config, axes, emulator)
    recorder = None
    if store is not None and run_id is not None:
        def stopping() -> bool:  # a SIGTERM while a commit waits: spill now, systemd will not wait long
            return rig.supervisor.stop_reason is not None

        retention = config.store.signal_retention
        patience = Patience(config.store.commit_patience).watched(keepalive, stopping)
        recorder = Recorder(store, run_id, retention, patience,
                            pass_bytes(reference.n_samples, reference.n_axes, retention != 0))
    check_command_mode(config, rig.axes)
    return Session(rig, law, reference, SessionHooks(on_pass, on_status, on_sample, keepalive, on_learned, on_profile),
                   recorder,
                   make_guard(config))


def check_command_mode(config: Config, axes: AxisGroup) -> None:
    """The model-based parts model one loop (learning.command_mode); a backend that commands
    the other would get a profile in the wrong units."""
    lc = config.learning
    if not lc.needs_model:
        return
    mode = "velocity" if axes.command_mode is CommandMode.VELOCITY else "torque"
    if mode != lc.command_mode:
        raise ConfigError([f"learning.command_mode: {lc.command_mode!r}, but backend {config.backend.name!r} "
                           f"commands {mode}"])
