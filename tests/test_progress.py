"""The progress bar as a person sees it: in a terminal (tmux) while `railc-hil run` runs, never
in a file the output is redirected to, and not at all with --quiet."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
import uuid

import pytest

from railc_hil.app.progress import Progress
from railc_hil.runtime.sample_hooks import FanOut, combine
from tests.conftest import CONFIGS, var_beside

BAR = re.compile(r"\[#*\.*\] pass (\d+)/8 +\d+%")
CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")  # anything but tab and newline


class Recorder:
    def __init__(self, every: int) -> None:
        self.every, self.ticks = every, []

    def __call__(self, k, t, q, qdot, e, u) -> None:
        self.ticks.append(k)


def test_fan_out_gives_each_hook_its_own_ticks() -> None:
    a, b = Recorder(20), Recorder(50)
    assert combine(None, None) is None and combine(a, None) is a
    both = combine(a, b)
    assert isinstance(both, FanOut) and both.every == 10
    for k in range(0, 1000, both.every):  # what the loop does: every `every`-th tick
        both(k, 0.0, (), (), (), ())
    assert a.ticks == list(range(0, 1000, 20)) and b.ticks == list(range(0, 1000, 50))


def test_the_bar_fits_any_width_and_moves_within_a_pass() -> None:
    progress = Progress(None)
    progress.start(16, 0, 1000)
    progress.k = 500
    for width in range(1, 200):
        assert len(progress.line(width)) <= width
    assert progress.line(80).startswith("[") and " pass 1/16   3%" in progress.line(80)
    progress.pass_done(3)
    assert " pass 5/16  25%" in progress.line(80)


def test_off_the_terminal_there_is_no_bar_and_no_hook(tmp_path) -> None:
    with open(tmp_path / "out", "w") as file:
        progress = Progress.on_terminal(stream=file)
        assert not progress.live and progress.sample_hook(1e-3) is None


@pytest.fixture
def terminal(tmp_path):
    """A tmux session of its own (its own server socket), killed at the end."""
    if shutil.which("tmux") is None:
        pytest.skip("tmux is not installed")
    socket = f"railc-test-{uuid.uuid4().hex[:8]}"
    cfg = tmp_path / "robot.toml"
    text = var_beside((CONFIGS / "sim.toml").read_text())
    cfg.write_text(text.replace('plots_dir = "var/plots"', 'plots_dir = "var/plots"\nplots = false'))

    def run(command: str, timeout: float = 120) -> tuple[list[str], str]:
        """Type ``command`` in a fresh 120x30 terminal; the screens captured while it ran, and the last."""
        line = f"cd {tmp_path} && {sys.executable} -m railc_hil.app.cli {command}; echo EXIT=$?; sleep 30"
        subprocess.run(["tmux", "-L", socket, "new-session", "-d", "-x", "120", "-y", "30", line], check=True)
        screens, deadline = [], time.monotonic() + timeout
        while time.monotonic() < deadline:
            screen = subprocess.run(["tmux", "-L", socket, "capture-pane", "-p"], capture_output=True, text=True,
                                    check=True).stdout
            screens.append(screen)
            if "EXIT=" in screen:
                break
            time.sleep(0.05)
        subprocess.run(["tmux", "-L", socket, "kill-server"], check=False)
        return screens, screens[-1]

    yield run, cfg
    subprocess.run(["tmux", "-L", socket, "kill-server"], check=False, capture_output=True)


def test_the_bar_shows_in_a_terminal_and_the_log_file_stays_plain(terminal, tmp_path) -> None:
    run, cfg = terminal
    screens, last = run(f"run --config {cfg} --iterations 8 > log.txt")
    assert "EXIT=0" in last
    bars = [m for screen in screens for m in BAR.finditer(screen)]
    assert bars, "no progress bar was ever on the screen"
    assert all(BAR.search(s) is None for s in last.splitlines()), "the bar was left behind"
    log = (tmp_path / "log.txt").read_text()
    assert CONTROL.search(log) is None, repr(log[:200])
    lines = log.splitlines()
    assert lines[0].startswith("run 1: law railc") and lines[1].startswith("errors in q1 rad, q2 rad, d3 m")
    assert lines[2].split()[:2] == ["it", "max|e_q1|"]
    assert [int(line.split()[0]) for line in lines[3:11]] == list(range(8)) and len(lines) == 11


def test_quiet_prints_neither_table_nor_bar(terminal, tmp_path) -> None:
    run, cfg = terminal
    screens, last = run(f"run --config {cfg} --iterations 8 --quiet")
    assert "EXIT=0" in last
    assert not any(BAR.search(screen) or "max|e_q1|" in screen for screen in screens)
