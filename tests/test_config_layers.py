"""Config overlays (`extends`), the effective config (`config show`) and per-joint values."""

from __future__ import annotations

import pytest

from railc_hil.app.cli import main
from railc_hil.app.config import ConfigError, effective_toml, load_config, parse_config
from tests.conftest import CONFIGS

SHIPPED = sorted(p.name for p in CONFIGS.glob("*.toml") if p.name != "dcs303-modbus.toml")


def write(folder, name: str, text: str):
    path = folder / name
    path.write_text(text)
    return path


def test_an_overlay_changes_only_what_it_names(tmp_path) -> None:
    write(tmp_path, "base.toml", "[gains]\nkp = [1.0, 2.0, 3.0]\nkd = [4.0, 5.0, 6.0]\n[run]\niterations = 3\n")
    leaf = write(tmp_path, "leaf.toml", 'extends = "base.toml"\n[gains]\nkd = [7.0, 8.0, 9.0]\n')
    config = load_config(leaf)
    assert config.gains.kp == [1.0, 2.0, 3.0] and config.gains.kd == [7.0, 8.0, 9.0]
    assert config.run.iterations == 3


def test_extends_is_relative_to_the_file_and_chains(tmp_path) -> None:
    (tmp_path / "a").mkdir()
    write(tmp_path, "root.toml", "[run]\niterations = 5\n")
    write(tmp_path / "a", "mid.toml", 'extends = "../root.toml"\n[learning]\nalpha = 0.5\n')
    leaf = write(tmp_path, "leaf.toml", 'extends = "a/mid.toml"\n')
    config = load_config(leaf)
    assert config.run.iterations == 5 and config.learning.alpha == 0.5


def test_a_cycle_and_a_missing_base_are_one_line_each(tmp_path) -> None:
    write(tmp_path, "x.toml", 'extends = "y.toml"\n')
    y = write(tmp_path, "y.toml", 'extends = "x.toml"\n')
    with pytest.raises(ConfigError, match="extends itself"):
        load_config(y)
    with pytest.raises(ConfigError, match="extends: no config at"):
        load_config(write(tmp_path, "z.toml", 'extends = "nope.toml"\n'))


def test_a_model_of_another_kind_replaces_the_base_model(tmp_path) -> None:
    leaf = write(tmp_path, "leaf.toml", f'extends = "{CONFIGS / "planar-2link.toml"}"\n')
    config = load_config(leaf)
    assert config.model.kind == "planar-2link" and not hasattr(config.model, "m3")


@pytest.mark.parametrize("name", SHIPPED)
def test_the_effective_config_reads_back_as_the_same_config(name) -> None:
    config = load_config(CONFIGS / name)
    assert parse_config(effective_toml(config)) == config


def test_config_show_prints_every_default(tmp_path, capsys) -> None:
    leaf = write(tmp_path, "leaf.toml", f'extends = "{CONFIGS / "sim.toml"}"\n')
    assert main(["config", "show", "--config", str(leaf)]) == 0
    shown = capsys.readouterr().out
    for section in ("[reset]", "[safety]", "[clock]", "[service]", "[telemetry]", "[learning.guard]"):
        assert section in shown  # sections sim.toml leaves to their defaults


def test_one_number_stands_for_every_joint() -> None:
    config = parse_config("[safety]\nvelocity_max = 7.5\n")
    assert config.safety.velocity_max == [7.5, 7.5, 7.5]


def test_a_robot_of_two_joints_must_state_its_non_uniform_defaults() -> None:
    text = ('[[joints]]\nname = "a"\n[[joints]]\nname = "b"\n[model]\nkind = "planar-2link"\n'
            "[gains]\nkp = 3.0\nkd = 1.0\n[reference]\namplitude = 0.5\nomega = 2.0\nphase = 0.0\noffset = 0.0\n")
    with pytest.raises(ConfigError) as caught:
        parse_config(text, "two.toml")
    lines = caught.value.lines
    assert "two.toml: reset.kd: expected 2 values (one per joint), got 3" in lines
    assert not any("velocity_max" in line for line in lines)  # a uniform default fills in for two joints


def test_joint_kinds_must_match_the_model() -> None:
    text = '[[joints]]\nname = "q1"\n[[joints]]\nname = "q2"\n[[joints]]\nname = "d3"\nkind = "revolute"\n'
    with pytest.raises(ConfigError, match="joints: model 'deicing-arm' has joints of kinds"):
        parse_config(text)
