"""What the store fault tests share: a real small file system (a tmpfs mounted here, as root), a
way to fill it, a config whose store is on it, and an observer that counts the passes that ran.

No fault is simulated: the disk is really full (ENOSPC from the kernel), the lock is another
process's, the damage is bytes overwritten in the file."""

from __future__ import annotations

import contextlib
import errno
import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from railc_hil.app.config import Config, parse_config
from railc_hil.app.run_sequence import RunObserver
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.signals import PassSignals
from railc_hil.data.states import LoopState
from tests.test_session import experiment_text

SAMPLES = 300  # 0.3 s passes at 1 ms: 300 x 3 float64 per signal, about 50 kB a pass


@contextlib.contextmanager
def tmpfs(folder: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` (e.g. "8m") mounted on ``folder`` for the block; skips without root."""
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (root needed): {done.stderr.strip()}")
    try:
        yield folder
    finally:
        if subprocess.run(["umount", str(folder)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def free_bytes(folder: Path) -> int:
    stat = os.statvfs(folder)
    return stat.f_bavail * stat.f_frsize


def fill(folder: Path, leave: int = 0, name: str = "filler") -> Path:
    """Fill ``folder``'s file system until at most ``leave`` bytes are free (a file of zeros that
    really takes the blocks); returns the file, whose removal gives the space back."""
    path = folder / name
    with open(path, "ab") as f:
        chunk = b"\0" * 65536
        while (room := free_bytes(folder) - leave) > 0:
            try:
                f.write(chunk[:min(len(chunk), room)])
                f.flush()
            except OSError as exc:
                if exc.errno != errno.ENOSPC:
                    raise
                break
    return path


def config_on(store: Path, extra: str = "", duration: float = SAMPLES / 1000) -> tuple[Config, str]:
    """The short experiment with its store at ``store`` and no plots; (config, its text)."""
    text = experiment_text(duration, extra).replace('path = "var/railc-hil.sqlite"', f'path = "{store}"')
    text = text.replace('plots_dir = "var/plots"', "plots = false")
    assert f'path = "{store}"' in text and "plots = false" in text
    return parse_config(text), text


class Counting(RunObserver):
    """Counts the passes that ran (each RUNNING status) and those reported after their commit
    (on_pass comes after the commit); ``when_running(i)`` is called as pass i starts."""

    def __init__(self, when_running: Callable[[int], None] | None = None,
                 after_pass: Callable[[IterationSummary], None] | None = None) -> None:
        self.ran: list[int] = []
        self.reported: list[int] = []
        self.was_started = False
        self.when_running, self.after_pass = when_running, after_pass

    def started(self, run, law, resumed) -> None:
        self.was_started = True

    def on_status(self, state: LoopState, iteration: int, reason: str | None) -> None:
        if state is LoopState.RUNNING:
            self.ran.append(iteration)
            if self.when_running is not None:
                self.when_running(iteration)

    def on_pass(self, summary: IterationSummary, signals: PassSignals | None) -> None:
        self.reported.append(summary.iteration)
        if self.after_pass is not None:
            self.after_pass(summary)
