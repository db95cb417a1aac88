"""What a sweep sweeps: ``--set KEY=VALUES`` parsed, the scenarios (the grid or seeded draws),
and each scenario's config, validated, with a refusal that names the key at fault.

KEY is a key of the config, dotted as in the TOML. VALUES are separated by commas; each is a TOML
value (numbers, [vectors], true/false) or else a bare word (``learning.law=railc,railc-q``).
``LOW..HIGH`` (numbers, or vectors of one length) is a range, for ``--samples`` only: uniform,
integer when both ends are integers, per component for vectors. Without ``--samples`` the
scenarios are the Cartesian grid of the value lists, the first --set varying slowest; with it,
every scenario draws each key (a value list with equal chances) from one seeded generator.
"""

from __future__ import annotations

import copy
import itertools
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from railc_hil.app.config import Config


class SweepError(Exception):
    """A sweep that cannot run as asked; the message is one line naming what is wrong."""


@dataclass(frozen=True)
class Assignment:
    """One ``--set KEY=VALUES``: a list of values, or a range LOW..HIGH (``values`` is None)."""

    key: str
    text: str  # as given, for messages
    values: tuple[Any, ...] | None = None
    low: Any = None
    high: Any = None

    @property
    def is_range(self) -> bool:
        return self.values is None


def _split(text: str, separator: str) -> list[str]:
    """``text`` split at ``separator`` outside brackets."""
    parts, depth, start, i = [], 0, 0, 0
    while i < len(text):
        c = text[i]
        depth += c == "["
        depth -= c == "]"
        if depth == 0 and text.startswith(separator, i):
            parts.append(text[start:i])
            i += len(separator)
            start = i
            continue
        i += 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def _value(text: str) -> Any:
    """A TOML value, or the text itself as a bare word."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _numeric(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def parse_assignment(text: str) -> Assignment:
    key, sep, rhs = text.partition("=")
    key, rhs = key.strip(), rhs.strip()
    if not sep or not key or not rhs:
        raise SweepError(f"--set {text}: expected KEY=VALUES, e.g. learning.alpha=0.4,0.8")
    items = _split(rhs, ",")
    if any(not item for item in items):
        raise SweepError(f"--set {key}: an empty value in {rhs!r}")
    ranges = [_split(item, "..") for item in items]
    if all(len(r) == 1 for r in ranges):
        return Assignment(key, text, values=tuple(_value(item) for item in items))
    if len(items) != 1 or len(ranges[0]) != 2:
        raise SweepError(f"--set {key}: one range LOW..HIGH, or a list of values, not both")
    low, high = (_value(x) for x in ranges[0])
    pairs = list(zip(low, high)) if isinstance(low, list) and isinstance(high, list) else [(low, high)]
    if isinstance(low, list) != isinstance(high, list) or (isinstance(low, list) and len(low) != len(high)):
        raise SweepError(f"--set {key}: range ends {ranges[0][0]} and {ranges[0][1]} differ in shape")
    if not all(_numeric(a) and _numeric(b) for a, b in pairs):
        raise SweepError(f"--set {key}: a range needs numbers (or vectors of numbers) at both ends")
    if any(a > b for a, b in pairs):
        raise SweepError(f"--set {key}: range {rhs} runs downwards")
    return Assignment(key, text, low=low, high=high)


def _uniform(low: Any, high: Any, rng: np.random.Generator) -> Any:
    if isinstance(low, list):
        return [_uniform(a, b, rng) for a, b in zip(low, high)]
    if isinstance(low, int) and isinstance(high, int):
        return int(rng.integers(low, high, endpoint=True))
    return float(rng.uniform(low, high))


def scenarios(assignments: list[Assignment], samples: int | None, seed: int) -> list[dict[str, Any]]:
    """The swept values of each scenario, in order: the grid, or ``samples`` seeded draws."""
    if samples is None:
        ranged = next((a for a in assignments if a.is_range), None)
        if ranged is not None:
            raise SweepError(f"--set {ranged.key}: a range LOW..HIGH needs --samples M")
        keys = [a.key for a in assignments]
        return [dict(zip(keys, combo)) for combo in itertools.product(*(a.values for a in assignments))]
    rng = np.random.default_rng(seed)
    return [
        {a.key: (_uniform(a.low, a.high, rng) if a.is_range else a.values[int(rng.integers(len(a.values)))])
         for a in assignments}
        for _ in range(samples)
    ]


def _refused(overrides: dict[str, Any], err: Any) -> SweepError:
    """Pydantic's first complaint about a scenario, led by the assignment it is about (all of
    the scenario's, when it is about none of them alone)."""
    loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-after"))
    msg = err["msg"].removeprefix("Value error, ")
    problem = f"{loc}: {msg}" if loc else msg.split("; ")[0]
    named = problem.split(":")[0]
    culprits = {k: v for k, v in overrides.items() if named == k or named.startswith(k + ".")} or overrides
    return SweepError(f"--set {shown(culprits)}: {problem}")


def shown(overrides: dict[str, Any]) -> str:
    return ", ".join(f"{k}={format_value(v)}" for k, v in overrides.items())


def format_value(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ",".join(format_value(v) for v in value) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)


def scenario_config(base: dict, overrides: dict[str, Any]) -> Config:
    """The base config (a model_dump) with the swept values set; SweepError names the key of a
    value the config refuses, or a key it does not have."""
    data = copy.deepcopy(base)
    for key, value in overrides.items():
        *path, leaf = key.split(".")
        node = data
        for part in path:
            node = node.get(part) if isinstance(node, dict) else None
            if not isinstance(node, dict):
                raise SweepError(f"--set {key}: the configuration has no table {part!r} there")
        if leaf not in node:
            raise SweepError(f"--set {key}: the configuration has no key {leaf!r} there")
        if isinstance(node[leaf], dict):
            raise SweepError(f"--set {key}: is a table; name one of its keys ({', '.join(node[leaf])})")
        node[leaf] = value
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise _refused(overrides, exc.errors()[0]) from exc
