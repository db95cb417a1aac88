"""Backends are found through the entry-point group ``railc_hil.backends`` (name -> factory),
the way python-can finds its interfaces: the core never imports a driver, and a third party
adds one by installing a package. Plant emulators register theirs too: ``railc_hil.emulators``
(the emulator as a process of its own) and ``railc_hil.emulator_controls`` (its side channel)."""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import EntryPoint, entry_points
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from railc_hil.hal.axes import AxisGroup
from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.errors import BackendError

Options = TypeVar("Options", bound=BaseModel)
GROUP = "railc_hil.backends"
EMULATORS = "railc_hil.emulators"
BackendFactory = Callable[[HardwareInfo], AxisGroup]
EmulatorServer = Callable[[HardwareInfo, str], int]  # (description, endpoint) -> exit status; runs until stopped
CONTROLS = "railc_hil.emulator_controls"
# description -> the side channel of the emulator on the backend's wire, or None (the options name none)
ControlFactory = Callable[[HardwareInfo], EmulatorControl | None]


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


def available(group: str = GROUP) -> list[str]:
    return sorted(ep.name for ep in entry_points(group=group))


def create_backend(name: str, info: HardwareInfo) -> AxisGroup:
    found = [ep for ep in entry_points(group=GROUP) if ep.name == name]
    if not found:
        raise BackendError(f"backend.name: no backend {name!r}; installed: {', '.join(available()) or 'none'}")
    factory: BackendFactory = _load(found[0])
    return factory(info)


def emulator_server(kind: str) -> EmulatorServer:
    """The plant emulator that serves a wire protocol (``can``, ``serial``) as its own process."""
    found = [ep for ep in entry_points(group=EMULATORS) if ep.name == kind]
    if not found:
        raise BackendError(f"no plant emulator for {kind!r}; installed: {', '.join(available(EMULATORS)) or 'none'}")
    return _load(found[0])


def emulator_control(name: str, info: HardwareInfo) -> EmulatorControl | None:
    """The controls of the plant emulator behind backend ``name``'s wire, when its options name one:
    registered by the emulator's package under the backend's name, so neither the session nor
    the driver knows how they are reached. None for a backend nobody registered (real hardware
    only, or the in-process ``sim``, which is its own ``AxisGroup.emulator``)."""
    found = [ep for ep in entry_points(group=CONTROLS) if ep.name == name]
    if not found:
        return None
    factory: ControlFactory = _load(found[0])
    return factory(info)


def _load(entry: EntryPoint) -> Callable:
    try:
        return entry.load()
    except ImportError as exc:
        raise BackendError(f"{entry.group} {entry.name!r} is registered but cannot be loaded: {exc}") from exc
