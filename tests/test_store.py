"""The SQLite store: atomic iteration commits, checksummed arrays, schema versions and migration,
signal retention, resume points."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from railc_hil.data import store as store_module
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.store import SCHEMA, SCHEMA_VERSION, SIGNAL_NAMES, Store, StoredProfile, StoreError
from tests.descriptors import descriptor

N, NAX = 50, 3


def summary(i: int, status: str = "completed", reason: str | None = None) -> IterationSummary:
    return IterationSummary(i, "railc", status, [0.1 / (i + 1)] * 3, [0.01] * 3, [5.0] * 3, [0, 1, 2],
                            [30.0] * 3, [30.0] * 3, reason=reason,
                            timing={"ticks": N, "lateness_max": 1e-5 * i, "overruns": 0},
                            reset_error=[1e-6 * i, 0.0, 2e-6])


def profile(run: int, i: int, rng: np.random.Generator) -> StoredProfile:
    return StoredProfile(run, i, (30.0, 31.0, 32.0), (1.0, 2.0, 3.0), 0.001, rng.normal(size=(N, NAX)))


def signals(rng: np.random.Generator, rows: int = N) -> dict[str, np.ndarray]:
    return {name: rng.normal(size=(rows, NAX)) for name in SIGNAL_NAMES}


def new_run(store: Store, **kw: object) -> int:
    return store.create_run(descriptor("railc", "sim", NAX, 0.001, N), "[run]\n", **kw)


def test_round_trip_is_bit_exact(tmp_path) -> None:
    rng = np.random.default_rng(1)
    with Store(tmp_path / "s.sqlite") as store:
        run = store.create_run(descriptor("railc", "sim", 3, 0.001, 50), "[run]\n")
        stored = [profile(run, i, rng) for i in range(3)]
        for i, p in enumerate(stored):
            store.commit_iteration(run, summary(i), p)
        back = store.profile(run)
        assert back.iteration == 2 and back.kp == (30.0, 31.0, 32.0)
        assert np.array_equal(back.feedforward, stored[2].feedforward)
        assert np.array_equal(store.profile(run, 0).feedforward, stored[0].feedforward)
        assert store.summaries(run) == [summary(i) for i in range(3)]
        assert [r.iterations for r in store.runs()] == [3]
        assert [p.iteration for p in store.profiles(run)] == [0, 1, 2]


def test_wal_mode_and_version(tmp_path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        assert store.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert store.db.execute("SELECT version FROM schema_version").fetchone()[0] == SCHEMA_VERSION == 6
        assert store.integrity_check() == "ok"


def test_duplicate_iteration_is_refused(tmp_path) -> None:
    rng = np.random.default_rng(2)
    with Store(tmp_path / "s.sqlite") as store:
        run = new_run(store)
        store.commit_iteration(run, summary(0), profile(run, 0, rng))
        with pytest.raises(sqlite3.IntegrityError):
            store.commit_iteration(run, summary(0), profile(run, 0, rng))
        assert len(store.summaries(run)) == 1


def test_failure_late_in_the_commit_leaves_nothing(tmp_path) -> None:
    """Summary and profile rows go in, then a signal row collides: the whole pass rolls back."""
    rng = np.random.default_rng(2)
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        run = new_run(store)
        store.commit_iteration(run, summary(0), profile(run, 0, rng), signals(rng))
        # a stray signal row for iteration 1 (possible only behind the store's back)
        store.db.execute("PRAGMA foreign_keys=OFF")
        store.db.execute(
            "INSERT INTO signals VALUES (?, 1, 'tau', '<f8', '[1, 3]', ?, 'x')", (run, bytes(24))
        )
        with pytest.raises(sqlite3.IntegrityError):
            store.commit_iteration(run, summary(1), profile(run, 1, rng), signals(rng))
        assert [s.iteration for s in store.summaries(run)] == [0]
        assert store.profile(run).iteration == 0
        assert store.db.execute("SELECT COUNT(*) FROM signals WHERE iteration = 1").fetchone()[0] == 1


def test_corrupted_profile_is_refused(tmp_path) -> None:
    rng = np.random.default_rng(3)
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        run = new_run(store)
        store.commit_iteration(run, summary(0), profile(run, 0, rng))
    raw = sqlite3.connect(path)
    blob = bytearray(raw.execute("SELECT data FROM profiles").fetchone()[0])
    blob[10] ^= 0xFF
    raw.execute("UPDATE profiles SET data = ?", (bytes(blob),))
    raw.commit()
    raw.close()
    with Store(path) as store, pytest.raises(StoreError, match="checksum"):
        store.profile(run)


def test_missing_profile_and_newer_schema(tmp_path) -> None:
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        with pytest.raises(StoreError, match="no stored profile"):
            store.profile(99)
        store.db.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION + 1,))
    with pytest.raises(StoreError, match="newer"):
        Store(path)


# -- migration -------------------------------------------------------------------------------


def make_v1_file(path: Path, ff: np.ndarray) -> dict:
    """A database exactly as railc-hil 0.1 wrote it: v1 DDL, one run, one iteration, one profile."""
    v1_summary = {
        "iteration": 0, "law": "railc", "status": "completed", "max_abs_error": [0.1, 0.2, 0.3],
        "rms_error": [0.01, 0.02, 0.03], "peak_torque": [5.0, 6.0, 7.0], "saturated_samples": [0, 1, 2],
        "kp": [30.0, 30.0, 30.0], "kd": [1.0, 1.0, 1.0],
    }  # no reason / timing / reset_error: v1 summaries did not have them
    raw = sqlite3.connect(path)
    raw.executescript(SCHEMA)
    raw.execute("INSERT INTO schema_version VALUES (1)")
    raw.execute(
        "INSERT INTO runs VALUES (1, '2024-01-01T00:00:00+00:00', 'railc', 'sim', 3, 0.001, ?, '[run]')",
        (ff.shape[0],),
    )
    raw.execute("INSERT INTO iterations VALUES (1, 0, 'railc', 'completed', ?)", (json.dumps(v1_summary),))
    raw.execute(
        "INSERT INTO profiles VALUES (1, 0, '[31.0, 31.0, 31.0]', '[1.5, 1.5, 1.5]', ?, ?, 0.001, ?, ?)",
        (ff.dtype.str, json.dumps(list(ff.shape)), ff.tobytes(), store_module.array_checksum(ff)),
    )
    raw.commit()
    raw.close()
    return v1_summary


def columns(db: sqlite3.Connection, table: str) -> list[str]:
    return [r[1] for r in db.execute(f"PRAGMA table_info({table})")]


def test_migration_from_v1_keeps_data(tmp_path) -> None:
    rng = np.random.default_rng(4)
    ff = rng.normal(size=(N, NAX))
    path = tmp_path / "v1.sqlite"
    v1_summary = make_v1_file(path, ff)
    with Store(path) as store:
        assert store.schema_version() == SCHEMA_VERSION
        assert store.integrity_check() == "ok"
        assert store.db.execute("PRAGMA foreign_key_check").fetchall() == []
        assert {"resumed_from", "status", "reason"} <= set(columns(store.db, "runs"))
        assert {"reason", "timing_json", "reset_error_json"} <= set(columns(store.db, "iterations"))
        assert columns(store.db, "signals") == ["run_id", "iteration", "name", "dtype", "shape_json", "data",
                                                 "sha256"]
        assert "learning_gain" in columns(store.db, "profiles")
        assert columns(store.db, "cache") == ["key", "kind", "created_at", "data", "sha256"]
        info = store.run_info(1)
        assert (info.iterations, info.n_samples, info.resumed_from) == (1, N, None)
        assert info.status == "interrupted" and "schema version 2" in info.reason
        (s,) = store.summaries(1)
        assert s == IterationSummary(**v1_summary) and s.reason is None and s.timing is None
        back = store.last_completed(1)
        assert back.iteration == 0 and back.kp == (31.0,) * 3 and np.array_equal(back.feedforward, ff)
        assert back.learning_gain is None  # v1 profiles have none: the config's gain applies
        # the migrated run takes new commits, and a resume of it
        store.commit_iteration(1, summary(1), profile(1, 1, rng), signals(rng))
        assert set(store.signals(1, 1)) == set(SIGNAL_NAMES)
        assert new_run(store, resumed_from=1) == 2
        made = store.uuid
    with Store(path) as store:  # reopening a migrated file migrates nothing
        assert store.schema_version() == SCHEMA_VERSION and len(store.summaries(1)) == 2
        assert store.uuid == made


def test_each_store_has_its_own_uuid_for_good(tmp_path) -> None:
    import uuid

    made = []
    for name in ("a", "b"):
        with Store(tmp_path / f"{name}.sqlite") as store:
            made.append(store.uuid)
        with Store(tmp_path / f"{name}.sqlite", read_only=True) as store:
            assert store.uuid == made[-1]  # kept, and readable without writing
    assert made[0] != made[1]
    assert all(str(uuid.UUID(u)) == u and uuid.UUID(u).version == 4 for u in made)  # canonical version-4 UUIDs


def test_fresh_and_migrated_schemas_are_identical(tmp_path) -> None:
    make_v1_file(tmp_path / "old.sqlite", np.zeros((N, NAX)))
    with Store(tmp_path / "old.sqlite") as old, Store(tmp_path / "new.sqlite") as new:
        sql = "SELECT type, name, sql FROM sqlite_master ORDER BY name"
        assert old.db.execute(sql).fetchall() == new.db.execute(sql).fetchall()


def test_failed_migration_leaves_v1_intact(tmp_path, monkeypatch) -> None:
    path = tmp_path / "v1.sqlite"
    make_v1_file(path, np.ones((N, NAX)))
    broken = (*store_module.MIGRATIONS[2], "ALTER TABLE no_such_table ADD COLUMN x")
    monkeypatch.setitem(store_module.MIGRATIONS, 2, broken)
    with pytest.raises(StoreError, match="no_such_table"):
        Store(path)
    raw = sqlite3.connect(path)
    assert raw.execute("SELECT version FROM schema_version").fetchone()[0] == 1
    assert "status" not in columns(raw, "runs")
    assert raw.execute("SELECT name FROM sqlite_master WHERE name = 'signals'").fetchone() is None
    raw.close()
    monkeypatch.undo()
    with Store(path) as store:  # the real migration still works afterwards
        assert store.schema_version() == SCHEMA_VERSION and store.integrity_check() == "ok"


# -- iterations, signals, retention ----------------------------------------------------------


def test_signals_round_trip_with_dtype(tmp_path) -> None:
    rng = np.random.default_rng(5)
    with Store(tmp_path / "s.sqlite") as store:
        run = new_run(store)
        sent = signals(rng)
        sent["q"] = sent["q"].astype(np.float32)
        store.commit_iteration(run, summary(0), profile(run, 0, rng), sent)
        back = store.signals(run, 0)
        assert list(back) == list(SIGNAL_NAMES)
        for name in SIGNAL_NAMES:
            assert back[name].dtype == sent[name].dtype and np.array_equal(back[name], sent[name])
        row = store.db.execute(
            "SELECT reason, timing_json, reset_error_json FROM iterations WHERE run_id = ?", (run,)
        ).fetchone()
        assert row[0] is None and json.loads(row[1])["ticks"] == N and json.loads(row[2])[2] == 2e-6
        assert store.summaries(run) == [summary(0)]


def test_retention_keeps_newest_signals_and_every_profile(tmp_path) -> None:
    rng = np.random.default_rng(6)
    with Store(tmp_path / "s.sqlite") as store:
        run, other = new_run(store), new_run(store)
        store.commit_iteration(other, summary(0), profile(other, 0, rng), signals(rng))
        sent, ffs = {}, {}
        for i in range(5):
            sent[i] = signals(rng)
            p = profile(run, i, rng)
            ffs[i] = p.feedforward
            store.commit_iteration(run, summary(i), p, sent[i], signal_retention=2)
        assert store.signal_iterations(run) == [3, 4]
        assert store.signals(run, 0) == {} and store.signals(run, 2) == {}
        for i in (3, 4):
            assert all(np.array_equal(store.signals(run, i)[k], sent[i][k]) for k in SIGNAL_NAMES)
        assert [s.iteration for s in store.summaries(run)] == list(range(5))
        assert all(np.array_equal(store.profile(run, i).feedforward, ffs[i]) for i in range(5))
        assert store.signal_iterations(other) == [0]  # retention is per run
        assert store.integrity_check() == "ok"


def test_retention_zero_and_none(tmp_path) -> None:
    rng = np.random.default_rng(7)
    with Store(tmp_path / "s.sqlite") as store:
        run = new_run(store)
        for i in range(3):
            store.commit_iteration(run, summary(i), profile(run, i, rng), signals(rng))
        assert store.signal_iterations(run) == [0, 1, 2]  # None keeps everything
        store.commit_iteration(run, summary(3), profile(run, 3, rng), signals(rng), signal_retention=0)
        assert store.signal_iterations(run) == []
        assert len(store.profiles(run)) == 4
        with pytest.raises(StoreError, match="signal_retention"):
            store.commit_iteration(run, summary(4), profile(run, 4, rng), signal_retention=-1)


def test_aborted_pass_has_no_profile_and_resume_skips_it(tmp_path) -> None:
    rng = np.random.default_rng(8)
    with Store(tmp_path / "s.sqlite") as store:
        run = new_run(store)
        p0, p1 = profile(run, 0, rng), profile(run, 1, rng)
        store.commit_iteration(run, summary(0), p0)
        store.commit_iteration(run, summary(1), p1)
        store.commit_iteration(run, summary(2, "aborted", "torque limit on axis 2"), None, signals(rng, 17),
                               signal_retention=1)
        assert store.signals(run, 2)["tau"].shape == (17, NAX)  # the aborted pass keeps its evidence
        back = store.last_completed(run)
        assert back.iteration == 1 and np.array_equal(back.feedforward, p1.feedforward)
        assert store.summaries(run)[2].reason == "torque limit on axis 2"
        assert store.db.execute("SELECT reason FROM iterations WHERE iteration = 2").fetchone()[0] == (
            "torque limit on axis 2"
        )
        with pytest.raises(StoreError, match="no stored profile for iteration 2"):
            store.profile(run, 2)
        with pytest.raises(StoreError, match="aborted pass"):
            store.commit_iteration(run, summary(3, "aborted"), profile(run, 3, rng))
        with pytest.raises(StoreError, match="completed pass needs"):
            store.commit_iteration(run, summary(3), None)
        assert len(store.summaries(run)) == 3


def test_last_completed_errors_and_resume_chain(tmp_path) -> None:
    rng = np.random.default_rng(9)
    with Store(tmp_path / "s.sqlite") as store:
        with pytest.raises(StoreError, match="no run 7"):
            store.last_completed(7)
        first = new_run(store)
        with pytest.raises(StoreError, match=f"run {first} has no completed iteration"):
            store.last_completed(first)
        store.commit_iteration(first, summary(0, "aborted", "overrun"), None)
        with pytest.raises(StoreError, match="no completed iteration"):
            store.last_completed(first)
        store.commit_iteration(first, summary(1), profile(first, 1, rng))
        second = new_run(store, resumed_from=first)
        assert store.run_info(second).resumed_from == first
        store.commit_iteration(second, summary(2, "aborted", "estop"), None)
        # the resume crashed before completing a pass: resuming it continues the first run's profile
        assert (store.last_completed(second).run_id, store.last_completed(second).iteration) == (first, 1)
        store.commit_iteration(second, summary(3), profile(second, 3, rng))
        assert (store.last_completed(second).run_id, store.last_completed(second).iteration) == (second, 3)
        with pytest.raises(StoreError, match="no run 99"):
            new_run(store, resumed_from=99)


def test_corrupted_signal_names_run_iteration_and_signal(tmp_path) -> None:
    rng = np.random.default_rng(10)
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        run = new_run(store)
        store.commit_iteration(run, summary(0), profile(run, 0, rng), signals(rng))
        blob = bytearray(store.db.execute("SELECT data FROM signals WHERE name = 'qdot'").fetchone()[0])
        blob[-1] ^= 0x01
        store.db.execute("UPDATE signals SET data = ? WHERE name = 'qdot'", (bytes(blob),))
    with Store(path) as store, pytest.raises(StoreError, match=f"signal qdot of run {run} iteration 0 fails"):
        store.signals(run, 0)


def test_bad_signals_are_refused_before_anything_is_written(tmp_path) -> None:
    rng = np.random.default_rng(11)
    with Store(tmp_path / "s.sqlite") as store:
        run = new_run(store)
        bad_axes = signals(rng) | {"tau": np.zeros((N, 2))}
        with pytest.raises(StoreError, match="signal tau has 2 axes"):
            store.commit_iteration(run, summary(0), profile(run, 0, rng), bad_axes)
        ragged = signals(rng) | {"e": np.zeros((N - 1, NAX))}
        with pytest.raises(StoreError, match="signal e has 49 samples"):
            store.commit_iteration(run, summary(0), profile(run, 0, rng), ragged)
        with pytest.raises(StoreError, match="not an identifier"):
            store.commit_iteration(run, summary(0), profile(run, 0, rng), {"q d": np.zeros((N, NAX))})
        nan = profile(run, 0, rng)
        nan.feedforward[3, 1] = np.nan
        with pytest.raises(StoreError, match="not finite"):
            store.commit_iteration(run, summary(0), nan)
        with pytest.raises(StoreError, match="no run 5"):
            store.commit_iteration(5, summary(0), profile(5, 0, rng))
        assert store.summaries(run) == [] and store.signal_iterations(run) == []
        with pytest.raises(StoreError, match="no iteration 0"):
            store.signals(run, 0)
        with pytest.raises(StoreError, match="no run 5"):
            store.signals(5, 0)


def test_run_status_and_info(tmp_path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        run = new_run(store)
        info = store.run_info(run)
        assert (info.status, info.reason, info.resumed_from, info.iterations) == ("running", None, None, 0)
        store.set_run_status(run, "aborted", "e-stop pressed")
        assert (store.run_info(run).status, store.run_info(run).reason) == ("aborted", "e-stop pressed")
        store.set_run_status(run, "completed")
        assert store.runs()[0].status == "completed" and store.runs()[0].reason is None
        with pytest.raises(StoreError, match="must be one of"):
            store.set_run_status(run, "finished")
        with pytest.raises(StoreError, match="no run 42"):
            store.set_run_status(42, "completed")
        with pytest.raises(StoreError, match="no run 42"):
            store.run_info(42)
        assert store.config_toml(run) == "[run]\n"


def test_learning_gain_is_stored_with_the_profile(tmp_path) -> None:
    from dataclasses import replace

    rng = np.random.default_rng(11)
    with Store(tmp_path / "s.sqlite") as store:
        run = new_run(store)
        store.commit_iteration(run, summary(0), replace(profile(run, 0, rng), learning_gain=0.25))
        store.commit_iteration(run, summary(1), profile(run, 1, rng))
        assert store.profile(run, 0).learning_gain == 0.25 and store.profile(run, 1).learning_gain is None
        with pytest.raises(StoreError, match="learning gain nan"):
            store.commit_iteration(run, summary(2), replace(profile(run, 2, rng), learning_gain=float("nan")))


def test_cache_round_trip_replace_and_corruption(tmp_path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        assert store.cache_get("k") is None
        store.cache_put("k", "noilc", b"\x00first")
        store.cache_put("k", "noilc", b"\x00second")  # replaces
        assert store.cache_get("k") == b"\x00second"
    with Store(tmp_path / "s.sqlite") as store:  # survives a reopen
        assert store.cache_get("k") == b"\x00second"
        store.db.execute("UPDATE cache SET data = ? WHERE key = 'k'", (b"\x00tampered",))
        assert store.cache_get("k") is None  # a checksum failure is a miss, never used
