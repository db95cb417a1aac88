"""Keeping a store's size in hand: prune old passes' full-rate signals and profiles, then vacuum,
each in short slices, so that a daemon committing beside them never waits long.

At 1 kHz a pass of the paper's 6.28 s stores about 0.9 MB of signals (q, qdot, q_d, e, tau, H:
6283 x 3 float64 each) and 0.15 MB of learned profile. Pruning deletes only those blobs, never a
run or a pass's summary, and always keeps the newest profile of each run (what ``run --resume``
continues from). Deleted rows leave free pages in the file; ``vacuum`` gives them back to the file
system.

Both work in slices: a transaction holds the write lock for about ``SLICE`` s (its size adapts to
what the last one took), then lets go for ``PAUSE`` s, longer than SQLite's busy handler sleeps
between its looks at the lock (100 ms at most), so a writer waiting for it (the loop's commit) gets
in between two slices. Vacuum is ``PRAGMA incremental_vacuum`` (pages moved from the end of the
file into free ones, the file cut short): it needs no second copy of the store and never makes the
file bigger. A store made before railc-hil kept auto_vacuum = INCREMENTAL is converted once, by a
full ``VACUUM``, which does hold the lock for the whole rewrite and needs room for a copy: that
one is refused while a run is running and when the disk has no room for it.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from railc_hil.data.store import Store, StoreError
from railc_hil.data.store_errors import StoreConnection, StoreUnwritable

SLICE = 0.1  # s a slice aims to hold the write lock
PAUSE = 0.15  # s between slices: longer than SQLite's busy handler sleeps between looks at the lock
FIRST_ROWS, FIRST_PAGES = 16, 256  # the first slice's size; each next one is sized by the time the last took
INCREMENTAL = 2  # PRAGMA auto_vacuum
MB = 1e6


@dataclass(frozen=True)
class Pruned:
    """What a prune deleted (or would delete, for a dry run)."""

    signal_passes: int
    signal_bytes: int
    profiles: int
    profile_bytes: int


@dataclass(frozen=True)
class Vacuumed:
    before: int  # bytes of the file and its WAL
    after: int
    longest_slice: float  # s the write lock was held at most


# keys (and sizes) of the rows of `table` outside their run's newest :keep iterations present in `table`
_OUTSIDE_NEWEST = """SELECT {key}, LENGTH(data) FROM {table} WHERE iteration NOT IN (
    SELECT DISTINCT u.iteration FROM {table} u WHERE u.run_id = {table}.run_id ORDER BY u.iteration DESC LIMIT :keep)"""
KEYS = {"signals": ("run_id", "iteration", "name"), "profiles": ("run_id", "iteration")}  # each table's primary key


def prune(store: Store, keep_signals: int | None, keep_profiles: int | None, dry_run: bool = False) -> Pruned:
    """Keep the signals of each run's newest ``keep_signals`` passes and its newest ``keep_profiles``
    profiles (None: all of them). What goes is listed in one read; it is deleted by key in slices
    (a pass outside the newest N stays outside while runs go on, so the list stays right)."""
    if keep_signals is not None and keep_signals < 0:
        raise StoreError(f"keep_signals must be >= 0, got {keep_signals}")
    if keep_profiles is not None and keep_profiles < 1:
        raise StoreError(f"keep_profiles must be >= 1 (the newest is what --resume continues from): {keep_profiles}")
    counts = []
    for table, keep in (("signals", keep_signals), ("profiles", keep_profiles)):
        if keep is None:
            counts.append((0, 0))
            continue
        key = KEYS[table]
        with store.snapshot() as db:
            rows = db.execute(_OUTSIDE_NEWEST.format(table=table, key=", ".join(key)), {"keep": keep}).fetchall()
        counts.append((len({(r[0], r[1]) for r in rows}), sum(r[-1] or 0 for r in rows)))
        if not dry_run:
            delete = f"DELETE FROM {table} WHERE " + " AND ".join(f"{c} = ?" for c in key)
            _sliced(store, [r[:-1] for r in rows], delete)
    (sp, sb), (pp, pb) = counts
    return Pruned(sp, sb, pp, pb)


def _sliced(store: Store, keys: list[tuple], delete: str) -> None:
    """The ``delete`` statement for every key, a slice of keys per transaction."""
    size, done = FIRST_ROWS, 0
    while done < len(keys):
        part = keys[done:done + size]

        def body(db: StoreConnection, part: list[tuple] = part) -> None:
            for key in part:
                db.execute(delete, key)

        took = _timed(lambda: store.write("pruning", body))
        done += len(part)
        size = _next_size(size, took)
        if done < len(keys):
            time.sleep(PAUSE)


def _timed(work) -> float:
    started = time.monotonic()
    work()
    return time.monotonic() - started


def _next_size(size: int, took: float) -> int:
    """The next slice's size, so that it takes about SLICE s."""
    if took <= 0:
        return size * 2
    return max(1, min(size * 2, int(size * SLICE / took)))


def file_size(store: Store) -> int:
    """Bytes of the store's file and its write-ahead log."""
    wal = store.path.with_name(store.path.name + "-wal")
    return store.path.stat().st_size + (wal.stat().st_size if wal.exists() else 0)


def vacuum(store: Store, runs_running: bool) -> Vacuumed:
    """Give the store's free pages back to the file system, in slices; then empty the WAL if no
    reader holds it. ``runs_running``: a run is committing meanwhile (the one-time conversion of
    an old store is then refused)."""
    before = file_size(store)
    if store.db.execute("PRAGMA auto_vacuum").fetchone()[0] != INCREMENTAL:
        _convert(store, runs_running)
        return Vacuumed(before, file_size(store), float("nan"))
    pages, longest = FIRST_PAGES, 0.0
    budget = 2 * store.db.execute("PRAGMA freelist_count").fetchone()[0] + FIRST_PAGES  # runs free pages meanwhile
    while budget > 0 and store.db.execute("PRAGMA freelist_count").fetchone()[0] > 0:
        budget -= pages
        took = _timed(lambda n=pages: store.patience.run(lambda: _script(store, f"PRAGMA incremental_vacuum({n})"),
                                                          "vacuuming"))
        longest = max(longest, took)
        pages = _next_size(pages, took)
        time.sleep(PAUSE)
    store.db.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()  # a busy reader: the WAL stays, no error
    return Vacuumed(before, file_size(store), longest)


def _script(store: Store, statement: str) -> None:
    """``statement`` in its own write transaction, stepped to its end (sqlite3's execute steps
    ``incremental_vacuum`` once, which moves one page; executescript runs it through)."""
    try:
        store.db.executescript(f"BEGIN IMMEDIATE; {statement}; COMMIT;")
    except StoreError:
        if store.db.in_transaction:
            store.db.execute("ROLLBACK")
        raise


def _convert(store: Store, runs_running: bool) -> None:
    """The one full VACUUM an old store needs to become incremental."""
    if runs_running:
        raise StoreError(f"{store.path}: this store predates sliced vacuuming; converting it rewrites the whole "
                         "file under one lock, which would stall the running run's commits: stop the run first "
                         "(once converted, `store vacuum` works beside runs)")
    live = _live_bytes(store)
    for folder, needed in ((store.path.parent, 2 * live), (Path(_sqlite_temp_dir()), live)):
        free = _free(folder)
        if free < needed:
            raise StoreUnwritable(f"{store.path}: converting it to sliced vacuuming rewrites it whole and needs "
                                  f"{needed / MB:.1f} MB free in {folder}, which has {free / MB:.1f} MB: make room "
                                  "or prune first")
    store.db.execute("PRAGMA auto_vacuum = INCREMENTAL")
    store.db.execute("VACUUM")
    store.db.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()


def _live_bytes(store: Store) -> int:
    db = store.db
    page = db.execute("PRAGMA page_size").fetchone()[0]
    return (db.execute("PRAGMA page_count").fetchone()[0] - db.execute("PRAGMA freelist_count").fetchone()[0]) * page


def _free(folder: Path) -> int:
    stat = os.statvfs(folder)
    return stat.f_bavail * stat.f_frsize


def _sqlite_temp_dir() -> str:
    """Where SQLite on Unix puts VACUUM's temporary copy: the first writable of these."""
    for candidate in (os.environ.get("SQLITE_TMPDIR"), os.environ.get("TMPDIR"), "/var/tmp", "/usr/tmp", "/tmp"):
        if candidate and os.path.isdir(candidate) and os.access(candidate, os.W_OK | os.X_OK):
            return candidate
    return tempfile.gettempdir()


def running_runs(store: Store) -> list[int]:
    return [int(r[0]) for r in store.db.execute("SELECT id FROM runs WHERE status = 'running' ORDER BY id")]
