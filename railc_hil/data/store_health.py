"""Is a store whole, and what can be saved from one that is not: `railc-hil store check` and
`railc-hil store recover`.

``check`` asks SQLite first (``PRAGMA quick_check``: every page and record; then
``integrity_check``: also every index against its table), then reads every row back as the
commands do (text that is UTF-8, JSON that parses, every array's SHA-256), because a damaged
byte inside a row's text or blob is content to SQLite and only our own checks see it.

``recover`` copies what can still be read into a new store, created whole (under a temporary name,
linked into place when complete): runs keep their ids (so ``--resume RUN`` still means the same
run), each pass, profile and signal is copied only if it reads back whole and verifies. Rows are
walked by rowid one at a time, so a damaged page costs only the rows on it: when a read fails at
a rowid, the smallest later rowid SQLite can reach again is found by bisection. The noilc cache is
not copied (it is computed again). The damaged file is left as it was.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from railc_hil.data.spill import SpillJournal
from railc_hil.data.store import (
    RUN_FIELD_TYPES,
    RUN_STATUSES,
    Store,
    StoreConnection,
    build_new_store,
    decode_array,
    open_read_only,
    plausible_size,
    sqlite_check,
    stored_json,
    stored_summary,
)
from railc_hil.data.store_errors import StoreDamaged, StoreError, damaged
from railc_hil.data.store_file import create_whole

MAX_LISTED = 10  # problems listed per check; the rest are counted
MAX_ROWID = 2**63 - 1

RUN_COLUMNS = ("id", "created_at", "law", "backend", "n_axes", "sample_time", "n_samples", "config_toml",
               "resumed_from", "status", "reason", "sweep_id", "overrides_json", "owner_pid", "owner_boot_id",
               "owner_started")
COPIED = {  # table -> the columns copied (rowid tables; runs and sweeps keep their ids)
    "sweeps": ("id", "created_at", "config_toml", "spec_json"),
    "runs": RUN_COLUMNS,
    "iterations": ("run_id", "iteration", "law", "status", "summary_json", "reason", "timing_json",
                   "reset_error_json"),
    "profiles": ("run_id", "iteration", "kp_json", "kd_json", "dtype", "shape_json", "sample_time", "data", "sha256",
                 "learning_gain"),
    "signals": ("run_id", "iteration", "name", "dtype", "shape_json", "data", "sha256"),
}


@dataclass
class Health:
    """What ``check`` found: one line per finding; ``damaged`` if any says so."""

    lines: list[str] = field(default_factory=list)
    damaged: bool = False

    def problem(self, line: str) -> None:
        self.lines.append(line)
        self.damaged = True


def check(path: Path) -> Health:
    """SQLite's checks, then every row read back; never writes."""
    health = Health()
    try:
        db = open_read_only(path)
    except StoreDamaged as exc:
        health.problem(str(exc))
        return health
    try:
        for pragma in ("quick_check", "integrity_check"):
            found = sqlite_check(db, quick=pragma == "quick_check")
            if found == ["ok"]:
                health.lines.append(f"{pragma}: ok")
                continue
            health.problem(f"{pragma}: {len(found)} problems: " + "; ".join(found[:MAX_LISTED])
                           + ("; ..." if len(found) > MAX_LISTED else ""))
            break  # integrity_check only repeats what quick_check found, at more cost
    finally:
        db.close()
    _check_content(path, health)
    pending = SpillJournal(path).pending()
    if pending:
        health.lines.append(f"{len(pending)} spilled passes wait in {pending[0].parent} (not in the store yet): "
                            "`railc-hil store replay` commits them (`run` and `daemon` do so first)")
    return health


def _check_content(path: Path, health: Health) -> None:
    """Every run, pass summary, profile and signal read back as the commands read them."""
    problems: list[str] = []
    counts = {"runs": 0, "passes": 0, "profiles": 0, "signals": 0}
    try:
        store = Store(path, read_only=True)
    except StoreDamaged as exc:
        health.problem(f"content: cannot be read: {exc}")
        return
    with store, store.snapshot():
        for table, columns in (("runs", "id"), ("iterations", "run_id, iteration"),
                               ("profiles", "run_id, iteration"), ("signals", "run_id, iteration, name")):
            for row in _walk(store.db, table, columns, problems):
                try:
                    _read_back(store, table, row[1:])
                    counts["passes" if table == "iterations" else table] += 1
                except StoreError as exc:  # in a whole store every row's key is found again
                    problems.append(str(exc).split("; `railc-hil")[0])
    listed = "; ".join(problems[:MAX_LISTED]) + ("; ..." if len(problems) > MAX_LISTED else "")
    read = ", ".join(f"{n} {what}" for what, n in counts.items())
    if problems:
        health.problem(f"content: {len(problems)} problems ({listed}); read back whole: {read}")
    else:
        health.lines.append(f"content: ok ({read} read back, every checksum matches)")


def _read_back(store: Store, table: str, key: tuple) -> None:
    if table == "runs":
        store.run_info(key[0])
        store.config_toml(key[0])
    elif table == "iterations":
        row = store.db.execute("SELECT summary_json FROM iterations WHERE run_id = ? AND iteration = ?",
                               key).fetchone()
        stored_summary(store.path, key[0], row[0] if row else None)
    elif table == "profiles":
        store.profile(*key)
    else:
        row = store.db.execute("SELECT dtype, shape_json, data, sha256 FROM signals WHERE run_id = ? AND iteration = ?"
                               " AND name = ?", key).fetchone()
        decode_array(store.path, f"signal {key[2]} of run {key[0]} iteration {key[1]}", *(row or (None,) * 4))


def _walk(db: StoreConnection, table: str, columns: str, problems: list[str]) -> Iterator[tuple]:
    """(rowid, *columns) of every row SQLite can still reach, in rowid order; each stretch it
    cannot is a problem, and the walk goes on after it. Every step moves past the last rowid, so
    the walk ends even in a b-tree whose damage hands back a rowid out of order (which SQLite's
    quick_check may not see: a cell whose rowid became 0 between 8 and 10 made the walk go round
    1..8, 0, 1.. for ever)."""
    after = -MAX_ROWID - 1
    while True:
        try:
            row = _row_after(db, table, columns, after)
        except StoreDamaged:
            resume = _reachable_after(db, table, columns, after)
            problems.append(f"{table}: rows after rowid {after} up to {resume if resume is not None else 'the end'} "
                            "cannot be read")
            if resume is None:
                return
            after = resume
            continue
        if row is None:
            return
        after = row[0]
        yield row


def _row_after(db: StoreConnection, table: str, columns: str, after: int) -> tuple | None:
    """The row of the smallest rowid > ``after``; StoreDamaged if SQLite cannot read there or
    hands back a row that is not after ``after`` (a damaged b-tree)."""
    row = db.execute(f"SELECT rowid, {columns} FROM {table} WHERE rowid > ? ORDER BY rowid LIMIT 1",
                     (after,)).fetchone()
    if row is not None and not (isinstance(row[0], int) and row[0] > after):
        raise damaged(db.store_path, f"{table}: rowid {row[0]!r} found after rowid {after}")
    return row


def _reachable_after(db: StoreConnection, table: str, columns: str, failing: int) -> int | None:
    """The smallest x > ``failing`` from which SQLite can read on (``rowid > x`` answers with a
    row after x whose ``columns`` read, or none), by doubling then bisection; None if nothing
    after the damage can be reached. At most about 2 x 64 queries. The same columns as the walk's:
    a row whose rowid reads but whose text is not UTF-8 once sent the walk on one rowid at a time
    from -2**63."""

    def reachable(x: int) -> bool:
        try:
            _row_after(db, table, columns, x)
            return True
        except StoreDamaged:
            return False

    step = 1
    while not reachable(min(failing + step, MAX_ROWID)):
        if failing + step >= MAX_ROWID:
            return None
        step *= 2
    lo, hi = failing + step // 2, min(failing + step, MAX_ROWID)  # reachable(lo) False (or lo = failing)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if reachable(mid) else (mid, hi)
    return hi


# -- recover ---------------------------------------------------------------------------------


@dataclass
class Recovered:
    """What ``recover`` copied and what it could not, per table."""

    copied: dict[str, int] = field(default_factory=dict)
    lost: list[str] = field(default_factory=list)


def recover(source: Path, target: Path) -> Recovered:
    """Copy what reads back whole from ``source`` into a new store at ``target`` (which must not exist)."""
    if target.exists() or target.is_symlink():
        raise StoreError(f"{target}: exists; `store recover` writes a new file, never over one")
    db = open_read_only(source)
    result = Recovered()
    try:
        create_whole(target, lambda new: _copy_into(source, db, new, result))
    finally:
        db.close()
    return result


def _copy_into(source: Path, db: StoreConnection, new: StoreConnection, result: Recovered) -> None:
    build_new_store(new)
    new.execute("PRAGMA foreign_keys=ON")
    new.execute("BEGIN IMMEDIATE")
    kept: dict[str, set] = {"sweeps": set(), "runs": set(), "passes": set()}
    for table, columns in COPIED.items():
        n = 0
        for rowid, *values in _walk(db, table, "rowid", result.lost):
            row = _readable(db, table, columns, rowid)
            values = dict(zip(columns, row)) if row is not None else None
            if values is None or not _fits(source, table, values, kept):
                result.lost.append(f"{table}: the row at rowid {rowid} does not read back whole")
                continue
            new.execute(f"INSERT INTO {table} ({', '.join(columns)}) VALUES ({', '.join('?' * len(columns))})",
                        tuple(values[c] for c in columns))
            n += 1
        result.copied[table] = n
    new.execute("COMMIT")


def _readable(db: StoreConnection, table: str, columns: tuple[str, ...], rowid: int) -> tuple | None:
    try:
        return db.execute(f"SELECT {', '.join(columns)} FROM {table} WHERE rowid = ?", (rowid,)).fetchone()
    except StoreDamaged:
        return None


def _fits(path: Path, table: str, row: dict, kept: dict[str, set]) -> bool:
    """Whether a row read back whole (its values decode and verify) and refers only to rows kept;
    a run's link to a sweep or to the run it resumed that was lost becomes NULL (in ``row``)."""
    try:
        if table == "sweeps":
            ok = isinstance(row["id"], int) and all(isinstance(row[c], str) for c in ("created_at", "config_toml",
                                                                                    "spec_json"))
            ok = ok and stored_json(path, "spec", row["spec_json"]) is not None
            if ok:
                kept["sweeps"].add(row["id"])
            return ok
        if table == "runs":
            values = [row[c] for c in RUN_COLUMNS[:7]] + [0, row["status"], row["reason"], row["resumed_from"]]
            ok = all(isinstance(v, t) for v, t in zip(values, RUN_FIELD_TYPES)) and row["status"] in RUN_STATUSES
            ok = ok and plausible_size(row["n_axes"], row["n_samples"], row["sample_time"])
            ok = ok and isinstance(row["config_toml"], str)
            if ok:
                row["resumed_from"] = row["resumed_from"] if row["resumed_from"] in kept["runs"] else None
                row["sweep_id"] = row["sweep_id"] if row["sweep_id"] in kept["sweeps"] else None
                kept["runs"].add(row["id"])
            return ok
        if row["run_id"] not in kept["runs"]:
            return False
        if table == "iterations":
            stored_summary(path, row["run_id"], row["summary_json"])
            kept["passes"].add((row["run_id"], row["iteration"]))
            return True
        if (row["run_id"], row["iteration"]) not in kept["passes"]:
            return False
        what = f"{table} of run {row['run_id']}"
        decode_array(path, what, row["dtype"], row["shape_json"], row["data"], row["sha256"])
        if table == "profiles":
            return all(isinstance(stored_json(path, what, row[c]), list) for c in ("kp_json", "kd_json"))
        return True
    except StoreDamaged:
        return False
