"""The TOML configuration as pydantic models: the one place that validates everything.

Unknown keys are errors; every per-axis list must have one value per axis. ``load_config``
turns every problem into a line ``<file>: <toml.path>: <message>`` so an engineer sees all of
them at once, and the CLI exits with status 2.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PositiveFloat,
    PositiveInt,
    ValidationError,
    model_validator,
)

from railc_hil.app import limits_check

NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
KeyChunk = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")]  # one Zenoh key chunk, no wildcards
N_AXES = 3  # the de-icing arm; the only plant the built-in emulator models


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RunSection(Strict):
    iterations: PositiveInt = 16


class TimingSection(Strict):
    sample_time: PositiveFloat = 0.001  # s, the loop period Ts
    duration: PositiveFloat = 2 * math.pi  # s, t_f of one pass


class ArmSection(Strict):
    m1: Positive = 3.0
    m2: Positive = 2.0
    m3: Positive = 2.5
    l1: Positive = 0.14
    l2: Positive = 0.32
    g: NonNegative = 9.8


class FrictionSection(Strict):
    enabled: bool = True
    viscous: list[NonNegative] = [20.0, 4.0, 4.0]
    coulomb: list[NonNegative] = [0.8, 2.0, 2.0]


class DisturbanceSection(Strict):
    enabled: bool = True
    amplitude: list[Finite] = [5.0, 5.0, 5.0]
    omega: Finite = 5.0
    start_iteration: Annotated[int, Field(ge=0)] = 5


class ScenarioSection(Strict):
    """What makes the emulated plant less ideal than the paper's (docs/learning.md)."""

    seed: int = 0
    position_noise: NonNegative = 0.0  # std of white noise on measured q (rad / m); qdot is then
    velocity_from_position: bool = False  # ... measured as the difference of noisy q over Ts
    random_disturbance_phase: bool = False  # f1 = A sin(omega t + phi), phi new each pass
    reset_error: list[NonNegative] = [0.0, 0.0, 0.0]  # ideal reset lands uniformly within +- this
    mass_scale: list[Positive] = [1.0, 1.0, 1.0]  # plant masses m1..m3 = scale * nominal ([plant.arm])


class PlantSection(Strict):
    """The plant the emulator simulates (and the nominal model the gain-bound analysis and the
    reset's gravity compensation use)."""

    arm: ArmSection = ArmSection()
    friction: FrictionSection = FrictionSection()
    disturbance: DisturbanceSection = DisturbanceSection()
    scenario: ScenarioSection = ScenarioSection()
    substeps: PositiveInt = 1  # RK4 steps per sample


class SinusoidReference(Strict):
    kind: Literal["sinusoid"] = "sinusoid"
    amplitude: list[Finite] = [1.0, 1.0, 1.0]
    omega: list[Finite] = [2.0, 2.0, 2.0]
    phase: list[Finite] = [0.0, math.pi / 2, 0.0]
    offset: list[Finite] = [0.0, 0.0, 0.0]


class StepReference(Strict):
    kind: Literal["step"]
    amplitude: list[Finite]
    period: Positive
    rise_time: Positive


class CsvReference(Strict):
    kind: Literal["csv"]
    path: Path  # relative paths are taken from the config file's folder


Reference = Annotated[SinusoidReference | StepReference | CsvReference, Field(discriminator="kind")]


class GainsSection(Strict):
    kp: list[NonNegative] = [30.0, 30.0, 30.0]
    kd: list[NonNegative] = [30.0, 30.0, 30.0]


class ScheduleSection(Strict):
    kind: Literal["constant", "affine", "geometric"] = "constant"
    beta: Positive = 1.0
    slope: Finite = 0.0
    ratio: Positive = 1.0
    kp_max: list[Positive] | None = None
    kd_max: list[Positive] | None = None


class GuardSection(Strict):
    """The divergence guard (railc_hil/control/guard.py)."""

    enabled: bool = False
    grow_passes: PositiveInt = 2  # passes of growing error before rolling back
    shrink: Annotated[float, Field(gt=0, lt=1)] = 0.5  # alpha factor at each roll-back
    recover_aborts: bool = True  # a following-error / limit / non-finite trip rolls back and goes on


class LearningSection(Strict):
    law: Literal[
        "pd", "asl-pd", "railc", "arimoto-p", "arimoto-pd", "railc-lead", "railc-q", "railc-adaptive"
    ] = "railc"
    alpha: Positive = 0.8
    gamma_p: list[NonNegative] = [0.0, 0.0, 0.0]  # Arimoto learning gains
    gamma_d: list[NonNegative] = [0.0, 0.0, 0.0]
    # railc-lead / railc-q / railc-adaptive (railc_hil/control/enhanced.py, docs/learning.md)
    lead: Annotated[int, Field(ge=0)] = 5  # samples the update is advanced by
    q_cutoff: NonNegative = 60.0  # Hz, -3 dB of the zero-phase Q-filter (railc-q, railc-adaptive)
    alpha_min: Positive = 0.2
    alpha_max: Positive = 1.5
    alpha_grow: Annotated[float, Field(ge=1)] = 1.1
    alpha_shrink: Annotated[float, Field(gt=0, le=1)] = 0.5
    guard: GuardSection = GuardSection()


class LimitsSection(Strict):
    command: list[Positive] = [100.0, 100.0, 100.0]  # |u_j| max, N·m / N (or rad/s, m/s)


class ClockSection(Strict):
    """``stepped``: simulated time, no waiting (offline, lockstep HIL). ``realtime``: absolute
    deadlines on the monotonic clock (the daemon, free-running HIL)."""

    kind: Literal["stepped", "realtime"] = "stepped"
    spin: NonNegative = 200e-6  # s before each deadline spent busy-waiting instead of sleeping
    max_consecutive_overruns: PositiveInt = 10
    priority: Annotated[int, Field(ge=0, le=99)] = 0  # SCHED_FIFO priority; 0 leaves the scheduler alone
    cpu: Annotated[int, Field(ge=-1)] = -1  # pin the loop to this CPU; -1 does not pin
    lock_memory: bool = False  # mlockall


class SafetySection(Strict):
    position_min: list[Finite] = [-3.5, -3.5, -2.0]  # rad, rad, m
    position_max: list[Finite] = [3.5, 3.5, 2.0]
    velocity_max: list[Positive] = [20.0, 20.0, 20.0]  # rad/s, rad/s, m/s
    following_error_max: list[Positive] = [2.0, 2.0, 2.0]  # |q_d - q|; iteration 0 reaches 0.98 on d3
    stale_cycles: Annotated[int, Field(ge=0)] = 3


class ResetSection(Strict):
    """How each pass gets to q_d(0): ``ideal`` (emulators only: placed exactly at
    (q_d(0), qdot_d(0))), ``move`` (a smooth move to q_d(0) at rest, then settle), or ``auto``
    (ideal where the backend offers it, else move)."""

    mode: Literal["auto", "ideal", "move"] = "auto"
    # PID of the move (torque mode) or PI (velocity mode); stiff on position because Coulomb
    # friction (2 N·m on q2) leaves a dead band of friction / kp around the target
    kp: list[NonNegative] = [200.0, 200.0, 200.0]
    kd: list[NonNegative] = [20.0, 10.0, 20.0]
    ki: list[NonNegative] = [400.0, 400.0, 400.0]
    max_velocity: list[Positive] = [0.5, 0.5, 0.5]  # peak speed of the move, rad/s, rad/s, m/s
    settle_position: Positive = 2e-3  # |q - q_d(0)| per axis to count as settled
    settle_velocity: Positive = 2e-2
    settle_time: NonNegative = 0.1  # s the axes must stay settled
    timeout: Positive = 10.0  # s after the move before the reset is declared failed


class ServiceSection(Strict):
    """The daemon's schedule: ``passes`` (0 = until stopped), each started ``period`` s after
    the previous one (0 = back to back)."""

    passes: Annotated[int, Field(ge=0)] = 16
    period: NonNegative = 0.0


class BackendSection(Strict):
    name: str = "sim"
    options: dict[str, Any] = {}  # validated by the backend itself


class StoreSection(Strict):
    path: Path = Path("var/railc-hil.sqlite")
    signal_retention: Annotated[int, Field(ge=0)] | None = None  # full-rate signals of the newest N passes; None: all


class TelemetrySection(Strict):
    """Zenoh telemetry (railc_hil/telemetry/publisher.py, docs/telemetry.md), publish-only. ``zenoh_config``
    (relative to this file's folder) goes to zenoh.Config.from_file as it is: TLS, user/password
    and access control are Zenoh's own. Unset: peer mode, no multicast scouting, listening on
    tcp/127.0.0.1:7447 only. A failure to start is a warning unless ``required``."""

    enabled: bool = False
    robot: KeyChunk = "deicer"  # key space railc/@v1/<robot>/<arm>/...
    arm: KeyChunk = "arm"
    zenoh_config: Path | None = None
    sample_rate: NonNegative = 50.0  # Hz of live samples; 0: none
    queue_size: PositiveInt = 4096  # per queue (events, samples); full: the oldest is dropped and counted
    required: bool = False


class OutputSection(Strict):
    plots: bool = True  # PNG plots of each run under plots_dir/run-N/
    plots_dir: Path = Path("var/plots")


PER_AXIS = {
    ("plant", "friction", "viscous"),
    ("plant", "friction", "coulomb"),
    ("plant", "disturbance", "amplitude"),
    ("plant", "scenario", "reset_error"),
    ("plant", "scenario", "mass_scale"),
    ("reference", "amplitude"),
    ("reference", "omega"),
    ("reference", "phase"),
    ("reference", "offset"),
    ("gains", "kp"),
    ("gains", "kd"),
    ("schedule", "kp_max"),
    ("schedule", "kd_max"),
    ("learning", "gamma_p"),
    ("learning", "gamma_d"),
    ("limits", "command"),
    ("safety", "position_min"),
    ("safety", "position_max"),
    ("safety", "velocity_max"),
    ("safety", "following_error_max"),
    ("reset", "kp"),
    ("reset", "kd"),
    ("reset", "ki"),
    ("reset", "max_velocity"),
}


class Config(Strict):
    run: RunSection = RunSection()
    timing: TimingSection = TimingSection()
    plant: PlantSection = PlantSection()
    reference: Reference = SinusoidReference()
    gains: GainsSection = GainsSection()
    schedule: ScheduleSection = ScheduleSection()
    learning: LearningSection = LearningSection()
    limits: LimitsSection = LimitsSection()
    clock: ClockSection = ClockSection()
    safety: SafetySection = SafetySection()
    reset: ResetSection = ResetSection()
    service: ServiceSection = ServiceSection()
    backend: BackendSection = BackendSection()
    store: StoreSection = StoreSection()
    output: OutputSection = OutputSection()
    telemetry: TelemetrySection = TelemetrySection()

    @model_validator(mode="after")
    def _one_value_per_axis(self) -> Config:
        wrong = []
        for path in sorted(PER_AXIS):
            value: Any = self
            for part in path:
                value = getattr(value, part, None)
            if value is not None and len(value) != N_AXES:
                wrong.append(f"{'.'.join(path)}: expected {N_AXES} values (one per axis), got {len(value)}")
        if self.timing.sample_time >= self.timing.duration:
            wrong.append("timing.sample_time: must be smaller than timing.duration")
        s = self.safety
        if len(s.position_min) == len(s.position_max) and any(
            lo >= hi for lo, hi in zip(s.position_min, s.position_max)
        ):
            wrong.append("safety.position_min: must be below safety.position_max on every axis")
        if self.telemetry.enabled and self.telemetry.sample_rate * self.timing.sample_time > 1:
            wrong.append(f"telemetry.sample_rate: {self.telemetry.sample_rate:g} Hz is above the loop rate "
                         f"{1 / self.timing.sample_time:g} Hz")
        r = self.reset
        if len(r.max_velocity) == len(s.velocity_max) and any(
            v > vmax for v, vmax in zip(r.max_velocity, s.velocity_max)
        ):
            wrong.append("reset.max_velocity: must not exceed safety.velocity_max on any axis (the supervisor "
                         "would trip the reset move)")
        if not wrong:  # sizes only of a config whose lists are whole
            wrong += limits_check.config_problems(self, N_AXES)
        if wrong:
            raise ValueError("; ".join(wrong))
        return self


class ConfigError(Exception):
    """Raised with one line per problem; ``lines`` keeps them apart for the CLI."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


def parse_config(text: str, source: str = "<config>", base_dir: Path | None = None) -> Config:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"{source}: not valid TOML: {exc}"]) from exc
    except (RecursionError, ValueError) as exc:  # arrays nested thousands deep; integers of thousands of digits
        raise ConfigError([f"{source}: not a usable TOML file: {type(exc).__name__}: {exc}"]) from exc
    try:
        config = Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError([line for err in exc.errors() for line in _describe(source, err)]) from exc
    ref = config.reference
    if isinstance(ref, CsvReference) and not ref.path.is_absolute() and base_dir is not None:
        config = config.model_copy(update={"reference": ref.model_copy(update={"path": base_dir / ref.path})})
    tel = config.telemetry
    if tel.zenoh_config is not None and not tel.zenoh_config.is_absolute() and base_dir is not None:
        moved = tel.model_copy(update={"zenoh_config": base_dir / tel.zenoh_config})
        config = config.model_copy(update={"telemetry": moved})
    return config


MAX_CONFIG_BYTES = 1 << 20  # a config is a page of TOML; this refuses /dev/zero and the like before reading


def read_config_text(path: Path) -> str:
    """The config file's text: a regular file of at most MAX_CONFIG_BYTES, UTF-8 (as TOML is)."""
    try:
        if not path.is_file():
            raise ConfigError([f"{path}: cannot read config: " + ("not a regular file" if path.exists()
                                                                   else "No such file or directory")])
        if path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError([f"{path}: config is {path.stat().st_size} bytes, more than {MAX_CONFIG_BYTES}"])
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError([f"{path}: cannot read config: {exc.strerror}"]) from exc
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError([f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                           "TOML files are UTF-8"]) from exc


def load_config(path: Path) -> Config:
    return parse_config(read_config_text(path), str(path), path.parent)


def _describe(source: str, err: Any) -> list[str]:
    loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-after"))
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    if not loc:  # a model-level check names its own paths, several per message
        return [f"{source}: {part}" for part in msg.split("; ")]
    return [f"{source}: {loc}: {msg}"]
