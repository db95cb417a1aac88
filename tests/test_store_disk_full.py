"""Issue 25, class 1 and 2: a full disk. Nothing that ran is thrown away (a pass the store will not
take is spilled beside it, and the next run commits it first); a pass that could not be kept is
never started; a store is created whole or not at all; every command on a full disk says so in
one line with exit 5. The disk is a real tmpfs, filled with a real file (tests/store_rig.py)."""

from __future__ import annotations

import os
import re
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
from railc_hil.data.spill import SpillJournal, pass_bytes, read_spilled
from railc_hil.data.store import Store, StoredProfile, StoreUnwritable
from railc_hil.data.store_patience import Patience
from railc_hil.runtime.session import Recorder
from tests.descriptors import descriptor
from tests.store_rig import SAMPLES, Counting, config_on, fill, tmpfs
from tests.test_export import summary

ROOT = Path(__file__).resolve().parents[1]

def with_patience(text: str, seconds: float = 1.0) -> str:
    """The text with the store's commit patience set (the [store] table's own line: the built-in
    default's comments name [store] too)."""
    return re.sub(r"^\[store\]\n", f"[store]\ncommit_patience = {seconds}\n", text, count=1, flags=re.M)


@pytest.fixture
def disk(tmp_path):
    with tmpfs(tmp_path / "disk", "16m") as folder:
        yield folder


def cli(*argv: str, capsys) -> tuple[int, list[str]]:
    code = main(list(argv))
    return code, capsys.readouterr().err.strip().splitlines()


def test_a_pass_the_full_disk_will_not_take_is_spilled_and_the_resume_commits_it_first(tmp_path, disk, capsys,
                                                                                         caplog) -> None:
    store_path = disk / "s.sqlite"
    filler: list[Path] = []
    config, text = config_on(store_path)
    config = config.model_copy(update={"store": config.store.model_copy(update={"commit_patience": 1.0})})

    def full_during(i: int) -> None:  # after the room check of pass 0, while it runs; the WAL must grow for
        if i == 0:                    # it (a later pass could land in a WAL file already that long)
            filler.append(fill(disk))

    seen = Counting(when_running=full_during)
    started = time.monotonic()
    with pytest.raises(StoreUnwritable, match="disk is full") as raised:
        execute_run(config, text, RunPlan(5), seen)
    assert time.monotonic() - started < 30
    assert seen.ran == [0] and seen.reported == []  # pass 0 ran and was not committed...
    (spilled,) = SpillJournal(store_path).pending()
    assert str(spilled) in str(raised.value) and spilled.name == "run-1-pass-0.npz"  # ...but kept
    kept = read_spilled(spilled)
    assert kept.summary.iteration == 0 and kept.profile is not None and set(kept.signals) == {
        "q", "qdot", "q_d", "e", "tau", "H"}
    assert kept.signals["e"].shape == (SAMPLES, 3)

    cfg = tmp_path / "c.toml"
    cfg.write_text(with_patience(text))
    code, lines = cli("run", "--config", str(cfg), "--resume", "1", "-q", capsys=capsys)  # still full
    # the run's end gave its spill reserve back: the spill may fit in that, and then the next pass
    # does not; either way exit 5 and the pass kept, beside the store or in it
    waiting = SpillJournal(store_path).pending()
    assert code == ExitCode.UNWRITABLE and waiting in ([spilled], []), lines
    assert ("spilled passes wait" if waiting else "too little room for the next pass") in lines[-1], lines

    filler[0].unlink()
    code, lines = cli("run", "--config", str(cfg), "--resume", "1", "--iterations", "3", "-q", capsys=capsys)
    assert code == ExitCode.OK, lines
    assert any("committed pass 0 of run 1" in r.getMessage() for r in caplog.records)
    assert SpillJournal(store_path).pending() == [] and not SpillJournal(store_path).folder.exists()
    with Store(store_path, read_only=True) as store:
        first, resumed = store.runs()
        assert first.status == "aborted" and "disk is full" in first.reason and "committed later" in first.reason
        assert store.summaries(1) == [kept.summary]
        assert np.array_equal(store.profile(1, 0).feedforward, kept.profile.feedforward)
        assert np.array_equal(store.signals(1, 0)["e"], kept.signals["e"])
        assert resumed.resumed_from == 1 and [s.iteration for s in store.summaries(2)] == [1, 2]  # on from pass 0


def test_a_pass_that_could_not_be_kept_is_never_started(tmp_path, disk, capsys) -> None:
    store_path = disk / "s.sqlite"
    config, text = config_on(store_path)
    one_pass = pass_bytes(SAMPLES, 3, True)
    seen = Counting(after_pass=lambda s: fill(disk, leave=one_pass) if s.iteration == 1 else None)
    with pytest.raises(StoreUnwritable, match="too little room for the next pass") as raised:
        execute_run(config, text, RunPlan(5), seen)
    assert "no pass was started" in str(raised.value)
    assert seen.ran == seen.reported == [0, 1]  # pass 2 never started
    with Store(store_path, read_only=True) as store:
        (run,) = store.runs()
        assert run.status == "aborted" and "too little room" in run.reason and run.iterations == 2
    assert SpillJournal(store_path).pending() == []

    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    code, lines = cli("run", "--config", str(cfg), "-q", capsys=capsys)  # the CLI: one line, exit 5, no new run
    assert code == ExitCode.UNWRITABLE and len(lines) == 1 and "no pass was started" in lines[0], lines
    with Store(store_path, read_only=True) as store:
        assert len(store.runs()) == 1


def test_a_store_is_created_whole_or_not_at_all(tmp_path, disk, capsys) -> None:
    fill(disk, leave=48_000)
    config, text = config_on(disk / "new" / "s.sqlite")
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    code, lines = cli("run", "--config", str(cfg), "-q", capsys=capsys)
    assert code == ExitCode.UNWRITABLE and len(lines) == 1 and "cannot be created" in lines[0], lines
    assert list((disk / "new").iterdir()) == []  # no half-made store, no temporary file
    code, lines = cli("runs", "--config", str(cfg), capsys=capsys)
    assert code == ExitCode.USAGE and lines == [f"error: {disk / 'new' / 's.sqlite'}: no store here (store.path of "
                                                "the config; nothing has run with it yet?)"]
    (disk / "filler").unlink()
    code, lines = cli("run", "--config", str(cfg), "-q", "--iterations", "1", capsys=capsys)
    assert code == ExitCode.OK, lines


def test_an_empty_file_where_the_store_goes_is_replaced_by_a_whole_store(tmp_path) -> None:
    path = tmp_path / "s.sqlite"
    path.touch()
    with Store(path) as store:
        assert store.runs() == [] and store.integrity_check() == ["ok"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.sqlite"]


def test_a_stop_while_a_commit_waits_for_space_spills_at_once(disk) -> None:
    """SIGTERM under systemd leaves TimeoutStopSec (10 s): the wait ends at the stop request."""
    store_path = disk / "s.sqlite"
    with Store(store_path) as store:
        run_id = store.create_run(descriptor("railc", "sim", 3, 0.001, SAMPLES), "")
        stop = threading.Event()
        beats: list[float] = []
        patience = Patience(60.0, keepalive=lambda: beats.append(time.monotonic()), stopping=stop.is_set)
        recorder = Recorder(store, run_id, None, patience, pass_bytes(SAMPLES, 3, False))
        recorder.before_pass()  # the reserve is made before the pass
        fill(disk)
        rng = np.random.default_rng(1)
        profile = StoredProfile(run_id, 0, (30.0,) * 3, (30.0,) * 3, 0.001, rng.normal(size=(SAMPLES, 3)))
        threading.Timer(0.5, stop.set).start()
        started = time.monotonic()
        with pytest.raises(StoreUnwritable, match="ran and is kept in"):
            recorder.commit(summary(0), profile, None)
        took = time.monotonic() - started
    assert 0.5 <= took < 3, took
    assert beats and max(np.diff([started, *beats, started + took])) < 0.5  # the watchdog was kicked meanwhile
    (spilled,) = SpillJournal(store_path).pending()
    assert np.array_equal(read_spilled(spilled).profile.feedforward, profile.feedforward)


def test_a_spill_larger_than_its_reserve_keeps_the_summary_and_profile(disk) -> None:
    """A reserve sized for a pass without signals, and a full disk around it: the spill drops the
    signals (the bulk) and keeps what --resume needs."""
    store_path = disk / "s.sqlite"
    journal = SpillJournal(store_path)
    journal.make_room(pass_bytes(SAMPLES, 3, False))
    fill(disk)
    rng = np.random.default_rng(2)
    profile = StoredProfile(1, 0, (30.0,) * 3, (30.0,) * 3, 0.001, rng.normal(size=(SAMPLES, 3)))
    signals = {name: rng.normal(size=(10 * SAMPLES, 3)) for name in ("q", "qdot", "q_d", "e", "tau", "H")}  # > reserve
    error = journal.keep(1, "then", summary(0), profile, signals, None, StoreUnwritable("disk is full", 13))
    assert isinstance(error, StoreUnwritable) and error.code == 13 and "ran and is kept in" in str(error)
    (spilled,) = journal.pending()
    kept = read_spilled(spilled)
    assert kept.signals == {} and np.array_equal(kept.profile.feedforward, profile.feedforward)
    assert kept.summary == summary(0) and kept.run_created == "then"


def test_the_spill_of_a_pass_that_fits_nowhere_is_its_summary_in_the_log(tmp_path, caplog) -> None:
    with tmpfs(tmp_path / "tiny", "64k") as tiny:
        journal = SpillJournal(tiny / "s.sqlite")
        fill(tiny)
        profile = StoredProfile(1, 0, (30.0,) * 3, (30.0,) * 3, 0.001, np.ones((SAMPLES, 3)))
        error = journal.keep(1, "then", summary(0), profile, None, None, StoreUnwritable("disk is full", 13))
        assert "could not be spilled either" in str(error) and "its summary is in the log" in str(error)
        assert journal.pending() == [] and not any(p.name.endswith(".partial") for p in tiny.rglob("*"))
    assert any('"iteration": 0' in r.getMessage() for r in caplog.records)


def test_plots_on_a_full_disk_are_one_line_and_the_run_is_stored(tmp_path, disk, capsys) -> None:
    config, text = config_on(tmp_path / "s.sqlite")
    cfg = tmp_path / "c.toml"
    cfg.write_text(text.replace("plots = false", f'plots_dir = "{disk / "plots"}"'))
    (disk / "plots").mkdir()
    fill(disk)
    code, lines = cli("run", "--config", str(cfg), "--iterations", "2", "--wait-for-plots", "-q", capsys=capsys)
    assert code == ExitCode.UNWRITABLE and len(lines) == 1, lines
    assert "cannot be written (No space left on device)" in lines[0] and "what was stored is kept" in lines[0]
    with Store(tmp_path / "s.sqlite", read_only=True) as store:
        (run,) = store.runs()
        assert run.status == "completed" and run.iterations == 2


def test_the_daemon_on_a_full_disk_exits_5_and_systemd_does_not_restart_it(tmp_path, disk) -> None:
    config, text = config_on(disk / "s.sqlite", "[service]\npasses = 3\nperiod = 0.0\n")
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    fill(disk, leave=200_000)
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "daemon", "--config", str(cfg)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env={**os.environ, "NOTIFY_SOCKET": ""})
    assert done.returncode == ExitCode.UNWRITABLE, done.stderr
    assert "Traceback" not in done.stderr and "too little room for the next pass" in done.stderr.splitlines()[-1]
    unit = (ROOT / "configs" / "railc-hil.service").read_text()
    (line,) = [row for row in unit.splitlines() if row.startswith("RestartPreventExitStatus=")]
    assert {"2", "3", str(int(ExitCode.UNWRITABLE)), str(int(ExitCode.DAMAGED))} <= set(line.split("=")[1].split())


def test_vacuum_and_prune_on_a_full_disk_are_one_line(tmp_path, disk, capsys) -> None:
    config, text = config_on(disk / "s.sqlite")
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert cli("run", "--config", str(cfg), "--iterations", "6", "-q", capsys=capsys)[0] == ExitCode.OK
    fill(disk)
    for argv in (("store", "prune", "--keep-signals", "1"), ("store", "vacuum"), ("runs",)):
        code, lines = cli(*argv, "--config", str(cfg), capsys=capsys)
        assert code in (ExitCode.OK, ExitCode.UNWRITABLE) and len(lines) <= 1, (argv, lines)
    (disk / "filler").unlink()
    with Store(disk / "s.sqlite", read_only=True) as store:
        assert store.integrity_check() == ["ok"] and len(store.summaries(1)) == 6


def test_converting_an_old_store_for_sliced_vacuum_needs_room_for_its_copy(tmp_path, disk, capsys) -> None:
    """A store made before auto_vacuum = INCREMENTAL needs one full VACUUM; without room for it,
    one line and exit 5, the store as it was."""
    config, text = config_on(disk / "s.sqlite")
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert cli("run", "--config", str(cfg), "--iterations", "6", "-q", capsys=capsys)[0] == ExitCode.OK
    with Store(disk / "s.sqlite") as store:  # as old stores are: no auto_vacuum
        store.db.execute("PRAGMA auto_vacuum = NONE")
        store.db.execute("VACUUM")
        assert store.db.execute("PRAGMA auto_vacuum").fetchone()[0] == 0
    fill(disk, leave=100_000)
    code, lines = cli("store", "vacuum", "--config", str(cfg), capsys=capsys)
    assert code == ExitCode.UNWRITABLE and len(lines) == 1 and "converting it to sliced vacuuming" in lines[0], lines
    (disk / "filler").unlink()
    code, lines = cli("store", "vacuum", "--config", str(cfg), capsys=capsys)
    assert code == ExitCode.OK, lines
    with Store(disk / "s.sqlite", read_only=True) as store:
        assert store.db.execute("PRAGMA auto_vacuum").fetchone()[0] == 2 and len(store.summaries(1)) == 6
