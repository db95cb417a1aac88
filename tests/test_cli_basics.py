"""What an operator meets first: --version, --help (fast, with defaults), JSON lines, a closed
pipe, gain-bound's verdict as an exit status, and a daemon that refuses unstable gains."""

from __future__ import annotations

import json
import re
import sqlite3
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from railc_hil.app.cli import EXIT_PIPE, build_parser, main
from railc_hil.app.config import TelemetrySection
from railc_hil.app.laws import law_specs
from railc_hil.data.store import Store
from railc_hil.telemetry import commands
from tests.conftest import CONFIGS
from tests.test_cli import railc

UNSTABLE = ("sample_time = 0.001 ", "sample_time = 0.01 ")  # Kp = Kd = 30 at 10 ms: the (q2, d3) block diverges


def test_version() -> None:
    done = railc("--version", cwd=Path.cwd())
    assert done.returncode == 0 and done.stdout == f"railc-hil {version('railc-hil')}\n"


def test_building_the_parser_imports_nothing_heavy() -> None:
    """The --help budget (bench/bench_help.py) holds only while these stay out of the parser."""
    heavy = "('numpy', 'pydantic', 'matplotlib', 'zenoh', 'can', 'serial')"
    code = f"import sys; from railc_hil.app.cli import build_parser; build_parser(); " \
           f"print(sorted(m for m in {heavy} if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def subcommands() -> dict:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if a.dest == "command"]
    return sub.choices


def test_every_option_with_a_default_shows_it() -> None:
    for name, p in subcommands().items():
        for action in p._actions:
            if action.option_strings and action.default not in (None, False, "==SUPPRESS==") and action.help:
                assert "default" in action.help, f"{name} {action.option_strings}: {action.help}"


def test_an_unknown_law_is_refused_naming_every_installed_one(capsys) -> None:
    """The laws come from their entry points (railc_hil.laws): the help names none of them, the
    refusal of an unknown one lists what is installed."""
    assert set(law_specs()) >= {"pd", "asl-pd", "railc", "arimoto-p", "arimoto-pd", "noilc"}
    with pytest.raises(SystemExit) as stopped:
        main(["run", "--law", "nope"])
    assert stopped.value.code == 2
    message = capsys.readouterr().err
    for law in law_specs():
        assert re.search(rf"\b{re.escape(law)}\b", message), law


def test_telemetry_defaults_are_the_configs() -> None:
    assert (TelemetrySection().robot, TelemetrySection().arm) == (commands.DEFAULT_ROBOT, commands.DEFAULT_ARM)


def test_bad_law_and_iterations_exit_2(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    done = railc("run", "--config", str(cfg), "--law", "nope", cwd=tmp_path)
    assert done.returncode == 2 and "argument --law: invalid choice: 'nope'" in done.stderr
    done = railc("run", "--config", str(cfg), "--iterations", "0", cwd=tmp_path)
    assert done.returncode == 2 and "argument --iterations: '0' is not a whole number >= 1" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "var").exists()


def test_json_lines_carry_the_run_id(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace('plots_dir = "var/plots"', 'plots_dir = "var/plots"\nplots = false'))
    for expected in (1, 2):
        done = railc("run", "--config", str(cfg), "--iterations", "2", "--json", cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        rows = [json.loads(line) for line in done.stdout.splitlines()]
        assert [(r["run_id"], r["iteration"]) for r in rows] == [(expected, 0), (expected, 1)]
    listed = railc("runs", "--config", str(cfg), "--json", cwd=tmp_path)
    runs = [json.loads(line) for line in listed.stdout.splitlines()]
    assert [(r["run_id"], r["iterations"], r["status"], r["law"]) for r in runs] == \
        [(1, 2, "completed", "railc"), (2, 2, "completed", "railc")]


def test_a_closed_pipe_is_no_traceback(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    with Store(tmp_path / "var" / "railc-hil.sqlite"):
        pass
    with sqlite3.connect(tmp_path / "var" / "railc-hil.sqlite") as db:  # more rows than a pipe buffers
        db.executemany("INSERT INTO runs (created_at, law, backend, n_axes, sample_time, n_samples, config_toml,"
                       " status) VALUES ('2024-01-01T00:00:00', 'railc', 'sim', 3, 0.001, 10, '', 'completed')",
                       [()] * 3000)
    proc = subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", "runs", "--config", str(cfg)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    head = [proc.stdout.readline() for _ in range(3)]
    proc.stdout.close()  # `| head -3` exits
    assert proc.wait(timeout=60) == EXIT_PIPE
    assert head[1].split()[0] == b"1" and proc.stderr.read() == b""


@pytest.mark.parametrize("unstable", [False, True])
def test_gain_bound_states_one_factor_and_fails_when_unstable(tmp_path, short_config_text, unstable) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace(*UNSTABLE) if unstable else short_config_text)
    done = railc("gain-bound", "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == (1 if unstable else 0), done.stderr
    assert ("(UNSTABLE)" in done.stdout) == unstable
    (factor,) = re.findall(r"scaled together by a factor s < ([0-9.]+)", done.stdout)
    assert (float(factor) < 1) == unstable
    assert "Kp <" not in done.stdout and "Kd <" not in done.stdout  # no second, independent limit


UNSTABLE_LINE = ("error: gains Kp = [30.0, 30.0, 30.0], Kd = [30.0, 30.0, 30.0] make the sampled loop unstable at "
                 "Ts = 0.01 s with the masses within [0.7, 1.4] x the model's (model.mass_uncertainty)")


def test_daemon_refuses_unstable_gains(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace(*UNSTABLE))
    done = railc("daemon", "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == 2
    (line,) = done.stderr.splitlines()
    assert line.startswith(UNSTABLE_LINE) and "scaled together by a factor s < 0.611 " in line, line
    assert not (tmp_path / "var").exists()  # no run was recorded


def test_run_refuses_unstable_gains_as_the_daemon_does(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace(*UNSTABLE))
    done = railc("run", "--config", str(cfg), "--iterations", "1", cwd=tmp_path)
    assert done.returncode == 2 and done.stdout == ""
    (line,) = done.stderr.splitlines()
    assert line.startswith(UNSTABLE_LINE) and line.endswith("refused (`run --allow-unstable` runs them on an "
                                                            "emulated plant)"), line
    assert not (tmp_path / "var").exists()  # nothing stored, no plots folder made


def test_allow_unstable_runs_them_on_the_emulator(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace(*UNSTABLE))
    done = railc("run", "--config", str(cfg), "--iterations", "1", "--allow-unstable", "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    (warning,) = [x for x in done.stderr.splitlines() if "make the sampled loop unstable" in x]
    assert warning.endswith("running them anyway (--allow-unstable)")
    (row,) = [json.loads(line) for line in done.stdout.splitlines()]
    assert row["status"] == "completed"


def test_allow_unstable_is_refused_on_real_axes(tmp_path) -> None:
    """A CAN backend with no emulator behind it (no control socket): the flag itself is refused."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'extends = "{CONFIGS / "sim.toml"}"\n[timing]\nduration = 0.5\n[store]\npath = "var/s.sqlite"\n'
                   '[backend]\nname = "can"\n[backend.options]\ninterface = "virtual"\nchannel = "nowhere"\n'
                   "node_ids = [1, 2, 3]\n")
    done = railc("run", "--config", str(cfg), "--allow-unstable", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.splitlines() == ["error: --allow-unstable: backend 'can' drives real axes (no emulator behind "
                                        "it); only an emulated plant may run gains its sampled loop cannot take"]
    assert not (tmp_path / "var").exists()
