"""The TOML configuration as pydantic models: the one place that validates everything.

Unknown keys are errors; every per-axis list must have one value per axis. ``load_config``
turns every problem into a line ``<file>: <toml.path>: <message>`` so an engineer sees all of
them at once, and the CLI exits with status 2.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import tomli_w
from pydantic import (
    BaseModel,
    Field,
    PositiveFloat,
    PositiveInt,
    ValidationError,
    model_validator,
)

from railc_hil.app import limits_check, task_check
from railc_hil.app.arms import DEFAULT as DEFAULT_MODEL
from railc_hil.app.arms import SECTIONS, ModelSection
from railc_hil.app.config_types import Finite, FrictionSection, NonNegative, Positive, Strict
from railc_hil.app.laws import PER_JOINT_PATHS, LearningSection
from railc_hil.hal.description import Joint
from railc_hil.hal.registry import PathKeys, located, path_keys, problems
from railc_hil.model.plant_spec import Scenario
from railc_hil.telemetry.settings import TelemetrySection


class RunSection(Strict):
    iterations: PositiveInt = 16


class TimingSection(Strict):
    sample_time: PositiveFloat = 0.001  # s, the loop period Ts
    duration: PositiveFloat = 2 * math.pi  # s, t_f of one pass


REFERENCE_KINDS = frozenset({"sinusoid", "step", "csv", "point-to-point"})
TAGS = frozenset(SECTIONS) | REFERENCE_KINDS  # discriminators' tags, left out of error paths
DEFAULT_KINDS = {"model": DEFAULT_MODEL, "reference": "sinusoid"}


def model_joints(kind: str) -> list[dict[str, str]]:
    """The [[joints]] of a config that gives none: the model's own (names and kinds)."""
    section = SECTIONS.get(kind, SECTIONS[DEFAULT_MODEL])
    return [{"name": name, "kind": joint_kind} for name, joint_kind in section.spec.joints]


DEFAULT_JOINTS = tuple(Joint(**j) for j in model_joints(DEFAULT_MODEL))


Iteration = Annotated[int, Field(ge=0)]


class Switched(Strict):
    """The passes a disturbance term acts in: from ``start_iteration`` on, and before
    ``stop_iteration`` when one is given."""

    start_iteration: Iteration = 0
    stop_iteration: Iteration | None = None

    @model_validator(mode="after")
    def _stops_after_it_starts(self) -> Switched:
        if self.stop_iteration is not None and self.stop_iteration <= self.start_iteration:
            raise ValueError(f"stop_iteration = {self.stop_iteration} must be after start_iteration = "
                             f"{self.start_iteration} (it is the first pass the term is off again)")
        return self


class SinusoidTerm(Switched):
    """amplitude_j sin(omega_j t + phase_j), t the time in the pass."""

    PER_JOINT: ClassVar = ("amplitude", "omega", "phase")
    kind: Literal["sinusoid"]
    amplitude: list[Finite]  # N·m / N
    omega: list[Finite]  # rad/s
    phase: list[Finite] = [0.0, 0.0, 0.0]  # rad


class StepTerm(Switched):
    """amplitude_j from ``time`` s into the pass on (N·m / N), zero before it."""

    PER_JOINT: ClassVar = ("amplitude",)
    kind: Literal["step"]
    amplitude: list[Finite]
    time: NonNegative = 0.0


DisturbanceTerm = Annotated[SinusoidTerm | StepTerm, Field(discriminator="kind")]


class DisturbanceSection(Switched):
    """The external force on the plant's joints, a sum of terms: the sinusoid of this table (the
    paper's eq. (28), 5 sin 5t on every joint from the fifth pass) and the ``terms`` after it.
    ``railc-hil config show`` prints them as they act."""

    enabled: bool = True  # false: no disturbance at all, terms included
    amplitude: list[Finite] = [5.0, 5.0, 5.0]  # N·m / N; zero on every joint: this sinusoid is left out
    omega: list[Finite] = [5.0, 5.0, 5.0]  # rad/s
    phase: list[Finite] = [0.0, 0.0, 0.0]  # rad
    start_iteration: Iteration = 5
    terms: list[DisturbanceTerm] = []


class PlantSection(Strict):
    """What an emulator simulates: the model's arm (masses scaled by ``scenario.mass_scale``), its
    own friction (default: the model's), the external disturbance and the scenario. Emulators
    only: a config for real drives has no [plant]."""

    friction: FrictionSection | None = None
    disturbance: DisturbanceSection = DisturbanceSection()
    scenario: Scenario = Scenario()
    substeps: PositiveInt = 1  # RK4 steps per sample
    # the emulator's integrator: the compiled one (sim_backend/native_plant.py), the Python
    # reference, or auto = compiled when gcc can build it, else Python with a warning
    integrator: Literal["auto", "python", "native"] = "auto"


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


class Waypoint(Strict):
    """Where each joint goes next (``position``, rad / m), in how long from the previous waypoint
    (``move``, s; the first from ``start``), and how long it rests there (``dwell``, s)."""

    PER_JOINT: ClassVar = ("position", "move", "dwell")
    position: list[Finite]
    move: list[Finite]  # each at least a sample (railc_hil/app/task_check.py: one line per waypoint)
    dwell: list[Finite] = [0.0, 0.0, 0.0]  # each >= 0 (ditto)


class PointToPointReference(Strict):
    """A task of waypoints, at rest at both ends of the pass (railc_hil/control/trajectory.py,
    point_to_point): ``quintic`` stops at every waypoint, ``minimum-jerk`` goes through those
    without a dwell. The moves and dwells must end by the pass's last sample (timing.duration);
    each joint holds its last waypoint to the end of the pass."""

    kind: Literal["point-to-point"]
    profile: Literal["quintic", "minimum-jerk"] = "quintic"
    start: list[Finite]  # rad / m, where every pass starts, at rest
    waypoints: Annotated[list[Waypoint], Field(min_length=1)]


ReferenceSection = Annotated[SinusoidReference | StepReference | CsvReference | PointToPointReference,
                             Field(discriminator="kind")]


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


class OutputSection(Strict):
    plots: bool = True  # PNG plots of each run under plots_dir/run-N/
    plots_dir: Path = Path("var/plots")


PER_AXIS = {
    *PER_JOINT_PATHS,  # the laws' own per-joint settings (railc_hil/app/laws.py)
    ("model", "friction", "viscous"),
    ("model", "friction", "coulomb"),
    ("plant", "friction", "viscous"),
    ("plant", "friction", "coulomb"),
    ("plant", "disturbance", "amplitude"),
    ("plant", "disturbance", "omega"),
    ("plant", "disturbance", "phase"),
    ("plant", "scenario", "reset_error"),
    ("plant", "scenario", "mass_scale"),
    ("reference", "amplitude"),
    ("reference", "omega"),
    ("reference", "phase"),
    ("reference", "offset"),
    ("reference", "start"),
    ("gains", "kp"),
    ("gains", "kd"),
    ("schedule", "kp_max"),
    ("schedule", "kd_max"),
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

# Lists of tables whose tables have per-joint fields (each model's PER_JOINT): the list's path and
# the models its tables may be (by ``kind`` when there are several).
PER_AXIS_ITEMS: dict[tuple[str, ...], tuple[type[BaseModel], ...]] = {
    ("reference", "waypoints"): (Waypoint,),
    ("plant", "disturbance", "terms"): (SinusoidTerm, StepTerm),
}


class Config(Strict):
    joints: tuple[Joint, ...] = DEFAULT_JOINTS  # a config without [[joints]] has its model's
    model: ModelSection = SECTIONS[DEFAULT_MODEL]()
    run: RunSection = RunSection()
    timing: TimingSection = TimingSection()
    plant: PlantSection | None = None
    reference: ReferenceSection = SinusoidReference()
    gains: GainsSection = GainsSection()
    schedule: ScheduleSection = ScheduleSection()
    learning: LearningSection = LearningSection()
    limits: LimitsSection = LimitsSection()
    clock: ClockSection = ClockSection()
    safety: SafetySection = SafetySection()
    reset: ResetSection = ResetSection()
    service: ServiceSection = ServiceSection()
    backend: BackendSection = BackendSection()
    # the settings of the plant emulator of backend.name (its control socket, mode, faults to
    # inject), validated by the emulator; no driver sees them. A config for real drives has none.
    emulator: dict[str, Any] = {}
    store: StoreSection = StoreSection()
    output: OutputSection = OutputSection()
    telemetry: TelemetrySection = TelemetrySection()

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @model_validator(mode="before")
    @classmethod
    def _per_joint_defaults(cls, data: Any) -> Any:
        """Per-joint values may be given as one number for every joint; a per-joint setting left
        out takes its default when that default is the same on every joint (so a robot with
        another joint count needs to state only what differs from joint to joint)."""
        if not isinstance(data, dict):
            return data
        for section, kind in DEFAULT_KINDS.items():  # a table that names no kind is of the default's
            if isinstance(data.get(section), dict) and "kind" not in data[section]:
                data = {**data, section: {**data[section], "kind": kind}}
        if "joints" not in data:
            model = data.get("model")
            data = {**data, "joints": model_joints(model.get("kind") if isinstance(model, dict) else DEFAULT_MODEL)}
        joints = data["joints"]
        n = len(joints) if isinstance(joints, list | tuple) else len(DEFAULT_JOINTS)
        return _fill_per_joint(data, n)

    @model_validator(mode="after")
    def _one_value_per_axis(self) -> Config:
        wrong = []
        n = self.n_joints
        names = [j.name for j in self.joints]
        if len(set(names)) != n:
            wrong.append(f"joints: names must be distinct, got {names}")
        kinds = self.model.spec.joint_kinds
        if tuple(j.kind for j in self.joints) != kinds:
            wrong.append(f"joints: model {self.model.kind!r} has joints of kinds {list(kinds)}, "
                         f"the description {[j.kind for j in self.joints]}")
        for path in sorted(PER_AXIS):
            value: Any = self
            for part in path:
                value = getattr(value, part, None)
            if value is not None and len(value) != n:
                wrong.append(f"{'.'.join(path)}: expected {n} values (one per joint), got {len(value)}")
        for path, item, name, value in _item_fields(self):
            if len(value) != n:
                wrong.append(f"{'.'.join(path)}.{item}.{name}: expected {n} values (one per joint), got {len(value)}")
        if self.learning.model == "identified" and self.learning.command_mode != "torque":
            wrong.append("learning.model: 'identified' fits the arm to its torques, and in velocity mode "
                         "(learning.command_mode) the drives' torque is not measured")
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
        if not wrong:  # sizes and the task only of a config whose lists are whole
            wrong += limits_check.config_problems(self, n)
            wrong += task_check.config_problems(self)
        if wrong:
            raise ValueError("; ".join(wrong))
        return self


class ConfigError(Exception):
    """Raised with one line per problem; ``lines`` keeps them apart for the CLI."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


def parse_config(text: str, source: str = "<config>", base_dir: Path | None = None) -> Config:
    """A config from TOML text; ``base_dir`` is the file's folder: the file named by ``extends``
    and every relative path are taken from there (a path set in a base file from that file's
    folder; a default path from this file's, ``anchor_paths``)."""
    data = _layers(_parse_toml(text, source), source, base_dir, ())
    try:
        config = Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(located(problems(exc, TAGS), source, ": ")) from exc
    return config if base_dir is None else anchor_paths(config, base_dir)


def load_config(path: Path) -> Config:
    return parse_config(read_config_text(path), str(path), path.parent)


def effective_toml(config: Config) -> str:
    """The config with every default filled in, as TOML (`railc-hil config show`; what a run
    stores, so a stored run needs no other file to be understood or repeated)."""
    return tomli_w.dumps(config.model_dump(mode="json", exclude_none=True))


# Paths a config may hold, each relative to the folder of the file that sets it.
PATH_KEYS = (("telemetry", "zenoh_config"), ("store", "path"), ("output", "plots_dir"))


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


def _parse_toml(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"{source}: not valid TOML: {exc}"]) from exc
    except (RecursionError, ValueError) as exc:  # arrays nested thousands deep; integers of thousands of digits
        raise ConfigError([f"{source}: not a usable TOML file: {type(exc).__name__}: {exc}"]) from exc


def _layers(data: dict, source: str, folder: Path | None, seen: tuple[Path, ...]) -> dict:
    """``data`` with its relative paths anchored at ``folder``, merged over the file it ``extends``
    (tables merge key by key, see _merge; values and arrays, [[joints]] too, replace). The base
    is read first: which of the backend's options name files is the backend's to say, and this
    file may leave the backend's name to its base."""
    base_name = data.pop("extends", None)
    base = {} if base_name is None else _base(base_name, source, folder, seen)
    if folder is not None:
        _anchor_paths(data, folder, _backend_name(data, base))
    return _merge(base, data)


def _base(base_name: object, source: str, folder: Path | None, seen: tuple[Path, ...]) -> dict:
    """The config ``extends`` names, itself layered (its paths anchored at its own folder)."""
    if not isinstance(base_name, str) or not base_name:
        raise ConfigError([f"{source}: extends: expected the file name of a base config"])
    if folder is None and not Path(base_name).is_absolute():
        raise ConfigError([f"{source}: extends: {base_name!r} is relative, and this config has no folder"])
    base_path = Path(base_name) if Path(base_name).is_absolute() else folder / base_name
    if base_path.resolve() in seen:
        raise ConfigError([f"{source}: extends: {base_path} extends itself (through {len(seen)} file(s))"])
    if not base_path.is_file():
        raise ConfigError([f"{source}: extends: no config at {base_path}"])
    return _layers(_parse_toml(read_config_text(base_path), str(base_path)), str(base_path), base_path.parent,
                   (*seen, base_path.resolve()))


def _backend_name(data: dict, base: dict) -> str:
    """The backend a file's options are for: its own [backend] name, else its base's, else the default's."""
    for layer in (data, base):
        backend = layer.get("backend")
        if isinstance(backend, dict) and isinstance(backend.get("name"), str):
            return backend["name"]
    return BackendSection().name


def _merge(base: dict, over: dict) -> dict:
    """Tables merge key by key, except a table of another ``kind`` ([model], [reference]), which
    replaces the base's: a planar arm inherits none of the de-icing arm's parameters."""
    out = dict(base)
    for key, value in over.items():
        old = out.get(key)
        same_kind = isinstance(old, dict) and isinstance(value, dict) and old.get("kind", value.get("kind")) == \
            value.get("kind", old.get("kind"))
        out[key] = _merge(old, value) if same_kind else value
    return out


def _anchor_paths(data: dict, folder: Path, backend_name: str) -> None:
    """Relative paths set in this file are made absolute against its folder, before merging."""
    base = Path(os.path.normpath(folder.resolve()))
    ref = data.get("reference")
    keys = [*PATH_KEYS, ("reference", "path")] if isinstance(ref, dict) and ref.get("kind") == "csv" else PATH_KEYS
    for section, key in keys:
        table = data.get(section)
        if isinstance(table, dict) and isinstance(table.get(key), str):
            table[key] = str(_anchor(Path(table[key]), base))
    options, settings = path_keys(backend_name)
    backend = data.get("backend")
    if isinstance(backend, dict) and isinstance(backend.get("options"), dict):
        backend["options"] = _anchor_options(backend["options"], base, options)
    if isinstance(data.get("emulator"), dict):
        data["emulator"] = _anchor_options(data["emulator"], base, settings)


def _fill_per_joint(data: dict, n: int) -> dict:
    """A copy of the raw config with per-joint scalars broadcast to n values and, for a robot that
    does not have the de-icing arm's three joints, uniform per-joint defaults filled in for n
    joints (optional sections such as [plant] are left out when the file has none)."""
    out = copy.deepcopy(data)
    for path in PER_AXIS:
        parent: Any = out
        for depth, part in enumerate(path[:-1]):
            if not isinstance(parent, dict):
                break
            if part not in parent and n != len(DEFAULT_JOINTS) and _section_default(path[: depth + 1], out):
                parent[part] = {}  # a section left out, to be filled with defaults for n joints
            parent = parent.get(part)
        if not isinstance(parent, dict):
            continue
        key = path[-1]
        value = parent.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool):
            parent[key] = [float(value)] * n
        elif key not in parent and n != len(DEFAULT_JOINTS) and (default := _uniform_default(path, out)) \
                is not None:
            parent[key] = [default] * n
    _fill_items(out, n)
    return out


def _fill_items(data: dict, n: int) -> None:
    """In the tables of the PER_AXIS_ITEMS lists, in place: per-joint scalars broadcast to n values
    and per-joint fields left out given their default when it is the same on every joint."""
    for path, models in PER_AXIS_ITEMS.items():
        items: Any = data
        for part in path:
            items = items.get(part) if isinstance(items, dict) else None
        for item in items if isinstance(items, list) else ():
            model = _model_of(models, item) if isinstance(item, dict) else None
            if model is None:
                continue
            for key in model.PER_JOINT:
                value = item.get(key)
                default = model.model_fields[key].default
                if isinstance(value, int | float) and not isinstance(value, bool):
                    item[key] = [float(value)] * n
                elif key not in item and isinstance(default, list) and len(set(default)) == 1:
                    item[key] = [float(default[0])] * n


def _model_of(models: tuple[Any, ...], table: Any) -> Any:
    """The model of a table that may be one of several: the only one, or the one its ``kind``
    names (the first when the table is not there; None when it names none: validation then says
    what is wrong)."""
    if len(models) == 1 or not isinstance(table, dict):
        return models[0]
    return next((m for m in models if hasattr(m, "model_fields") and "kind" in m.model_fields
                 and table.get("kind") in typing.get_args(m.model_fields["kind"].annotation)), None)


def _item_fields(config: Config) -> list[tuple[tuple[str, ...], int, str, list[float]]]:
    """(list path, index, field, value) of every per-joint field in the PER_AXIS_ITEMS lists."""
    out = []
    for path in PER_AXIS_ITEMS:
        items: Any = config
        for part in path:
            items = getattr(items, part, None)
        for index, item in enumerate(items or ()):
            out += [(path, index, name, getattr(item, name)) for name in item.PER_JOINT]
    return out


def _field(path: tuple[str, ...], data: Any = None) -> tuple[Any, Any] | None:
    """(type, default) of the config field at ``path``; Optional[X] is seen as X, and a union of
    tables ([model], [reference]) as the member the raw ``data``'s table names by its kind."""
    owner: Any = Config
    kind: Any = None
    default: Any = None
    table = data
    for part in path:
        if hasattr(owner, "model_fields"):
            field = owner.model_fields.get(part)
            if field is None:
                return None
            kind, default = field.annotation, field.default
        elif dataclasses.is_dataclass(owner):
            found = {f.name: f for f in dataclasses.fields(owner)}.get(part)
            if found is None:
                return None
            kind, default = found.type, found.default
        else:
            return None
        table = table.get(part) if isinstance(table, dict) else None
        members = tuple(t for t in typing.get_args(kind) if t is not type(None))
        owner = _model_of(members, table) if members and typing.get_origin(kind) in (typing.Union, types.UnionType) \
            else kind
    return owner, default


def _section_default(path: tuple[str, ...], data: Any) -> bool:
    """Whether a section left out of the file is there anyway (its default is not None)."""
    found = _field(path, data)
    return found is not None and found[1] is not None


def _uniform_default(path: tuple[str, ...], data: Any) -> float | None:
    """The default of a per-joint field when it is the same on every joint, else None."""
    found = _field(path, data)
    default = found[1] if found is not None else None
    if isinstance(default, list | tuple) and default and len(set(default)) == 1:
        return float(default[0])
    return None
def anchor_paths(config: Config, base_dir: Path) -> Config:
    """The config with every relative path taken from ``base_dir``, the config file's folder:
    each ``Path`` field of every section (store.path, output.plots_dir, telemetry.zenoh_config,
    a CSV reference, defaults included) and the keys of [backend.options] and [emulator] that
    the backend and its emulator declare as files (railc_hil.hal.registry.PathKeys). So one
    config file means one store and one set of files, whatever folder a command is typed in."""
    base = Path(os.path.normpath(Path(base_dir).resolve()))
    anchored = _anchor_model(config, base)
    options, settings = path_keys(config.backend.name)
    backend = anchored.backend.model_copy(update={"options": _anchor_options(config.backend.options, base, options)})
    return anchored.model_copy(update={"backend": backend,
                                       "emulator": _anchor_options(config.emulator, base, settings)})


def _anchor(path: Path, base: Path) -> Path:
    # normpath: "configs/../var" prints as "var"; safe because ``base`` has no symlinks left
    return path if path.is_absolute() else Path(os.path.normpath(base / path))


def _anchor_model(model: BaseModel, base: Path) -> Any:
    update = {}
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, Path):
            update[name] = _anchor(value, base)
        elif isinstance(value, BaseModel):
            update[name] = _anchor_model(value, base)
    return model.model_copy(update=update)


def _anchor_options(value: Any, base: Path, keys: PathKeys, key: str = "") -> Any:
    """``value`` (a table, at any depth, and lists) with the paths ``keys`` declares anchored."""
    if isinstance(value, dict):
        return {k: _anchor_options(v, base, keys, k) for k, v in value.items()}
    if isinstance(value, list):
        return [_anchor_options(v, base, keys, key) for v in value]
    if isinstance(value, str) and value and (key in keys.files or (key in keys.named and "/" in value)):
        return str(_anchor(Path(value), base))
    return value
