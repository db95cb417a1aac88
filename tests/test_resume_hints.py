"""Every command the CLI prints as a hint works typed as printed, from another folder too (each is
run here through a shell exactly as printed); `run --resume RUN` continues under the run's own
stored config unless a --config is given, and then says what differs."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

from railc_hil.data.store import Store
from tests.descriptors import descriptor

CLI = str(Path(sys.executable).with_name("railc-hil"))  # the entry point, as a person types its path
FAULT = '[emulator]\nfaults = [{kind = "drive-fault", iteration = 1, sample = 120, axis = 1}]\n'
SHORT = '[timing]\nduration = 0.3\n[learning]\nlaw = "railc"\ninitial = "zero"\n[output]\nplots = false\n'


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([CLI, *args], cwd=cwd, capture_output=True, text=True, timeout=180)


def hint(text: str) -> str:
    """The one command in backquotes of a printed line."""
    (command,) = re.findall(r"`([^`]+)`", text)
    return command


def typed(command: str, cwd: Path) -> subprocess.CompletedProcess:
    """``command`` typed into a shell, as printed."""
    return subprocess.run(command, shell=True, cwd=cwd, capture_output=True, text=True, timeout=180)


def test_the_resume_hint_works_as_typed_from_another_folder(tmp_path) -> None:
    """Before: `railc-hil run --resume 1`, which from the checkout resumed under configs/sim.toml
    and from anywhere else found no config."""
    robot, elsewhere = tmp_path / "robot", tmp_path / "elsewhere"
    robot.mkdir()
    elsewhere.mkdir()
    cfg = robot / "robot.toml"
    cfg.write_text(SHORT + '[store]\npath = "robot.sqlite"\n' + FAULT)
    done = cli("run", "--config", "robot.toml", "--iterations", "3", "--law", "asl-pd", cwd=robot)
    assert done.returncode == 3, done.stderr
    (line,) = [x for x in done.stdout.splitlines() if "completed passes are stored" in x]
    command = hint(line)
    assert command == f"{CLI} run --resume 1 --config {cfg} --law asl-pd --iterations 3"
    cfg.write_text(SHORT + '[store]\npath = "robot.sqlite"\n')  # the cause cleared
    again = typed(command, elsewhere)
    assert again.returncode == 0, again.stderr
    assert "warning: run 1 was started with another config than" in again.stderr
    assert "emulator.faults" in again.stderr
    with Store(robot / "robot.sqlite", read_only=True) as store:
        runs = store.runs()
        assert [(r.id, r.law, r.resumed_from) for r in runs] == [(1, "asl-pd", None), (2, "asl-pd", 1)]
        assert [s.iteration for s in store.summaries(2)] == [1, 2]


def test_without_a_config_a_resume_runs_under_the_runs_own_config(tmp_path, state_directory) -> None:
    """The file it was started with is gone: the stored config (300 samples, 3 passes) runs, from
    the state directory's store; a given config that differs is used, with a warning."""
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT + FAULT)
    assert cli("run", "--config", str(cfg), "--iterations", "3", cwd=tmp_path).returncode == 3
    cfg.unlink()
    done = cli("run", "--resume", "1", "-q", cwd=tmp_path)
    assert done.returncode == 3, done.stderr  # the stored config has the fault in it too: pass 1 again
    other = tmp_path / "other.toml"
    other.write_text(SHORT + "[gains]\nkp = 20.0\n")
    done = cli("run", "--resume", "1", "--config", str(other), "--iterations", "3", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    (warning,) = [x for x in done.stderr.splitlines() if x.startswith("warning:")]
    assert f"than {other}: emulator.faults (" in warning and "gains.kp ([30.0, 30.0, 30.0] -> " \
        "[20.0, 20.0, 20.0])" in warning
    with Store(state_directory / "railc-hil.sqlite", read_only=True) as store:
        assert [(r.resumed_from, r.n_samples) for r in store.runs()] == [(None, 300), (1, 300), (1, 300)]


def test_an_interrupted_default_run_resumes_with_the_printed_command(tmp_path, state_directory) -> None:
    """No --config: the built-in default, stopped by Ctrl-C after its first pass."""
    proc = subprocess.Popen([CLI, "run", "--iterations", "3"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if re.match(r"^\s+0\s", line):
                proc.send_signal(signal.SIGINT)
                break
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    (line,) = [x for x in out.splitlines() if "completed passes are stored" in x]
    command = hint(line)
    assert command == f"{CLI} run --resume 1 --iterations 3"
    again = typed(command, tmp_path)
    assert again.returncode == 0, again.stderr
    assert "continuing at iteration" in again.stdout and "warning" not in again.stderr
    assert os.listdir(tmp_path) == []


def test_the_store_hints_work_as_typed(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(SHORT + '[store]\npath = "s.sqlite"\n')
    assert cli("run", "--config", str(cfg), "--iterations", "2", "-q", cwd=tmp_path).returncode == 0
    pruned = cli("store", "prune", "--config", "c.toml", "--keep-signals", "0", cwd=tmp_path)
    assert pruned.returncode == 0, pruned.stderr
    vacuum = hint(pruned.stdout)
    assert vacuum == f"{CLI} store vacuum --config {cfg}"
    with Store(tmp_path / "s.sqlite") as store:  # a run marked running by this (live) process
        store.create_run(descriptor(), "")
    refused = typed(vacuum, tmp_path.parent)
    assert refused.returncode == 2 and "is marked running" in refused.stderr
    forced = hint(refused.stderr)
    assert forced == f"{CLI} store vacuum --force --config {cfg}"
    assert typed(forced, tmp_path.parent).returncode == 0


def test_a_usage_error_names_a_help_command_that_works(tmp_path) -> None:
    done = cli("config", cwd=tmp_path)
    assert done.returncode == 2
    command = done.stderr.rsplit("(see ", 1)[1].rstrip(")\n")
    assert command == f"{CLI} config --help"
    shown = typed(command, tmp_path)
    assert shown.returncode == 0 and "show" in shown.stdout and "init" in shown.stdout
