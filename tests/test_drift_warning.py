"""`railc-hil run` warns, on one line of stderr, when a law known to drift is asked for more than 20 passes."""

from __future__ import annotations

import pytest

from railc_hil.app.cli import main


@pytest.fixture
def config_file(tmp_path, monkeypatch, short_config_text):
    monkeypatch.chdir(tmp_path)  # the store and plots go under var/ here
    path = tmp_path / "c.toml"
    path.write_text(short_config_text.replace("duration = 0.5", "duration = 0.05").replace(
        "\n[output]\n", "\n[output]\nplots = false\n"))
    return path


def warnings_of(capsys, *argv: str) -> list[str]:
    assert main(["run", *argv]) == 0
    return [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]


def test_drifting_laws_warn_above_20_passes(config_file, capsys) -> None:
    for law in ("railc", "asl-pd"):
        (line,) = warnings_of(capsys, "--config", str(config_file), "--law", law, "--iterations", "21")
        assert law in line and "21" in line and "drift" in line


def test_no_warning_at_20_passes_or_for_a_lasting_law(config_file, capsys) -> None:
    assert warnings_of(capsys, "--config", str(config_file), "--iterations", "20") == []  # railc, as sim.toml
    assert warnings_of(capsys, "--config", str(config_file), "--law", "noilc", "--iterations", "21") == []
