"""Config validation: one line per problem with the TOML path, unknown keys refused."""

from __future__ import annotations

import math
import tomllib

import pytest

from railc_hil.app.config import ConfigError, CsvReference, effective_toml, load_config, parse_config
from tests.conftest import CONFIGS


def problems(text: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(text, "f.toml")
    return info.value.lines


def test_shipped_configs_load() -> None:
    for path in CONFIGS.glob("*.toml"):
        if path.name.startswith("railc-hil") or path.name.endswith("-modbus.toml"):  # register maps are data
            continue
        config = load_config(path)
        assert config.timing.sample_time in (0.001, 0.01, 0.0111), path  # serial.toml: its lines' limit


def test_defaults_are_the_papers_experiment() -> None:
    config = parse_config("")
    assert config.gains.kp == [30.0] * 3 and config.learning.alpha == 0.8
    assert config.timing.duration == pytest.approx(2 * math.pi)
    assert config.model.kind == "deicing-arm" and config.n_joints == 3
    d = config.plant.disturbance  # a file without [plant] gets the default plant, disturbance on from pass 5
    assert d.enabled and d.amplitude == [5.0] * 3 and d.omega == [5.0] * 3 and d.start_iteration == 5


def test_config_show_prints_the_plant_a_file_without_one_gets() -> None:
    """What the run will simulate is in the effective config, the default plant included."""
    shown = tomllib.loads(effective_toml(parse_config("[timing]\nduration = 0.3\n")))
    d = shown["plant"]["disturbance"]
    assert d["enabled"] and d["amplitude"] == d["omega"] == [5.0, 5.0, 5.0] and d["start_iteration"] == 5
    assert shown["plant"]["substeps"] == 1 and shown["plant"]["scenario"]["mass_scale"] == [1.0, 1.0, 1.0]


def test_unknown_key_is_named() -> None:
    assert problems("[gains]\nkpp = [1, 2, 3]\n") == ["f.toml: gains.kpp: unknown key"]


def test_unknown_section_is_named() -> None:
    assert problems("[gainz]\n") == ["f.toml: gainz: unknown key"]


def test_every_bad_field_gets_its_own_line() -> None:
    lines = problems("[timing]\nsample_time = -1\n[learning]\nalpha = 0\nlaw = 'magic'\n")
    assert len(lines) == 3
    assert any(line.startswith("f.toml: timing.sample_time:") for line in lines)
    assert any(line.startswith("f.toml: learning.alpha:") for line in lines)
    assert any(line.startswith("f.toml: learning.law:") for line in lines)


def test_per_axis_lengths() -> None:
    lines = problems("[gains]\nkp = [1.0, 2.0]\n[limits]\ncommand = [1.0, 2.0, 3.0, 4.0]\n")
    assert "f.toml: gains.kp: expected 3 values (one per joint), got 2" in lines
    assert "f.toml: limits.command: expected 3 values (one per joint), got 4" in lines


def test_non_finite_and_negative_values() -> None:
    assert problems("[model.friction]\nviscous = [20.0, nan, 4.0]\n")[0].startswith(
        "f.toml: model.friction.viscous.1:"
    )
    assert problems("[model]\nm1 = -3.0\n")[0].startswith("f.toml: model.m1:")


def test_sample_time_must_be_below_duration() -> None:
    assert problems("[timing]\nsample_time = 1.0\nduration = 0.5\n") == [
        "f.toml: timing.sample_time: must be smaller than timing.duration"
    ]


def test_reference_kind_is_discriminated() -> None:
    lines = problems("[reference]\nkind = 'step'\namplitude = [1.0, 1.0, 1.0]\n")
    assert {line.split(":")[1].strip() for line in lines} == {"reference.period", "reference.rise_time"}


def test_bad_toml_is_one_line() -> None:
    lines = problems("[gains\n")
    assert len(lines) == 1 and "not valid TOML" in lines[0]


def test_csv_path_is_relative_to_config_file(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[reference]\nkind = 'csv'\npath = 'ref.csv'\n")
    ref = load_config(cfg).reference
    assert isinstance(ref, CsvReference) and ref.path == tmp_path / "ref.csv"


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(CONFIGS / "does-not-exist.toml")
