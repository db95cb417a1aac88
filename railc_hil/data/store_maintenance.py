"""Keeping a store's size in hand: prune old passes' full-rate signals and profiles, then vacuum.

At 1 kHz a pass of the paper's 6.28 s stores about 0.9 MB of signals (q, qdot, q_d, e, tau, H:
6283 x 3 float64 each) and 0.15 MB of learned profile. Pruning deletes only those blobs, never a
run or a pass's summary, and always keeps the newest profile of each run (what ``run --resume``
continues from). Deleted rows leave free pages in the file; ``vacuum`` gives them back to the
file system, and locks the store for as long as it takes.
"""

from __future__ import annotations

from dataclasses import dataclass

from railc_hil.data.store import Store, StoreError


@dataclass(frozen=True)
class Pruned:
    """What a prune deleted (or would delete, for a dry run)."""

    signal_passes: int
    signal_bytes: int
    profiles: int
    profile_bytes: int


# rows of `table` outside their run's newest :keep iterations present in `table`
_OUTSIDE_NEWEST = """{table} WHERE iteration NOT IN (
    SELECT DISTINCT u.iteration FROM {table} u WHERE u.run_id = {table}.run_id ORDER BY u.iteration DESC LIMIT :keep)"""


def prune(store: Store, keep_signals: int | None, keep_profiles: int | None, dry_run: bool = False) -> Pruned:
    """Keep the signals of each run's newest ``keep_signals`` passes and its newest ``keep_profiles``
    profiles (None: all of them), in one transaction."""
    if keep_signals is not None and keep_signals < 0:
        raise StoreError(f"keep_signals must be >= 0, got {keep_signals}")
    if keep_profiles is not None and keep_profiles < 1:
        raise StoreError(f"keep_profiles must be >= 1 (the newest is what --resume continues from): {keep_profiles}")
    with store.transaction() as db:
        counts = []
        for table, keep in (("signals", keep_signals), ("profiles", keep_profiles)):
            if keep is None:
                counts.append((0, 0))
                continue
            rows = _OUTSIDE_NEWEST.format(table=table)
            passes, size = db.execute(
                f"SELECT COUNT(DISTINCT run_id || ':' || iteration), COALESCE(SUM(LENGTH(data)), 0) FROM {rows}",
                {"keep": keep}).fetchone()
            if not dry_run:
                db.execute(f"DELETE FROM {rows}", {"keep": keep})
            counts.append((int(passes), int(size)))
    (sp, sb), (pp, pb) = counts
    return Pruned(sp, sb, pp, pb)


def file_size(store: Store) -> int:
    """Bytes of the store's file and its write-ahead log."""
    wal = store.path.with_name(store.path.name + "-wal")
    return store.path.stat().st_size + (wal.stat().st_size if wal.exists() else 0)


def vacuum(store: Store) -> tuple[int, int]:
    """Rewrite the store without its free pages and empty the WAL; (bytes before, bytes after)."""
    before = file_size(store)
    store.db.execute("VACUUM")
    store.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return before, file_size(store)


def running_runs(store: Store) -> list[int]:
    return [int(r[0]) for r in store.db.execute("SELECT id FROM runs WHERE status = 'running' ORDER BY id")]
