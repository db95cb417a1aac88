"""Backends are found through the entry-point group ``railc_hil.backends`` (name -> ``Backend``),
the way python-can finds its interfaces: the core never imports a driver, and a third party
adds one by installing a package. Plant emulators register an ``Emulator`` under
``railc_hil.emulators``, by the name of the backend whose wire they serve: as a process of its
own (`railc-hil sim-plant NAME`), its side channel, or the backend itself in process (``sim``).
Learning laws (``railc_hil.laws``) and arm models (``railc_hil.models``) are found the same
way, through ``installed``. Each declares what the core must know of it and nothing else: a
backend which of its options name files, an emulator which of its settings do."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import EntryPoint, EntryPoints, entry_points
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from railc_hil.hal.axes import AxisGroup
from railc_hil.hal.description import EmulatorInfo, HardwareInfo
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.errors import BackendError

Options = TypeVar("Options", bound=BaseModel)
GROUP = "railc_hil.backends"
EMULATORS = "railc_hil.emulators"


@dataclass(frozen=True)
class PathKeys:
    """Which keys of a table (at any depth, and in lists) name files, so the config anchors a
    relative one at the folder of the file that set it: ``files`` always, ``named`` only with a
    folder part (a bare name is the system's to look up: ``library = "DMC2610.dll"`` for the
    dynamic loader, ``ports = ["COM3"]``)."""

    files: frozenset[str] = frozenset()
    named: frozenset[str] = frozenset()


@dataclass(frozen=True)
class Backend:
    """What a backend package registers under ``railc_hil.backends``."""

    create: Callable[[HardwareInfo], AxisGroup]  # the axes of [backend.options] (not opened)
    paths: PathKeys = PathKeys()  # its [backend.options] keys that name files


@dataclass(frozen=True)
class Emulator:
    """What a plant emulator registers under ``railc_hil.emulators``, by its backend's name. Each
    part is optional: ``serve`` runs it as its own process until SIGTERM / SIGINT (``wire``: where,
    `sim-plant NAME --wire W`, None for its own default) and returns the exit status; ``control``
    is the client of its side channel (None when [emulator] names none: the session resets by a
    move); ``create`` makes it the backend itself, in process."""

    serve: Callable[[EmulatorInfo[Any], str | None], int] | None = None
    control: Callable[[EmulatorInfo[Any]], EmulatorControl | None] | None = None
    create: Callable[[EmulatorInfo[Any]], AxisGroup] | None = None
    paths: PathKeys = PathKeys()  # its [emulator] keys that name files
    wire: str = ""  # what --wire is for it, for help and messages


def problems(exc: ValidationError, tags: frozenset[str] = frozenset()) -> list[tuple[str, str]]:
    """(dotted TOML path, message) of each problem in a pydantic error, worded as every config,
    options and data-file error is: "unknown key" for a key the model lacks, a validator's own
    message without pydantic's prefix, and neither validator names nor the ``tags`` of
    discriminated unions (a model's kind) in the path."""
    out = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-") and p not in tags)
        unknown = err["type"] in ("extra_forbidden", "unexpected_keyword_argument")
        wrong_type = STRICT_TYPES.get(err["type"])
        if unknown:
            msg = "unknown key"
        elif wrong_type is not None:  # strict mode: "0.8" for a number, 1 for a boolean
            msg = f"expected {wrong_type}, got {_toml_value(err.get('input'))}"
        else:
            msg = err["msg"].removeprefix("Value error, ")
        out.append((loc, msg))
    return out


# pydantic's strict type errors, worded for a TOML file
STRICT_TYPES = {"float_type": "a number", "int_type": "an integer", "bool_type": "true or false"}


def _toml_value(value: object) -> str:
    """What a TOML file said, as TOML writes it: the string "0.8", true, 2.0, an array."""
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, bool):
        return str(value).lower()
    return "a table" if isinstance(value, dict) else ("an array" if isinstance(value, list | tuple) else repr(value))


def options_error(exc: ValidationError, prefix: str = "backend.options") -> BackendError:
    """A backend's pydantic error as one BackendError, each problem with its TOML path."""
    return BackendError("; ".join(located(problems(exc), prefix, ".")))


def located(found: list[tuple[str, str]], prefix: str, joiner: str) -> list[str]:
    """Problems as lines under ``prefix`` (a TOML path or a file name); a model-level check
    without a path names its own fields, several per message."""
    lines = []
    for loc, msg in found:
        if loc:
            lines.append(f"{prefix}{joiner}{loc}: {msg}")
        else:
            lines.extend(f"{prefix}{joiner}{part}" for part in msg.split("; "))
    return lines


def validated_options(model: type[Options], info: HardwareInfo) -> Options:
    """``[backend.options]`` checked against a backend's own pydantic model: every side of a wire
    protocol (driver and emulator) validates its options the same way."""
    try:
        return model.model_validate(dict(info.options))
    except ValidationError as exc:
        raise options_error(exc) from exc


def validated_settings(model: type[Options], info: EmulatorInfo[Any]) -> Options:
    """An emulator's ``[emulator]`` table checked against its own pydantic model."""
    try:
        return model.model_validate(dict(info.settings))
    except ValidationError as exc:
        raise options_error(exc, "emulator") from exc


def backends() -> list[str]:
    """Every name ``backend.name`` may take: the drivers' and the in-process emulators'."""
    emulators = [ep.name for ep in _group(EMULATORS) if _load_named(EMULATORS, ep.name).create is not None]
    return sorted({ep.name for ep in _group(GROUP)} | set(emulators))


def backend(name: str) -> Backend | None:
    """The backend registered as ``name``; None for an in-process emulator's name (``sim``)."""
    found = _load_named(GROUP, name)
    if found is None and (emulator(name) is None or emulator(name).create is None):
        raise BackendError(f"backend.name: no backend {name!r}; installed: {', '.join(backends()) or 'none'}")
    return found


def emulator(name: str) -> Emulator | None:
    """The plant emulator registered under backend ``name``, or None (real hardware only)."""
    return _load_named(EMULATORS, name)


def create_backend(name: str, hardware: HardwareInfo, emulation: EmulatorInfo[Any]) -> AxisGroup:
    """The axes of backend ``name``: a driver's from ``hardware``, an in-process emulator's from
    ``emulation`` (the same description, the plant and [emulator])."""
    found = backend(name)
    if found is not None:
        return found.create(hardware)
    made = emulator(name)
    assert made is not None and made.create is not None  # backend() knows the name
    return made.create(emulation)


def emulator_server(name: str) -> Emulator:
    """The plant emulator that serves backend ``name``'s wire as a process of its own."""
    found = emulator(name)
    if found is None or found.serve is None:
        serving = [ep.name for ep in _group(EMULATORS) if _load_named(EMULATORS, ep.name).serve is not None]
        raise BackendError(f"sim-plant: no plant emulator serves {name!r}; installed: {', '.join(serving) or 'none'}")
    return found


def emulator_control(name: str, emulation: EmulatorInfo[Any]) -> EmulatorControl | None:
    """The controls of the plant emulator behind backend ``name``'s wire, when its [emulator]
    names its side channel: neither the session nor the driver knows how they are reached. None
    for real hardware only, or for the in-process ``sim``, which is its own ``AxisGroup.emulator``."""
    found = emulator(name)
    return found.control(emulation) if found is not None and found.control is not None else None


def path_keys(name: str) -> tuple[PathKeys, PathKeys]:
    """(the [backend.options] keys, the [emulator] keys) of backend ``name`` that name files;
    nothing for a name nothing is installed under (the config refuses it when it is used)."""
    found, made = _load_named(GROUP, name), emulator(name)
    return (found.paths if found is not None else PathKeys()), (made.paths if made is not None else PathKeys())


@functools.cache
def _entry_points() -> EntryPoints:
    """Every installed entry point, read once: each look-up then selects its group (a scan of the
    installed packages per group would cost tens of ms each)."""
    return entry_points()


def _group(group: str) -> list[EntryPoint]:
    return sorted(_entry_points().select(group=group), key=lambda ep: ep.name)


@functools.cache
def _load_named(group: str, name: str) -> Any:
    """The entry ``name`` of ``group``, loaded (only it: a driver's bus library is imported only
    when that driver is used), or None."""
    found = [ep for ep in _group(group) if ep.name == name]
    return _load(found[-1]) if found else None


T = TypeVar("T")


@functools.cache
def installed(group: str) -> dict[str, Any]:
    """Every entry of ``group``, loaded, by name (once per process: what is installed does not
    change while it runs). A registered entry that cannot be loaded is a BackendError."""
    return {ep.name: _load_named(group, ep.name) for ep in _group(group)}


def named_specs(group: str, kind: type[T]) -> dict[str, T]:
    """Every entry of ``group``, each checked to be a ``kind`` whose ``name`` is its entry's (a
    law or an arm registered under another name would be stored and found under the wrong one)."""
    specs = installed(group)
    wrong = [name for name, spec in specs.items() if not isinstance(spec, kind) or spec.name != name]
    if wrong:
        raise RuntimeError(f"{group}: entries {wrong} are not the {kind.__name__} of their name")
    return specs


def _load(entry: EntryPoint) -> Any:
    try:
        return entry.load()
    except ImportError as exc:
        raise BackendError(f"{entry.group} {entry.name!r} is registered but cannot be loaded: {exc}") from exc
