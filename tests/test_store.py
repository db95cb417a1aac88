"""The SQLite store: atomic iteration commits, checksummed profiles, schema version."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from railc_hil.metrics import IterationSummary
from railc_hil.store import SCHEMA_VERSION, Store, StoredProfile, StoreError


def summary(i: int) -> IterationSummary:
    return IterationSummary(i, "railc", "completed", [0.1 / (i + 1)] * 3, [0.01] * 3, [5.0] * 3, [0, 1, 2],
                            [30.0] * 3, [30.0] * 3)


def profile(run: int, i: int, rng: np.random.Generator) -> StoredProfile:
    return StoredProfile(run, i, (30.0, 31.0, 32.0), (1.0, 2.0, 3.0), 0.001, rng.normal(size=(50, 3)))


def test_round_trip_is_bit_exact(tmp_path) -> None:
    rng = np.random.default_rng(1)
    with Store(tmp_path / "s.sqlite") as store:
        run = store.create_run("railc", "sim", 3, 0.001, 50, "[run]\n")
        stored = [profile(run, i, rng) for i in range(3)]
        for i, p in enumerate(stored):
            store.commit_iteration(run, summary(i), p)
        back = store.profile(run)
        assert back.iteration == 2 and back.kp == (30.0, 31.0, 32.0)
        assert np.array_equal(back.feedforward, stored[2].feedforward)
        assert np.array_equal(store.profile(run, 0).feedforward, stored[0].feedforward)
        assert store.summaries(run) == [summary(i) for i in range(3)]
        assert [r.iterations for r in store.runs()] == [3]


def test_wal_mode_and_version(tmp_path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        assert store.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert store.db.execute("SELECT version FROM schema_version").fetchone()[0] == SCHEMA_VERSION


def test_failed_commit_leaves_nothing(tmp_path) -> None:
    """A duplicate iteration fails inside the transaction: neither summary nor profile lands."""
    rng = np.random.default_rng(2)
    with Store(tmp_path / "s.sqlite") as store:
        run = store.create_run("railc", "sim", 3, 0.001, 50, "")
        store.commit_iteration(run, summary(0), profile(run, 0, rng))
        bad = profile(run, 1, rng)  # profile row is new, summary row duplicates iteration 0
        with pytest.raises(sqlite3.IntegrityError):
            store.commit_iteration(run, summary(0), bad)
        assert store.profile(run).iteration == 0
        assert len(store.summaries(run)) == 1


def test_corrupted_profile_is_refused(tmp_path) -> None:
    rng = np.random.default_rng(3)
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        run = store.create_run("railc", "sim", 3, 0.001, 50, "")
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
