"""SQLite store of runs, iterations and learned profiles (stdlib sqlite3, WAL mode).

WAL plus one transaction per iteration makes each commit crash-safe: a killed process loses
at most the pass in flight. Arrays are stored as raw bytes with dtype and shape beside them
and a SHA-256 over (dtype, shape, bytes), so a profile that comes back is the one that went in.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from railc_hil.metrics import IterationSummary

SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    created_at TEXT NOT NULL,
    law TEXT NOT NULL,
    backend TEXT NOT NULL,
    n_axes INTEGER NOT NULL,
    sample_time REAL NOT NULL,
    n_samples INTEGER NOT NULL,
    config_toml TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS iterations (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    iteration INTEGER NOT NULL,
    law TEXT NOT NULL,
    status TEXT NOT NULL,
    summary_json TEXT NOT NULL,
    PRIMARY KEY (run_id, iteration)
);
CREATE TABLE IF NOT EXISTS profiles (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    iteration INTEGER NOT NULL,  -- learned from this pass, used by the next
    kp_json TEXT NOT NULL,
    kd_json TEXT NOT NULL,
    dtype TEXT NOT NULL,
    shape_json TEXT NOT NULL,
    sample_time REAL NOT NULL,
    data BLOB NOT NULL,
    sha256 TEXT NOT NULL,
    PRIMARY KEY (run_id, iteration)
);
"""


class StoreError(RuntimeError):
    """A store that cannot be used as asked; the message names the problem."""


def array_checksum(array: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update(array.dtype.str.encode())
    h.update(json.dumps(list(array.shape)).encode())
    h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class StoredProfile:
    run_id: int
    iteration: int
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    sample_time: float
    feedforward: np.ndarray


@dataclass(frozen=True)
class RunInfo:
    id: int
    created_at: str
    law: str
    backend: str
    n_axes: int
    sample_time: float
    n_samples: int
    iterations: int


class Store:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.db = sqlite3.connect(path, isolation_level=None)  # explicit transactions only
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA foreign_keys=ON")
        self._ensure_schema()

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield self.db
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    def _ensure_schema(self) -> None:
        self.db.executescript(SCHEMA)  # idempotent (IF NOT EXISTS); executescript commits itself
        with self.transaction() as db:
            row = db.execute("SELECT version FROM schema_version").fetchone()
            if row is None:
                db.execute("INSERT INTO schema_version VALUES (?)", (SCHEMA_VERSION,))
            elif row[0] > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: schema version {row[0]} is newer than this railc-hil ({SCHEMA_VERSION})"
                )

    def create_run(
        self, law: str, backend: str, n_axes: int, sample_time: float, n_samples: int, config_toml: str
    ) -> int:
        with self.transaction() as db:
            cur = db.execute(
                "INSERT INTO runs (created_at, law, backend, n_axes, sample_time, n_samples, config_toml)"
                " VALUES (?, ?, ?, ?, ?, ?, ?)",
                (datetime.now(UTC).isoformat(), law, backend, n_axes, sample_time, n_samples, config_toml),
            )
            return int(cur.lastrowid)

    def commit_iteration(self, run_id: int, summary: IterationSummary, profile: StoredProfile) -> None:
        """Summary of pass i and the profile learned from it, atomically."""
        ff = np.ascontiguousarray(profile.feedforward, dtype=np.float64)
        with self.transaction() as db:
            db.execute(
                "INSERT INTO iterations (run_id, iteration, law, status, summary_json) VALUES (?, ?, ?, ?, ?)",
                (run_id, summary.iteration, summary.law, summary.status, json.dumps(summary.to_json())),
            )
            db.execute(
                "INSERT INTO profiles (run_id, iteration, kp_json, kd_json, dtype, shape_json, sample_time,"
                " data, sha256) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    run_id,
                    profile.iteration,
                    json.dumps(list(profile.kp)),
                    json.dumps(list(profile.kd)),
                    ff.dtype.str,
                    json.dumps(list(ff.shape)),
                    profile.sample_time,
                    ff.tobytes(),
                    array_checksum(ff),
                ),
            )

    def runs(self) -> list[RunInfo]:
        rows = self.db.execute(
            "SELECT r.id, r.created_at, r.law, r.backend, r.n_axes, r.sample_time, r.n_samples,"
            " (SELECT COUNT(*) FROM iterations i WHERE i.run_id = r.id) FROM runs r ORDER BY r.id"
        ).fetchall()
        return [RunInfo(*row) for row in rows]

    def summaries(self, run_id: int) -> list[IterationSummary]:
        rows = self.db.execute(
            "SELECT summary_json FROM iterations WHERE run_id = ? ORDER BY iteration", (run_id,)
        ).fetchall()
        return [IterationSummary(**json.loads(r[0])) for r in rows]

    def profile(self, run_id: int, iteration: int | None = None) -> StoredProfile:
        """The profile learned from ``iteration`` (default: the last one), checksum verified."""
        sql = (
            "SELECT iteration, kp_json, kd_json, dtype, shape_json, sample_time, data, sha256 FROM profiles"
            " WHERE run_id = ?"
        )
        args: tuple = (run_id,)
        if iteration is not None:
            sql += " AND iteration = ?"
            args += (iteration,)
        row = self.db.execute(sql + " ORDER BY iteration DESC LIMIT 1", args).fetchone()
        if row is None:
            which = "any iteration" if iteration is None else f"iteration {iteration}"
            raise StoreError(f"{self.path}: run {run_id} has no stored profile for {which}")
        it, kp, kd, dtype, shape, ts, data, digest = row
        array = np.frombuffer(data, dtype=np.dtype(dtype)).reshape(json.loads(shape))
        if array_checksum(array) != digest:
            raise StoreError(f"{self.path}: profile of run {run_id} iteration {it} fails its checksum")
        return StoredProfile(run_id, it, tuple(json.loads(kp)), tuple(json.loads(kd)), ts, array.copy())
