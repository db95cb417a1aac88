"""A number in the config is a TOML number: a string ("0.8"), a boolean or an array where a number
is meant is refused with one line naming the field, for every numeric field of every section;
an integer where a float is meant is still that float."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Annotated, Any

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from railc_hil.app.config import Config, ConfigError, parse_config


def _members(kind: Any) -> list[Any]:
    """The types a field can hold: Annotated and Optional unwrapped, a union's members."""
    while typing.get_origin(kind) is Annotated:
        kind = typing.get_args(kind)[0]
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        return [m for a in typing.get_args(kind) if a is not type(None) for m in _members(a)]
    return [kind]


def numeric_fields(owner: Any = Config, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], type, bool, Any]]:
    """(path, int or float, whether a list of them, default) of every numeric field below ``owner``;
    a discriminated section by its default's kind (the de-icing arm, the sinusoid)."""
    if isinstance(owner, type) and issubclass(owner, BaseModel):
        fields = [(n, f.annotation, f.get_default(call_default_factory=True)) for n, f in owner.model_fields.items()]
    elif dataclasses.is_dataclass(owner):
        hints = typing.get_type_hints(owner, include_extras=True)
        fields = [(f.name, hints[f.name], f.default) for f in dataclasses.fields(owner)]
    else:
        return []
    found = []
    for name, annotation, default in fields:
        for kind in _members(annotation):
            origin = typing.get_origin(kind)
            if origin in (list, tuple):
                items = {m for a in typing.get_args(kind) if a is not Ellipsis for m in _members(a)}
                if len(items) == 1 and (item := items.pop()) in (int, float):  # not an array of tables
                    found.append(((*path, name), item, True, default))
            elif kind in (int, float):
                found.append(((*path, name), kind, False, default))
            elif kind is not bool and (isinstance(kind, type) and issubclass(kind, BaseModel)
                                       or dataclasses.is_dataclass(kind)):
                if default is not None and type(default) is not kind:
                    continue  # another member of a discriminated union than the default's
                found.extend(numeric_fields(kind, (*path, name)))
    return found


FIELDS = numeric_fields()


def toml_with(path: tuple[str, ...], value: Any) -> str:
    """A config file that sets only the key at ``path``."""
    data: dict = {}
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {})
    node[path[-1]] = value
    return tomli_w.dumps(data)


def test_every_section_s_numbers_are_found() -> None:
    names = {".".join(p) for p, *_ in FIELDS}
    assert {"learning.alpha", "timing.sample_time", "run.iterations", "gains.kp", "plant.scenario.seed",
            "plant.scenario.mass_scale", "telemetry.sample_rate", "learning.noilc.gamma", "clock.priority",
            "service.passes", "store.signal_retention", "model.m1"} <= names
    assert len(FIELDS) > 60


NOT_NUMBERS = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),  # "0.8": a number in a string
    st.integers(-10**6, 10**6).map(str),
    st.text(max_size=8),
    st.booleans(),
    st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=2),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(field=st.sampled_from(FIELDS), bad=NOT_NUMBERS, position=st.integers(0, 2))
def test_a_value_that_is_not_a_toml_number_is_refused_naming_the_field(field, bad, position) -> None:
    path, kind, is_list, default = field
    where = ".".join(path)
    if is_list:
        if isinstance(bad, list):
            return  # an array in an array of numbers: the same refusal as a string, drawn already
        n = len(default) if isinstance(default, list | tuple) and default else 3
        values = [float(x) if kind is float else int(x) for x in (default or [1] * n)]
        position %= len(values)
        values[position] = bad
        text, named = toml_with(path, values), f"f.toml: {where}.{position}: expected"
    else:
        text, named = toml_with(path, bad), f"f.toml: {where}: expected"
    with pytest.raises(ConfigError) as refused:
        parse_config(text, "f.toml")
    assert any(line.startswith(named) for line in refused.value.lines), (text, refused.value.lines)


INTEGRAL_FLOATS = [f for f in FIELDS if f[1] is float and not f[2] and isinstance(f[3], float) and f[3].is_integer()
                   and f[3] != 0]


@settings(max_examples=100, deadline=None)
@given(field=st.sampled_from(INTEGRAL_FLOATS))
def test_an_integer_where_a_float_is_meant_is_that_float(field) -> None:
    path, _, _, default = field
    config = parse_config(toml_with(path, int(default)), "f.toml")
    value: Any = config
    for part in path:
        value = getattr(value, part)
    assert value == default and isinstance(value, float)


LISTS = [f for f in FIELDS if f[2] and isinstance(f[3], list | tuple) and f[3]]


@pytest.mark.parametrize("field", LISTS, ids=[".".join(f[0]) for f in LISTS])
def test_every_list_of_numbers_is_a_toml_array(field) -> None:
    """Strict mode takes a tuple only as a tuple: each list or tuple field (model.mass_uncertainty)
    reads its default written as the TOML array it is in a file."""
    path, _, _, default = field
    config = parse_config(toml_with(path, list(default)), "f.toml")
    value: Any = config
    for part in path:
        value = getattr(value, part)
    assert list(value) == list(default)


def test_the_line_says_what_the_file_said() -> None:
    with pytest.raises(ConfigError) as refused:
        parse_config('[learning]\nalpha = "0.8"\n[run]\niterations = 2.0\n[learning.guard]\nenabled = 1\n', "f.toml")
    assert sorted(refused.value.lines) == ["f.toml: learning.alpha: expected a number, got the string '0.8'",
                                           "f.toml: learning.guard.enabled: expected true or false, got 1",
                                           "f.toml: run.iterations: expected an integer, got 2.0"]
