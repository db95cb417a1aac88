"""The run descriptor: what a run is, fixed when the run is created, for everything that reads
the run afterwards (the run table, plots, `runs`, exports, telemetry and its watchers).

    joints        name and kind of each joint, in axis order; the units follow from the kind
                  (revolute: rad, rad/s, N·m; prismatic: m, m/s, N)
    command_mode  "torque" or "velocity": what the backend commands, so the unit of the command
                  and of the learned H (None: not recorded, a run from before schema version 6)
    sample_time   Ts in s;  n_samples: samples per pass
    backend       the backend's name
    law           the law's name, its settings, H^0's kind and its learning gain at the start
    model         the controller's model: its name, parameters and friction
    reference     the reference's kind and the SHA-256 of q_d, qdot_d, qddot_d

One dataclass, built in one place (railc_hil/app/run_descriptor.py) and read back one way: from
the store (``Store.run_info(run).descriptor``) or from JSON (``RunDescriptor.from_json``: a
Zenoh run or profile message, an export), which checks what it is given, since a message may
come from any peer. Nothing that reads a run assumes a joint count, name or unit of its own.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from railc_hil.data.checksum import array_checksum
from railc_hil.hal.description import Joint, Jointed

FORMAT = "railc-hil-run/1"
COMMAND_MODES = ("torque", "velocity")
MAX_JOINTS = 64  # what a descriptor from a peer may declare


class DescriptorError(ValueError):
    """A descriptor that is not one (a malformed message or file); the message says why."""


@dataclass(frozen=True)
class LawInfo:
    name: str
    settings: dict[str, Any] = field(default_factory=dict)  # its settings model, as JSON
    initial: str = "zero"  # H^0: "zero" or "inverse-dynamics"
    learning_gain: float | None = None  # alpha / gamma at the start (None: the law has none)


@dataclass(frozen=True)
class ModelInfo:
    name: str  # the [model] kind
    parameters: dict[str, float] = field(default_factory=dict)
    friction: dict[str, Any] | None = None  # {"viscous": [...], "coulomb": [...]}, None: none modelled


@dataclass(frozen=True)
class ReferenceInfo:
    kind: str
    sha256: str  # reference_digest of its q_d, qdot_d, qddot_d


@dataclass(frozen=True)
class RunDescriptor(Jointed):
    joints: tuple[Joint, ...]
    command_mode: str | None
    sample_time: float
    n_samples: int
    backend: str
    law: LawInfo
    model: ModelInfo
    reference: ReferenceInfo

    @property
    def position_units(self) -> tuple[str, ...]:
        return tuple(j.position_unit for j in self.joints)

    @property
    def velocity_units(self) -> tuple[str, ...]:
        return tuple(j.velocity_unit for j in self.joints)

    @property
    def command_units(self) -> tuple[str, ...]:
        """The unit of the law's output (and of H) per joint: an effort in torque mode, a
        velocity in velocity mode, both, honestly, when the mode was not recorded."""
        if self.command_mode == "torque":
            return tuple(j.effort_unit for j in self.joints)
        if self.command_mode == "velocity":
            return self.velocity_units
        return tuple(f"{j.effort_unit} or {j.velocity_unit}" for j in self.joints)

    def to_json(self) -> dict[str, Any]:
        """The JSON object every message and export carries; each joint also states its units
        (derived, so a reader in another language needs no table of kinds)."""
        units = zip(self.position_units, self.velocity_units, self.command_units)
        return {
            "format": FORMAT,
            "joints": [{"name": j.name, "kind": j.kind, "units": {"position": p, "velocity": v, "command": c}}
                       for j, (p, v, c) in zip(self.joints, units)],
            "command_mode": self.command_mode,
            "sample_time": self.sample_time,
            "n_samples": self.n_samples,
            "backend": self.backend,
            "law": {"name": self.law.name, "settings": self.law.settings, "initial": self.law.initial,
                    "learning_gain": self.law.learning_gain},
            "model": {"name": self.model.name, "parameters": self.model.parameters, "friction": self.model.friction},
            "reference": {"kind": self.reference.kind, "sha256": self.reference.sha256},
        }

    @classmethod
    def from_json(cls, data: Any) -> RunDescriptor:
        """The descriptor of ``to_json``'s object, checked: DescriptorError if it is not one.
        Keys it does not know are ignored (a newer writer may add some), the joints' units are
        derived again from their kinds."""
        if not isinstance(data, Mapping):
            raise DescriptorError(f"run descriptor: expected an object, got {type(data).__name__}")
        if data.get("format") != FORMAT:
            raise DescriptorError(f"run descriptor: format {data.get('format')!r}, this railc-hil reads {FORMAT!r}")
        joints = data.get("joints")
        if not isinstance(joints, list) or not 1 <= len(joints) <= MAX_JOINTS:
            raise DescriptorError(f"run descriptor: joints must be a list of 1 to {MAX_JOINTS} joints")
        values = {**data, "joints": [{k: j.get(k) for k in ("name", "kind")} if isinstance(j, Mapping) else j
                                     for j in joints]}
        try:
            found = _ADAPTER.validate_python({k: values.get(k) for k in _FIELDS})
        except ValidationError as exc:
            problem = exc.errors()[0]
            where = ".".join(str(p) for p in problem["loc"])
            raise DescriptorError(f"run descriptor: {where}: {problem['msg']}") from None
        found.check()
        return found

    def check(self) -> None:
        """What every descriptor must be, whoever made it."""
        names = self.joint_names
        if len(set(names)) != len(names):
            raise DescriptorError(f"run descriptor: joint names must be distinct, got {list(names)}")
        if self.command_mode is not None and self.command_mode not in COMMAND_MODES:
            raise DescriptorError(f"run descriptor: command_mode {self.command_mode!r} is not one of {COMMAND_MODES}")
        if not (math.isfinite(self.sample_time) and self.sample_time > 0 and self.n_samples > 0):
            raise DescriptorError("run descriptor: sample_time and n_samples must be > 0")


_FIELDS = ("joints", "command_mode", "sample_time", "n_samples", "backend", "law", "model", "reference")
_ADAPTER = TypeAdapter(RunDescriptor)


def reference_digest(q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> str:
    """SHA-256 over the checksums of the reference's three signals: two runs with one digest
    followed the same q_d, sample for sample."""
    return hashlib.sha256("".join(array_checksum(np.asarray(a, dtype=np.float64)) for a in (q, qdot, qddot))
                          .encode()).hexdigest()


def recovered(law: str, backend: str, n_axes: int, sample_time: float, n_samples: int,
              config_toml: str) -> RunDescriptor:
    """The descriptor of a run recorded before the store kept one (schema version 6), from its
    columns and its stored config: the joints of its [[joints]] (a run's stored config has them;
    a sweep's base file may not: then joint1..n, revolute), its model, law and settings as the
    file has them. The command mode and the reference's digest were not recorded."""
    try:
        config = tomllib.loads(config_toml)
    except tomllib.TOMLDecodeError:
        config = {}
    joints = _stored_joints(config.get("joints"), n_axes)
    model = config.get("model") if isinstance(config.get("model"), dict) else {}
    learning = config.get("learning") if isinstance(config.get("learning"), dict) else {}
    reference = config.get("reference") if isinstance(config.get("reference"), dict) else {}
    friction = model.get("friction") if isinstance(model.get("friction"), dict) else None
    return RunDescriptor(
        joints, None, sample_time, n_samples, backend,
        LawInfo(law, {k: v for k, v in learning.items() if k not in ("law", "initial")},
                str(learning.get("initial", "unknown")), None),
        ModelInfo(str(model.get("kind", "unknown")),
                  {k: float(v) for k, v in model.items() if isinstance(v, int | float) and not isinstance(v, bool)},
                  friction),
        ReferenceInfo(str(reference.get("kind", "unknown")), "not recorded"))


def _stored_joints(table: Any, n_axes: int) -> tuple[Joint, ...]:
    if isinstance(table, Sequence) and len(table) == n_axes:
        try:
            found = TypeAdapter(tuple[Joint, ...]).validate_python(list(table))
        except ValidationError:
            found = ()
        if len({j.name for j in found}) == n_axes:
            return found
    return tuple(Joint(f"joint{j + 1}") for j in range(n_axes))
