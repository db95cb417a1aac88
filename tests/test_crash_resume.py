"""Crash safety and starting points: `railc-hil run` killed with SIGKILL mid-pass loses only the
pass in flight, `--resume RUN` continues bit-exact from the last committed pass, and a profile
that does not fit (`--profile FILE`, or a stored one) is refused with a message that says why."""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.app.cli import main
from railc_hil.app.config import parse_config
from railc_hil.data.profile_file import FORMAT, write_profile
from railc_hil.data.store import Store, StoredProfile, array_checksum
from tests.test_cli import railc
from tests.test_session import experiment_text, fault

STORE = "var/railc-hil.sqlite"
METRICS = ("max_abs_error", "rms_error", "peak_torque", "saturated_samples", "kp", "kd")


def integrity(db: Path) -> str:
    with sqlite3.connect(db) as con:
        return con.execute("PRAGMA integrity_check").fetchone()[0]


def committed(db: Path) -> int:
    """Completed passes another process has committed, read through a read-only connection."""
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0)
    except sqlite3.OperationalError:
        return 0
    try:
        return con.execute("SELECT COUNT(*) FROM iterations WHERE status = 'completed'").fetchone()[0]
    except sqlite3.OperationalError:  # not created yet, or the schema is being written
        return 0
    finally:
        con.close()


def metrics(summaries) -> list[tuple]:
    return [tuple(json.dumps(getattr(s, m)) for m in METRICS) for s in summaries]


def test_sigkill_mid_pass_then_resume_continues_bit_exact(tmp_path) -> None:
    passes = 6
    # 0.5 s of wall time per pass; overrun aborts off, a loaded machine stalls now and then
    text = experiment_text(0.5, '[clock]\nkind = "realtime"\nmax_consecutive_overruns = 1000\n')
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    db = tmp_path / STORE
    with open(tmp_path / "killed.log", "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(cfg),
                                 "--iterations", str(passes)], cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + 60
        while committed(db) < 2:
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "killed.log").read_text()
            time.sleep(0.02)
        time.sleep(0.2)  # well inside the next 0.5 s pass
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)

    assert integrity(db) == "ok"
    with Store(db) as store:
        (killed,) = store.runs()
        # it never got to say so; opening the store found its process gone
        assert killed.status == "interrupted" and f"pid {proc.pid}" in killed.reason, killed
        last = store.last_completed(killed.id)
        stored = store.summaries(killed.id)
        assert 2 <= len(stored) < passes
        assert [s.status for s in stored] == ["completed"] * len(stored)  # the pass in flight left nothing
        assert last.iteration == len(stored) - 1

    done = railc("run", "--config", str(cfg), "--iterations", str(passes), "--resume", str(killed.id), "--json",
                 cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    assert [r["iteration"] for r in rows] == list(range(last.iteration + 1, passes))
    assert f"continuing at iteration {last.iteration + 1}" in done.stderr
    assert integrity(db) == "ok"
    with Store(db) as store:
        resumed = store.runs()[1]
        assert (resumed.resumed_from, resumed.status) == (killed.id, "completed")
        first = last.iteration + 1
        assert store.signals(resumed.id, first)["H"].tobytes() == last.feedforward.tobytes()
        assert (tuple(rows[0]["kp"]), tuple(rows[0]["kd"])) == (last.kp, last.kd)
        both = store.summaries(killed.id) + store.summaries(resumed.id)

    # the same passes run without interruption (stepped clock, in process) give the same numbers
    config = parse_config(experiment_text(0.5))
    reference = make_reference(config)
    straight = make_session(config, reference, make_law(config, reference.n_samples)).run(passes)
    assert metrics(both) == metrics(straight)

    listed = railc("runs", "--config", str(cfg), cwd=tmp_path)
    lines = listed.stdout.splitlines()[1:]
    assert listed.returncode == 0 and len(lines) == 4  # each run, then its joints and reason on a line below
    assert lines[0].split()[:1] == ["1"] and lines[0].endswith(" interrupted")
    assert lines[1].startswith("      joints q1,q2,d3; its process (pid ") and "ended without closing" in lines[1]
    assert " completed " in lines[2] and lines[2].split()[7] == "1"  # resumed from run 1
    assert lines[3] == "      joints q1,q2,d3"
    assert all(len(line) <= 80 for line in listed.stdout.splitlines()[:2] + lines[2:])


@pytest.fixture(scope="module")
def aborted_run(tmp_path_factory) -> Path:
    """A store whose run 1 completed passes 0 and 1 and aborted pass 2 (drive fault)."""
    folder = tmp_path_factory.mktemp("aborted")
    cfg = folder / "c.toml"
    cfg.write_text(experiment_text(0.3, fault("drive-fault", 2, 100)))
    done = railc("run", "--config", str(cfg), "--iterations", "5", cwd=folder)
    assert done.returncode == 3, done.stderr
    return folder / STORE


def copy_store(source: Path, folder: Path) -> Path:
    target = folder / STORE
    target.parent.mkdir(parents=True)
    for f in source.parent.glob(source.name + "*"):
        shutil.copy(f, target.parent / f.name)
    return target


def test_resume_after_an_aborted_pass_starts_from_the_last_completed_one(tmp_path, aborted_run) -> None:
    copy_store(aborted_run, tmp_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text(experiment_text(0.3))  # the fault is gone
    done = railc("run", "--config", str(cfg), "--iterations", "4", "--resume", "1", "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert [json.loads(line)["iteration"] for line in done.stdout.splitlines()] == [2, 3]
    with Store(tmp_path / STORE) as store:
        assert store.signals(2, 2)["H"].tobytes() == store.profile(1, 1).feedforward.tobytes()
        assert [s.status for s in store.summaries(1)] == ["completed", "completed", "aborted"]  # untouched
        assert store.integrity_check() == ["ok"]


@pytest.mark.parametrize(("change", "message"), [
    ("duration = 0.4", "error: run 1: shape does not match: expected 400 samples (400, 3), found (300, 3)"),
    ("sample_time = 0.002", "sample time does not match: expected 0.002 s, found 0.001 s"),
])
def test_resume_refuses_a_profile_for_another_experiment(tmp_path, aborted_run, change, message) -> None:
    copy_store(aborted_run, tmp_path)
    text = experiment_text(0.3)
    key = change.split(" = ")[0]
    text = "\n".join(change if line.startswith(f"{key} = ") else line for line in text.splitlines())
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    done = railc("run", "--config", str(cfg), "--resume", "1", cwd=tmp_path)
    assert done.returncode == 2 and message in done.stderr, done.stderr
    with Store(tmp_path / STORE) as store:
        assert len(store.runs()) == 1  # nothing started


def test_resume_of_an_unknown_run_is_refused(tmp_path, aborted_run) -> None:
    copy_store(aborted_run, tmp_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text(experiment_text(0.3))
    done = railc("run", "--config", str(cfg), "--resume", "42", cwd=tmp_path)
    assert done.returncode == 2 and "no run 42" in done.stderr, done.stderr


# -- --profile FILE ----------------------------------------------------------------------------------

N, TS = 300, 0.001  # samples and sample time of the 0.3 s experiment


def good_profile(rng: np.random.Generator) -> StoredProfile:
    return StoredProfile(0, 4, (30.0, 30.0, 30.0), (30.0, 30.0, 30.0), TS, rng.normal(size=(N, 3)) * 0.1)


def raw_npz(path: Path, ff: np.ndarray, sha: str | None = None, **fields) -> None:
    arrays = {"format": np.array(FORMAT), "feedforward": ff, "kp": np.full(ff.shape[1], 30.0),
              "kd": np.full(ff.shape[1], 30.0), "sample_time": np.array(TS), "iteration": np.array(4),
              "sha256": np.array(sha or array_checksum(ff))} | fields
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_profile_file_is_the_starting_point(tmp_path) -> None:
    profile = good_profile(np.random.default_rng(3))
    write_profile(tmp_path / "start.npz", profile)
    cfg = tmp_path / "c.toml"
    cfg.write_text(experiment_text(0.3))
    done = railc("run", "--config", str(cfg), "--iterations", "6", "--profile", "start.npz", "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert [json.loads(line)["iteration"] for line in done.stdout.splitlines()] == [5]
    with Store(tmp_path / STORE) as store:
        assert store.signals(1, 5)["H"].tobytes() == profile.feedforward.tobytes()


def wrong_shape(path: Path, rng) -> None:
    raw_npz(path, rng.normal(size=(N + 1, 3)))


def wrong_axes(path: Path, rng) -> None:
    raw_npz(path, rng.normal(size=(N, 2)))


def wrong_sample_time(path: Path, rng) -> None:
    raw_npz(path, rng.normal(size=(N, 3)), sample_time=np.array(0.002))


def bad_checksum(path: Path, rng) -> None:
    ff = rng.normal(size=(N, 3))
    sha = array_checksum(ff)
    ff[17, 1] += 1e-9  # altered after the checksum was taken
    raw_npz(path, ff, sha)


def with_nan(path: Path, rng) -> None:
    ff = rng.normal(size=(N, 3))
    ff[5, 2] = np.nan
    raw_npz(path, ff)  # checksum over the NaN: only the finiteness check can refuse it


def not_npz(path: Path, rng) -> None:
    path.write_text("H = [0, 0, 0]\n")


def missing(path: Path, rng) -> None:
    pass


@pytest.mark.parametrize(("make", "message"), [
    (wrong_shape, "shape does not match: expected 300 samples (300, 3), found (301, 3)"),
    (wrong_axes, "axis count does not match: expected 3 axes, found 2"),
    (wrong_sample_time, "sample time does not match: expected 0.001 s, found 0.002 s"),
    (bad_checksum, "feedforward fails its checksum (sha256 mismatch)"),
    (with_nan, "feedforward has 1 non-finite values (NaN or inf)"),
    (not_npz, "not an npz file"),
    (missing, "no such file"),
], ids=lambda v: v.__name__ if callable(v) else "")
def test_bad_profile_file_is_refused_with_exit_2(tmp_path, monkeypatch, capsys, make, message) -> None:
    """The CLI's main() in this process (the subprocess boundary is covered by the test below)."""
    path = tmp_path / "bad.npz"
    make(path, np.random.default_rng(5))
    cfg = tmp_path / "c.toml"
    cfg.write_text(experiment_text(0.3))
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--config", str(cfg), "--profile", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: ") and message in err, err
    with Store(tmp_path / STORE) as store:
        assert store.runs() == []


def test_bad_profile_file_exit_status_of_the_process(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(experiment_text(0.3))
    done = railc("run", "--config", str(cfg), "--profile", "absent.npz", cwd=tmp_path)
    assert (done.returncode, done.stderr) == (2, "error: absent.npz: no such file\n")
