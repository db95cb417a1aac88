"""SQLite store of runs, iterations, learned profiles and full-rate signals (stdlib sqlite3, WAL).

WAL plus one transaction per iteration makes each commit crash-safe: a killed process loses
at most the pass in flight. Arrays are stored as raw bytes with dtype and shape beside them
and a SHA-256 over (dtype, shape, bytes), so an array that comes back is the one that went in.

The schema is versioned. A new database is created with the version-1 DDL and then taken
through the same migrations an old database gets, so a fresh file and a migrated one can never
differ. Migrations run inside one ``BEGIN IMMEDIATE`` transaction with one ``execute`` per
statement (``executescript`` would commit half-way), so a crash mid-migration leaves the
previous version intact.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import sqlite3
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from railc_hil.data import run_owner
from railc_hil.data.checksum import array_checksum
from railc_hil.data.descriptor import DescriptorError, RunDescriptor, recovered
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.run_owner import Owner
from railc_hil.data.states import PassStatus, RunStatus
from railc_hil.data.store_identity import APPLICATION_ID, Identity, Kind, Layout, StoreRefused, identify, layout

log = logging.getLogger(__name__)

SCHEMA_VERSION = 6
READABLE_VERSIONS = (5, 6)  # what a read-only opening reads (it cannot migrate): 5 lacks only the descriptor

# Version 1, exactly as databases written by railc-hil 0.1 have it: the migrations start here.
SCHEMA_V1: tuple[str, ...] = (
    "CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)",
    """CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    created_at TEXT NOT NULL,
    law TEXT NOT NULL,
    backend TEXT NOT NULL,
    n_axes INTEGER NOT NULL,
    sample_time REAL NOT NULL,
    n_samples INTEGER NOT NULL,
    config_toml TEXT NOT NULL
)""",
    """CREATE TABLE IF NOT EXISTS iterations (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    iteration INTEGER NOT NULL,
    law TEXT NOT NULL,
    status TEXT NOT NULL,
    summary_json TEXT NOT NULL,
    PRIMARY KEY (run_id, iteration)
)""",
    """CREATE TABLE IF NOT EXISTS profiles (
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
)""",
)
SCHEMA = ";\n".join(SCHEMA_V1) + ";\n"  # the v1 DDL as one script (for tests that build v1 files)

RUN_STATUSES = tuple(RunStatus)
ITERATION_STATUSES = tuple(PassStatus)
SIGNAL_NAMES = ("q", "qdot", "q_d", "e", "tau", "H")  # the per-pass signals the session stores

# MIGRATIONS[v]: the statements that take a version v-1 database to version v.
MIGRATIONS: dict[int, tuple[str, ...]] = {
    2: (
        "ALTER TABLE runs ADD COLUMN resumed_from INTEGER REFERENCES runs(id)",
        "ALTER TABLE runs ADD COLUMN status TEXT NOT NULL DEFAULT 'running'"
        " CHECK (status IN ('running', 'completed', 'aborted', 'interrupted'))",
        "ALTER TABLE runs ADD COLUMN reason TEXT",
        # Version 1 recorded no run status; 'running' would be a lie for a file that is being
        # migrated, and whether the run finished is unknown, so old runs become 'interrupted'.
        "UPDATE runs SET status = 'interrupted',"
        " reason = 'recorded before schema version 2, final status unknown'",
        "ALTER TABLE iterations ADD COLUMN reason TEXT",
        "ALTER TABLE iterations ADD COLUMN timing_json TEXT",
        "ALTER TABLE iterations ADD COLUMN reset_error_json TEXT",
        """CREATE TABLE signals (
    run_id INTEGER NOT NULL,
    iteration INTEGER NOT NULL,
    name TEXT NOT NULL,
    dtype TEXT NOT NULL,
    shape_json TEXT NOT NULL,
    data BLOB NOT NULL,
    sha256 TEXT NOT NULL,
    PRIMARY KEY (run_id, iteration, name),
    FOREIGN KEY (run_id, iteration) REFERENCES iterations(run_id, iteration)
)""",
    ),
    3: (
        # the learning gain (alpha, gamma) a law, or the divergence guard, left for the next pass
        "ALTER TABLE profiles ADD COLUMN learning_gain REAL",
        # what is expensive to compute and fixed by its inputs (the noilc Riccati gains), by
        # content key, so a restart loads instead of recomputing
        """CREATE TABLE cache (
    key TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    created_at TEXT NOT NULL,
    data BLOB NOT NULL,
    sha256 TEXT NOT NULL
)""",
        # `railc-hil sweep`: the runs of one sweep share its base config; each keeps its swept values
        """CREATE TABLE sweeps (
    id INTEGER PRIMARY KEY,
    created_at TEXT NOT NULL,
    config_toml TEXT NOT NULL,  -- the base configuration of every run of the sweep
    spec_json TEXT NOT NULL  -- what was swept: the --set assignments, samples, seed, iterations
)""",
        "ALTER TABLE runs ADD COLUMN sweep_id INTEGER REFERENCES sweeps(id)",
        "ALTER TABLE runs ADD COLUMN overrides_json TEXT",  # the run's values of the swept keys
    ),
    4: (
        "ALTER TABLE runs ADD COLUMN owner_pid INTEGER",
        "ALTER TABLE runs ADD COLUMN owner_boot_id TEXT",
        "ALTER TABLE runs ADD COLUMN owner_started INTEGER",
        # which process a 'running' run of an older version had is unknown; as for version 2
        "UPDATE runs SET status = 'interrupted', reason = 'left running before schema version 4 recorded its process'"
        " WHERE status = 'running'",
    ),
    5: (
        # the store's own identity: a random UUID (version 4) made once, carried in every
        # telemetry message, so a watcher never mixes runs of two stores under one arm's name
        "CREATE TABLE store_info (uuid TEXT NOT NULL)",
        "INSERT INTO store_info VALUES (lower(hex(randomblob(4)) || '-' || hex(randomblob(2)) || '-4'"
        " || substr(hex(randomblob(2)), 2) || '-' || substr('89ab', 1 + abs(random() % 4), 1)"
        " || substr(hex(randomblob(2)), 2) || '-' || hex(randomblob(6))))",
    ),
    6: (
        # the run descriptor (railc_hil/data/descriptor.py), written when the run is created; NULL
        # for older runs, whose descriptor is recovered from their columns and stored config
        "ALTER TABLE runs ADD COLUMN descriptor_json TEXT",
    ),
}
LEGACY_VERSIONS = (1, 2, 3)  # versions written before the store carried APPLICATION_ID and user_version

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")  # signal names become npz keys and CSV columns


class StoreError(RuntimeError):
    """A store that cannot be used as asked; the message names the problem."""


def _sqlite_problem(exc: sqlite3.Error) -> str:
    text = str(exc)
    if "locked" in text or "busy" in text:
        return f"busy: another process holds it locked ({text})"
    if "readonly" in text or "unable to open" in text:
        return f"cannot be written ({text}): the store needs its file and folder writable for its -wal and -shm files"
    return text


def _legacy_layouts() -> dict[int, Layout]:
    """The tables and columns of each legacy version, built in memory from the same DDL
    (once, at import: those versions are history and never change)."""
    found = {}
    db = sqlite3.connect(":memory:")
    try:
        for statement in SCHEMA_V1:
            db.execute(statement)
        for version in LEGACY_VERSIONS:
            for statement in MIGRATIONS.get(version, ()):
                db.execute(statement)
            found[version] = layout(db)
    finally:
        db.close()
    return found


LEGACY_LAYOUTS = _legacy_layouts()


@dataclass(frozen=True)
class StoredProfile:
    """The profile learned from pass ``iteration`` together with the gains of the next pass.

    ``run_id`` is 0 for a profile that did not come from a store (a profile file without one).
    """

    run_id: int
    iteration: int
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    sample_time: float
    feedforward: np.ndarray
    learning_gain: float | None = None  # alpha / gamma for the next pass; None: the config's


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
    status: str
    reason: str | None
    resumed_from: int | None
    descriptor: RunDescriptor  # what the run is: its joints, units, law, model (railc_hil/data/descriptor.py)

    def to_json(self) -> dict:
        """The run as `runs --json` prints it and the history's run message carries it."""
        return {"id": self.id, "created_at": self.created_at, "law": self.law, "backend": self.backend,
                "n_axes": self.n_axes, "sample_time": self.sample_time, "n_samples": self.n_samples,
                "iterations": self.iterations, "status": self.status, "reason": self.reason,
                "resumed_from": self.resumed_from, "descriptor": self.descriptor.to_json()}


_RUN_COLUMNS = (
    "r.id, r.created_at, r.law, r.backend, r.n_axes, r.sample_time, r.n_samples,"
    " (SELECT COUNT(*) FROM iterations i WHERE i.run_id = r.id), r.status, r.reason, r.resumed_from,"
    " r.owner_pid, r.owner_boot_id, r.owner_started, {descriptor},"
    " CASE WHEN {descriptor} IS NULL THEN r.config_toml END"
)
STALE = "its process (pid {pid}) ended without closing the run: killed, crashed or the machine restarted"


def _run_info(row: tuple, where: Path) -> RunInfo:
    """A run as stored, except that a 'running' run whose process is gone is shown as what it
    is: interrupted (a read-only store cannot record that; a read-write opening has). A run from
    before the descriptor was kept gets the one its columns and config give."""
    *fields, pid, boot, started, descriptor_json, config_toml = row
    if descriptor_json is not None:
        try:
            descriptor = RunDescriptor.from_json(json.loads(descriptor_json))
        except (ValueError, DescriptorError) as exc:
            raise StoreError(f"{where}: run {fields[0]}'s descriptor cannot be read: {exc}") from exc
    else:
        _, _, law, backend, n_axes, sample_time, n_samples = fields[:7]
        descriptor = recovered(law, backend, n_axes, sample_time, n_samples, config_toml)
    info = RunInfo(*fields, descriptor)
    if info.status == "running" and run_owner.is_gone(Owner(pid, boot, started)):
        return replace(info, status="interrupted", reason=STALE.format(pid=pid))
    return info


def _columns(version: int) -> str:
    """The runs' columns of ``_run_info`` in a store of ``version`` (5: no descriptor yet)."""
    return _RUN_COLUMNS.format(descriptor="r.descriptor_json" if version >= 6 else "NULL")


class Store:
    """A railc-hil store at ``path``; a file that is not one is refused untouched
    (railc_hil/data/store_identity.py). A read-write opening also closes the runs that a killed
    process left 'running' (railc_hil/data/run_owner.py); a read-only one shows them so."""

    def __init__(self, path: Path, read_only: bool = False) -> None:
        """Open (or create, with its folder) the store at ``path``. ``read_only``: what `runs`,
        `export` and `plot` use; a missing file is a StoreError rather than a new empty store,
        nothing is created or migrated, and SQLite itself refuses writes (mode=ro)."""
        path = Path(path)
        self.path = path
        try:
            identity = identify(path, LEGACY_LAYOUTS)
        except StoreRefused as exc:
            raise StoreError(f"store.path: {exc}") from exc
        if read_only and identity.kind is Kind.NEW:
            raise StoreError(f"{path}: no store here (store.path of the config; nothing has run with it yet?)")
        try:
            if read_only:
                self.db = sqlite3.connect(path.absolute().as_uri() + "?mode=ro", uri=True, isolation_level=None)
            else:
                if identity.kind is Kind.NEW:
                    path.parent.mkdir(parents=True, exist_ok=True)
                self.db = sqlite3.connect(path, isolation_level=None)  # explicit transactions only
        except (OSError, sqlite3.Error) as exc:
            raise StoreError(f"store.path: {path}: cannot open: {exc}") from exc
        try:
            if read_only:
                self._check_schema()
            else:
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute("PRAGMA foreign_keys=ON")
                self._ensure_schema(identity)
                self._columns = _columns(SCHEMA_VERSION)
                self._close_stale_runs()
        except sqlite3.Error as exc:
            self.db.close()
            raise StoreError(f"store.path: {path}: {_sqlite_problem(exc)}") from exc
        except BaseException:
            self.db.close()
            raise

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

    @contextmanager
    def snapshot(self) -> Iterator[sqlite3.Connection]:
        """A read transaction: every query inside sees the same committed state, even while a
        session commits (and prunes signals) in another process. Writes nothing."""
        self.db.execute("BEGIN DEFERRED")
        try:
            yield self.db
        finally:
            self.db.execute("ROLLBACK")

    # -- schema ------------------------------------------------------------------------------

    def _ensure_schema(self, identity: Identity) -> None:
        """Create (as v1) or migrate to SCHEMA_VERSION, all in one transaction, and mark the file
        as ours. What was identified is checked again under the lock: another process may have
        created the store in between."""
        with self.transaction() as db:
            app_id = db.execute("PRAGMA application_id").fetchone()[0]
            empty = db.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0] == 0
            if app_id == 0 and empty and identity.kind is Kind.NEW:
                for statement in SCHEMA_V1:
                    db.execute(statement)
                db.execute("INSERT INTO schema_version VALUES (1)")
            elif app_id != APPLICATION_ID and identity.kind is not Kind.LEGACY:
                raise StoreError(f"store.path: {self.path}: changed while being opened; not a railc-hil store")
            rows = db.execute("SELECT version FROM schema_version").fetchall()
            if len(rows) != 1:
                raise StoreError(f"{self.path}: schema_version holds {len(rows)} rows, expected 1")
            version = rows[0][0]
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: schema version {version} is newer than this railc-hil ({SCHEMA_VERSION})"
                )
            user_version = db.execute("PRAGMA user_version").fetchone()[0]
            if app_id == APPLICATION_ID and user_version != version:
                raise StoreError(f"{self.path}: user_version {user_version} disagrees with schema version {version}")
            for target in range(version + 1, SCHEMA_VERSION + 1):
                for statement in MIGRATIONS[target]:
                    db.execute(statement)
                db.execute("UPDATE schema_version SET version = ?", (target,))
            db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    def _close_stale_runs(self) -> None:
        """Runs still 'running' whose process is certainly gone become 'interrupted'."""
        rows = self.db.execute(
            "SELECT id, owner_pid, owner_boot_id, owner_started FROM runs WHERE status = 'running'").fetchall()
        gone = [(run_id, pid) for run_id, pid, boot, started in rows if run_owner.is_gone(Owner(pid, boot, started))]
        if not gone:
            return
        with self.transaction() as db:
            for run_id, pid in gone:
                db.execute("UPDATE runs SET status = 'interrupted', reason = ? WHERE id = ? AND status = 'running'",
                           (STALE.format(pid=pid), run_id))

    def _check_schema(self) -> None:
        """A read-only store must be of a version this one reads as it is: migrating is a write."""
        version = self.schema_version()
        if version not in READABLE_VERSIONS:
            raise StoreError(f"{self.path}: schema version {version}, this railc-hil reads "
                             f"{', '.join(map(str, READABLE_VERSIONS))}"
                             + (" (a `railc-hil run` with this store migrates it)" if version < SCHEMA_VERSION else ""))
        self._columns = _columns(version)

    @property
    def uuid(self) -> str:
        """This store's identity (made when it was created or migrated to schema version 5)."""
        return str(self.db.execute("SELECT uuid FROM store_info").fetchone()[0])

    def schema_version(self) -> int:
        return int(self.db.execute("SELECT version FROM schema_version").fetchone()[0])

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check``: "ok", or SQLite's list of problems one per line."""
        return "\n".join(str(r[0]) for r in self.db.execute("PRAGMA integrity_check").fetchall())

    # -- runs --------------------------------------------------------------------------------

    def create_run(
        self,
        descriptor: RunDescriptor,
        config_toml: str,
        resumed_from: int | None = None,
        sweep_id: int | None = None,
        overrides: Mapping[str, object] | None = None,
    ) -> int:
        """A new run of ``descriptor`` (what the run is), status 'running'; ``resumed_from`` is
        the run whose profile it continues. A run of sweep ``sweep_id`` is ``config_toml`` with
        ``overrides`` (dotted key -> value)."""
        descriptor.check()
        with self.transaction() as db:
            if resumed_from is not None:
                self._require_run(resumed_from)
            if sweep_id is not None and db.execute("SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,)).fetchone() is None:
                raise StoreError(f"{self.path}: no sweep {sweep_id}")
            owner = run_owner.current()
            cur = db.execute(
                "INSERT INTO runs (created_at, law, backend, n_axes, sample_time, n_samples, config_toml,"
                " resumed_from, sweep_id, overrides_json, owner_pid, owner_boot_id, owner_started, descriptor_json)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    datetime.now(UTC).isoformat(),
                    descriptor.law.name,
                    descriptor.backend,
                    descriptor.n_joints,
                    descriptor.sample_time,
                    descriptor.n_samples,
                    config_toml,
                    resumed_from,
                    sweep_id,
                    None if overrides is None else json.dumps(dict(overrides)),
                    owner.pid,
                    owner.boot_id,
                    owner.started,
                    json.dumps(descriptor.to_json()),
                ),
            )
            return int(cur.lastrowid)

    # -- sweeps ------------------------------------------------------------------------------

    def create_sweep(self, config_toml: str, spec: Mapping[str, object]) -> int:
        """A new sweep: its base config text and what it sweeps (JSON-able)."""
        with self.transaction() as db:
            cur = db.execute("INSERT INTO sweeps (created_at, config_toml, spec_json) VALUES (?, ?, ?)",
                             (datetime.now(UTC).isoformat(), config_toml, json.dumps(dict(spec))))
            return int(cur.lastrowid)

    def sweep_runs(self, sweep_id: int) -> list[tuple[RunInfo, dict]]:
        """The sweep's runs in the order they were recorded, each with its swept values."""
        if self.db.execute("SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,)).fetchone() is None:
            raise StoreError(f"{self.path}: no sweep {sweep_id}")
        rows = self.db.execute(
            f"SELECT {self._columns}, r.overrides_json FROM runs r WHERE r.sweep_id = ? ORDER BY r.id", (sweep_id,)
        ).fetchall()
        return [(_run_info(row[:-1], self.path), json.loads(row[-1])) for row in rows]

    @contextmanager
    def recording_failure(self, run_id: int) -> Iterator[None]:
        """A run that fails outside any pass (a drive that will not open or enable) is marked
        aborted with the error as its reason, instead of staying 'running' forever."""
        try:
            yield
        except Exception as exc:
            self.set_run_status(run_id, "aborted", f"{type(exc).__name__}: {exc}")
            raise

    def set_run_status(self, run_id: int, status: str, reason: str | None = None) -> None:
        if status not in RUN_STATUSES:
            raise StoreError(f"run status must be one of {', '.join(RUN_STATUSES)}, got {status!r}")
        with self.transaction() as db:
            self._require_run(run_id)
            db.execute("UPDATE runs SET status = ?, reason = ? WHERE id = ?", (status, reason, run_id))

    def runs(self) -> list[RunInfo]:
        rows = self.db.execute(f"SELECT {self._columns} FROM runs r ORDER BY r.id").fetchall()
        return [_run_info(row, self.path) for row in rows]

    def run_info(self, run_id: int) -> RunInfo:
        row = self.db.execute(f"SELECT {self._columns} FROM runs r WHERE r.id = ?", (run_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no run {run_id}")
        return _run_info(row, self.path)

    def config_toml(self, run_id: int) -> str:
        """The configuration text the run was started with."""
        row = self.db.execute("SELECT config_toml FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no run {run_id}")
        return str(row[0])

    def _require_run(self, run_id: int) -> tuple[int, int]:
        """(n_axes, n_samples) of the run, or StoreError if there is no such run."""
        row = self.db.execute("SELECT n_axes, n_samples FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no run {run_id}")
        return int(row[0]), int(row[1])

    # -- iterations --------------------------------------------------------------------------

    def commit_iteration(
        self,
        run_id: int,
        summary: IterationSummary,
        profile: StoredProfile | None,
        signals: Mapping[str, np.ndarray] | None = None,
        signal_retention: int | None = None,
    ) -> None:
        """Summary of pass i, the profile learned from it and its signals, atomically.

        A completed pass must come with its profile and an aborted one without (nothing is
        learned from an aborted pass), so ``last_completed`` always finds a profile.
        ``signal_retention`` keeps full-rate signals of only the newest N iterations of the run
        (None: all, 0: none); the pruning happens in the same transaction, and touches nothing
        but signals, so no summary or profile is ever lost to it.
        """
        if summary.status not in ITERATION_STATUSES:
            raise StoreError(f"iteration status must be completed or aborted, got {summary.status!r}")
        if signal_retention is not None and signal_retention < 0:
            raise StoreError(f"signal_retention must be >= 0 or None, got {signal_retention}")
        where = f"run {run_id} iteration {summary.iteration}"
        if summary.status == "completed" and profile is None:
            raise StoreError(f"{where}: a completed pass needs the profile learned from it")
        if summary.status == "aborted" and profile is not None:
            raise StoreError(f"{where}: an aborted pass teaches nothing, its profile must be None")
        ff = None
        if profile is not None:
            ff = np.ascontiguousarray(profile.feedforward, dtype=np.float64)
            if profile.iteration != summary.iteration:
                raise StoreError(f"{where}: profile is labelled iteration {profile.iteration}")
            if ff.ndim != 2 or not (ff.shape[1] == len(profile.kp) == len(profile.kd)):
                raise StoreError(
                    f"{where}: profile {ff.shape} with {len(profile.kp)} kp and {len(profile.kd)} kd"
                    " is not (samples, axes)"
                )
            if not (np.isfinite(ff).all() and np.isfinite(profile.kp).all() and np.isfinite(profile.kd).all()):
                raise StoreError(f"{where}: profile or gains are not finite; refusing to store them")
            if profile.learning_gain is not None and not (np.isfinite(profile.learning_gain)
                                                          and profile.learning_gain > 0):
                raise StoreError(f"{where}: learning gain {profile.learning_gain} is not a finite value > 0")
        keep = signal_retention is None or signal_retention > 0
        blobs = self._signal_blobs(where, signals) if (signals and keep) else []

        with self.transaction() as db:
            n_axes, _ = self._require_run(run_id)
            if ff is not None and ff.shape[1] != n_axes:
                raise StoreError(f"{where}: profile has {ff.shape[1]} axes, the run {n_axes}")
            for name, array, *_ in blobs:
                if array.shape[1] != n_axes:
                    raise StoreError(f"{where}: signal {name} has {array.shape[1]} axes, the run {n_axes}")
            db.execute(
                "INSERT INTO iterations (run_id, iteration, law, status, summary_json, reason, timing_json,"
                " reset_error_json) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    run_id,
                    summary.iteration,
                    summary.law,
                    summary.status,
                    json.dumps(summary.to_json()),
                    summary.reason,
                    None if summary.timing is None else json.dumps(summary.timing),
                    None if summary.reset_error is None else json.dumps(summary.reset_error),
                ),
            )
            if profile is not None and ff is not None:
                db.execute(
                    "INSERT INTO profiles (run_id, iteration, kp_json, kd_json, dtype, shape_json, sample_time,"
                    " data, sha256, learning_gain) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        run_id,
                        profile.iteration,
                        json.dumps([float(x) for x in profile.kp]),
                        json.dumps([float(x) for x in profile.kd]),
                        ff.dtype.str,
                        json.dumps(list(ff.shape)),
                        profile.sample_time,
                        ff.tobytes(),
                        array_checksum(ff),
                        profile.learning_gain,
                    ),
                )
            for name, _array, dtype, shape, data, digest in blobs:
                db.execute(
                    "INSERT INTO signals (run_id, iteration, name, dtype, shape_json, data, sha256)"
                    " VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (run_id, summary.iteration, name, dtype, shape, data, digest),
                )
            if signal_retention is not None:
                db.execute(
                    "DELETE FROM signals WHERE run_id = ? AND iteration NOT IN"
                    " (SELECT iteration FROM iterations WHERE run_id = ? ORDER BY iteration DESC LIMIT ?)",
                    (run_id, run_id, signal_retention),
                )

    @staticmethod
    def _signal_blobs(
        where: str, signals: Mapping[str, np.ndarray]
    ) -> list[tuple[str, np.ndarray, str, str, bytes, str]]:
        """Validate and serialise the signals before the transaction opens (no lock held)."""
        out = []
        rows = None
        for name, value in signals.items():
            if not isinstance(name, str) or not _NAME.match(name):
                raise StoreError(f"{where}: signal name {name!r} is not an identifier")
            array = np.ascontiguousarray(value)
            if array.dtype.kind not in "biuf":
                raise StoreError(f"{where}: signal {name} has non-numeric dtype {array.dtype}")
            if array.ndim != 2:
                raise StoreError(f"{where}: signal {name} has shape {array.shape}, expected (samples, axes)")
            if rows is None:
                rows = array.shape[0]
            elif array.shape[0] != rows:
                raise StoreError(f"{where}: signal {name} has {array.shape[0]} samples, the others {rows}")
            out.append(
                (name, array, array.dtype.str, json.dumps(list(array.shape)), array.tobytes(), array_checksum(array))
            )
        return out

    def summaries(self, run_id: int) -> list[IterationSummary]:
        rows = self.db.execute(
            "SELECT summary_json FROM iterations WHERE run_id = ? ORDER BY iteration", (run_id,)
        ).fetchall()
        return [IterationSummary(**json.loads(r[0])) for r in rows]

    def signals(self, run_id: int, iteration: int) -> dict[str, np.ndarray]:
        """Full-rate signals of one pass, checksum verified; {} if none were kept for it."""
        exists = self.db.execute(
            "SELECT 1 FROM iterations WHERE run_id = ? AND iteration = ?", (run_id, iteration)
        ).fetchone()
        if exists is None:
            self._require_run(run_id)
            raise StoreError(f"{self.path}: run {run_id} has no iteration {iteration}")
        rows = self.db.execute(
            "SELECT name, dtype, shape_json, data, sha256 FROM signals WHERE run_id = ? AND iteration = ?"
            " ORDER BY name",
            (run_id, iteration),
        ).fetchall()
        found = {}
        for name, dtype, shape, data, digest in rows:
            what = f"signal {name} of run {run_id} iteration {iteration}"
            array = self._decode(what, dtype, shape, data, digest)
            found[name] = array
        order = {n: k for k, n in enumerate(SIGNAL_NAMES)}
        return dict(sorted(found.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])))

    def signal_iterations(self, run_id: int) -> list[int]:
        """Iterations of the run whose signals are still stored."""
        rows = self.db.execute(
            "SELECT DISTINCT iteration FROM signals WHERE run_id = ? ORDER BY iteration", (run_id,)
        ).fetchall()
        return [int(r[0]) for r in rows]

    # -- profiles ----------------------------------------------------------------------------

    def _decode(self, what: str, dtype: str, shape: str, data: bytes, digest: str) -> np.ndarray:
        try:
            array = np.frombuffer(data, dtype=np.dtype(dtype)).reshape(json.loads(shape))
        except (TypeError, ValueError) as exc:
            raise StoreError(f"{self.path}: {what} cannot be decoded ({exc}); checksum cannot match") from exc
        if array_checksum(array) != digest:
            raise StoreError(f"{self.path}: {what} fails its checksum")
        return array.copy()

    def profile(self, run_id: int, iteration: int | None = None) -> StoredProfile:
        """The profile learned from ``iteration`` (default: the last one), checksum verified."""
        sql = (
            "SELECT iteration, kp_json, kd_json, dtype, shape_json, sample_time, data, sha256, learning_gain"
            " FROM profiles WHERE run_id = ?"
        )
        args: tuple = (run_id,)
        if iteration is not None:
            sql += " AND iteration = ?"
            args += (iteration,)
        row = self.db.execute(sql + " ORDER BY iteration DESC LIMIT 1", args).fetchone()
        if row is None:
            which = "any iteration" if iteration is None else f"iteration {iteration}"
            raise StoreError(f"{self.path}: run {run_id} has no stored profile for {which}")
        it, kp, kd, dtype, shape, ts, data, digest, gain = row
        array = self._decode(f"profile of run {run_id} iteration {it}", dtype, shape, data, digest)
        return StoredProfile(run_id, it, tuple(json.loads(kp)), tuple(json.loads(kd)), ts, array, gain)

    def profiles(self, run_id: int) -> list[StoredProfile]:
        """Every profile of the run, oldest first, each checksum verified."""
        rows = self.db.execute(
            "SELECT iteration FROM profiles WHERE run_id = ? ORDER BY iteration", (run_id,)
        ).fetchall()
        return [self.profile(run_id, int(r[0])) for r in rows]

    def last_completed(self, run_id: int) -> StoredProfile:
        """What ``run --resume RUN`` continues from: the profile learned from the run's last
        completed pass. Aborted passes taught nothing and are skipped; a run that itself
        completed no pass but resumed another continues that one's profile (so resuming a
        resume that crashed at once still works), and ``run_id`` of the result says whose it is.
        """
        chain: list[int] = []
        current: int | None = run_id
        while current is not None and current not in chain:
            info = self.run_info(current)  # StoreError "no run N"
            chain.append(current)
            row = self.db.execute(
                "SELECT MAX(i.iteration) FROM iterations i JOIN profiles p"
                " ON p.run_id = i.run_id AND p.iteration = i.iteration"
                " WHERE i.run_id = ? AND i.status = 'completed'",
                (current,),
            ).fetchone()
            if row[0] is not None:
                return self.profile(current, int(row[0]))
            current = info.resumed_from
        via = "".join(f", nor has run {r} it resumed" for r in chain[1:])
        raise StoreError(f"{self.path}: run {run_id} has no completed iteration to resume from{via}")

    # -- cache -------------------------------------------------------------------------------

    def cache_get(self, key: str) -> bytes | None:
        """The bytes stored under ``key``, or None; an entry that fails its checksum is a miss
        (logged), so it is recomputed and replaced rather than used."""
        row = self.db.execute("SELECT data, sha256 FROM cache WHERE key = ?", (key,)).fetchone()
        if row is None:
            return None
        data, digest = bytes(row[0]), row[1]
        if hashlib.sha256(data).hexdigest() != digest:
            log.warning("%s: cache entry %s fails its checksum; recomputing it", self.path, key[:16])
            return None
        return data

    def cache_put(self, key: str, kind: str, data: bytes) -> None:
        """Store ``data`` under ``key`` (replacing what was there), with its SHA-256."""
        with self.transaction() as db:
            db.execute(
                "INSERT OR REPLACE INTO cache (key, kind, created_at, data, sha256) VALUES (?, ?, ?, ?, ?)",
                (key, kind, datetime.now(UTC).isoformat(), data, hashlib.sha256(data).hexdigest()),
            )
