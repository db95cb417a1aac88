"""The help as an operator reads it: every command and every argument says what it does, in an
80-column terminal (tmux) too; a command of actions typed alone names them; README's command
table lists every command."""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator

import pytest

from railc_hil.app.cli import build_parser
from tests.conftest import ROOT
from tests.test_cli import railc


def parsers(parser: argparse.ArgumentParser, name: str = "railc-hil") -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """Every (command line, parser) below ``parser``, nested actions (config show, store prune) too."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from parsers(sub, f"{name} {sub_name}")


def test_every_command_and_argument_says_what_it_does() -> None:
    found = list(parsers(build_parser()))
    assert len(found) > 20
    for name, parser in found:
        assert parser.description, f"{name}: no description"
        for action in parser._actions:
            assert action.help and action.help != argparse.SUPPRESS, f"{name} {action.dest}: no help"
            if isinstance(action, argparse._SubParsersAction):
                listed = {a.dest for a in action._choices_actions}
                assert listed == set(action.choices), f"{name}: commands without a line in the list"
                assert all(a.help for a in action._choices_actions), name


@pytest.mark.parametrize("command", ["config", "store"])
def test_a_command_of_actions_alone_names_its_actions(tmp_path, command) -> None:
    done = railc(command, cwd=tmp_path)
    assert done.returncode == 2
    actions = {"config": "show, init", "store": "prune, vacuum, check, recover, replay"}[command]
    assert done.stderr.startswith(f"railc-hil {command}: choose an action: {actions} (see ")
    assert done.stderr.endswith(f" {command} --help)\n") and "config_command" not in done.stderr


def test_readmes_command_table_lists_every_command() -> None:
    readme = (ROOT / "README.md").read_text()
    table = readme[readme.index("## Commands"):readme.index("`railc-hil --version` prints")]
    listed = set(re.findall(r"^\| `([a-z-]+(?: [a-z]+)?)", table, flags=re.M))
    listed |= {m.split()[0] for m in listed}
    expected = {name.removeprefix("railc-hil ") for name, _ in parsers(build_parser()) if name != "railc-hil"}
    assert expected - listed == set(), "commands missing from README's table"
    assert "`monitor --fleet" in table and "`[service]`" in readme


@pytest.fixture
def terminal_80(tmp_path):
    """Type a command in a fresh 80x50 tmux pane; the screen once it is done."""
    if shutil.which("tmux") is None:
        pytest.skip("tmux is not installed")
    socket = f"railc-help-{uuid.uuid4().hex[:8]}"

    def run(command: str) -> str:
        line = f"cd {tmp_path} && {sys.executable} -m railc_hil.app.cli {command}; echo EXIT=$?; sleep 30"
        subprocess.run(["tmux", "-L", socket, "new-session", "-d", "-x", "80", "-y", "50", line], check=True)
        deadline = time.monotonic() + 60
        screen = ""
        while time.monotonic() < deadline and "EXIT=" not in screen:
            time.sleep(0.1)
            screen = subprocess.run(["tmux", "-L", socket, "capture-pane", "-p", "-J"], capture_output=True,
                                    text=True, check=True).stdout
        subprocess.run(["tmux", "-L", socket, "kill-server"], check=False, capture_output=True)
        return screen

    yield run
    subprocess.run(["tmux", "-L", socket, "kill-server"], check=False, capture_output=True)


@pytest.mark.parametrize("command", ["--help", "monitor --help", "history-server --help", "web --help",
                                     "foxglove --help", "fetch-profile --help", "export --help", "config --help"])
def test_the_help_reads_in_an_80_column_terminal(terminal_80, command) -> None:
    """Each line fits (-J joins what tmux wrapped: a joined line longer than 80 was wrapped), the
    command's own sentence is there, and no argument is listed bare."""
    screen = terminal_80(command)
    assert "EXIT=0" in screen, screen
    lines = screen[:screen.index("EXIT=")].rstrip("\n").splitlines()
    assert all(len(line) <= 80 for line in lines), [line for line in lines if len(line) > 80]
    body = "\n".join(lines)
    usage_end = body.index("\n\n")
    assert body[usage_end:].strip().split("\n")[0], "no description under the usage"
    listed = [line for line in lines if re.match(r"^  \S", line)]  # an argument's or command's own line
    for line in listed:
        name, _, text = line.strip().partition("  ")
        follows = lines[lines.index(line) + 1] if lines.index(line) + 1 < len(lines) else ""
        assert text.strip() or follows.startswith(" " * 10), f"{command}: {name} has no help"
