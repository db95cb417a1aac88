"""Issue 25, class 3: short locks. Another process's lock on the store makes a commit wait (with
the watchdog kicked), not die; a lock held past store.commit_patience spills the pass instead of
losing it; `store prune` and `store vacuum` hold the write lock in slices well under a second, and
vacuum beside a run never makes the file bigger. The locks are other processes' (SQLite's own)."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from railc_hil.app.cli import main
from railc_hil.app.exit_codes import ExitCode
from railc_hil.app.run_sequence import RunPlan, execute_run
from railc_hil.data.spill import SpillJournal
from railc_hil.data.store import SIGNAL_NAMES, Store, StoredProfile, StoreUnwritable
from railc_hil.data.store_maintenance import file_size
from railc_hil.data.store_patience import Patience
from tests.descriptors import descriptor
from tests.store_rig import Counting, config_on
from tests.test_export import summary

ROOT = Path(__file__).resolve().parents[1]
HOLD = ("import sqlite3, sys, time\n"
        "db = sqlite3.connect(sys.argv[1], isolation_level=None)\n"
        "db.execute('BEGIN EXCLUSIVE')\n"
        "print('held', flush=True)\n"
        "time.sleep(float(sys.argv[2]))\n"
        "db.execute('ROLLBACK')\n")


def hold_lock(path: Path, seconds: float) -> subprocess.Popen:
    """Another process that holds the store's write lock for ``seconds``, from when this returns."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def patient(config, seconds: float):
    return config.model_copy(update={"store": config.store.model_copy(update={"commit_patience": seconds})})


def test_a_commit_waits_past_another_process_holding_the_lock(tmp_path) -> None:
    config, text = config_on(tmp_path / "s.sqlite")
    holders: list[subprocess.Popen] = []
    beats: list[float] = []

    class Watched(Counting):
        def keepalive(self) -> None:
            beats.append(time.monotonic())

    seen = Watched(when_running=lambda i: holders.append(hold_lock(tmp_path / "s.sqlite", 2.5)) if i == 1 else None)
    started = time.monotonic()
    result = execute_run(patient(config, 30.0), text, RunPlan(3), seen)
    assert result.status == "completed" and seen.ran == seen.reported == [0, 1, 2]
    assert time.monotonic() - started >= 2.0  # pass 1's commit waited for the lock...
    assert holders[0].wait(10) == 0
    gaps = np.diff([b for b in beats if b > started])
    assert gaps.size and gaps.max() < 0.6, gaps.max()  # ...kicking the watchdog (WatchdogSec=2) as it waited
    with Store(tmp_path / "s.sqlite", read_only=True) as store:
        assert [s.iteration for s in store.summaries(1)] == [0, 1, 2]


def test_a_lock_held_past_the_patience_spills_the_pass_and_replay_commits_it(tmp_path, capsys) -> None:
    config, text = config_on(tmp_path / "s.sqlite")
    holders: list[subprocess.Popen] = []
    seen = Counting(when_running=lambda i: holders.append(hold_lock(tmp_path / "s.sqlite", 4.0)) if i == 1 else None)
    with pytest.raises(StoreUnwritable, match="busy: another process holds its write lock") as raised:
        execute_run(patient(config, 1.0), text, RunPlan(3), seen)
    assert seen.ran == [0, 1] and seen.reported == [0]
    (spilled,) = SpillJournal(tmp_path / "s.sqlite").pending()
    assert str(spilled) in str(raised.value)
    holders[0].wait(10)
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert main(["store", "replay", "--config", str(cfg)]) == ExitCode.OK
    assert "committed pass 1 of run 1" in capsys.readouterr().out
    with Store(tmp_path / "s.sqlite", read_only=True) as store:
        (run,) = store.runs()
        assert run.iterations == 2 and run.status == "aborted" and "busy" in run.reason


def big_store(path: Path, passes: int, samples: int = 6283) -> None:
    """``passes`` passes of the paper's length with every signal: about 1.05 MB each."""
    rng = np.random.default_rng(0)
    block = {name: rng.normal(size=(samples, 3)) for name in SIGNAL_NAMES}
    with Store(path) as store:
        run = store.create_run(descriptor("railc", "sim", 3, 0.001, samples), "")
        for i in range(passes):
            store.commit_iteration(run, summary(i), StoredProfile(run, i, (30.0,) * 3, (30.0,) * 3, 0.001,
                                                                  block["H"]), block)
        store.set_run_status(run, "completed")


class LockProbe(threading.Thread):
    """Another writer beside a maintenance command: takes the write lock again and again (as the
    loop's commit would) and records how long each wait for it took, the file's size, and
    SQLite's data_version (which moves at each commit of another connection: the command's slices)."""

    def __init__(self, path: Path) -> None:
        super().__init__(daemon=True)
        self.path, self.waits, self.sizes, self.versions = path, [], [], set()
        self.done = threading.Event()

    def run(self) -> None:
        db = sqlite3.connect(self.path, isolation_level=None, timeout=30)
        while not self.done.is_set():
            started = time.monotonic()
            db.execute("BEGIN IMMEDIATE")
            self.waits.append(time.monotonic() - started)
            self.versions.add(db.execute("PRAGMA data_version").fetchone()[0])
            db.execute("COMMIT")
            self.sizes.append(self.path.stat().st_size)
            time.sleep(0.02)
        db.close()


def beside(path: Path, *argv: str) -> tuple[subprocess.CompletedProcess, LockProbe]:
    probe = LockProbe(path)
    probe.start()
    try:
        done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", *argv], capture_output=True, text=True,
                              timeout=300, cwd=path.parent)
    finally:
        probe.done.set()
        probe.join(30)
    return done, probe


def test_prune_and_vacuum_hold_the_write_lock_in_short_slices(tmp_path) -> None:
    path = tmp_path / "s.sqlite"
    big_store(path, 80)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[store]\npath = "{path}"\n')
    done, probe = beside(path, "store", "prune", "--keep-signals", "2", "--keep-profiles", "1", "--config", str(cfg))
    assert done.returncode == 0, done.stderr
    assert "deleted the signals of 78 passes" in done.stdout
    assert len(probe.waits) > 10 and max(probe.waits) < 0.5, max(probe.waits)
    assert len(probe.versions) >= 4, probe.versions  # several transactions, the probe's writes between them
    before = file_size_of(path)
    done, probe = beside(path, "store", "vacuum", "--config", str(cfg))
    assert done.returncode == 0, done.stderr
    assert len(probe.waits) > 3 and max(probe.waits) < 0.5, max(probe.waits)  # in one go: 1.2 s here
    assert len(probe.versions) >= 4, probe.versions
    assert max(probe.sizes) <= before  # the file never grew while it was vacuumed
    assert path.stat().st_size < before / 5


def file_size_of(path: Path) -> int:
    with Store(path, read_only=True) as store:
        return file_size(store)


def test_the_patience_gives_up_at_once_on_damage_and_on_bad_input(tmp_path) -> None:
    """Only what may pass is waited for: a run that is not there is not retried for 30 s."""
    with Store(tmp_path / "s.sqlite", patience=Patience(30.0)) as store:
        started = time.monotonic()
        with pytest.raises(Exception, match="no run 7"):
            store.set_run_status(7, "completed")
        assert time.monotonic() - started < 1
