"""Whose SQLite file is this? Decided before the store writes a byte to it.

``store.path`` is typed by a person, so it may name any file: another program's database (even
one with a ``runs`` table of its own), a log, a folder. Opening a file as a store would switch it
to WAL and add our tables, so it is identified first, from what can be read without changing it:

- the 100-byte SQLite header: the magic string, PRAGMA application_id (offset 68) and
  user_version (offset 60), read as bytes, no SQLite involved;
- for a file without an application_id, its tables through a read-only connection.

A railc-hil store carries ``APPLICATION_ID`` and user_version = its schema version. Stores made
before that (schema versions 1 to 3, application_id 0) are recognised by having exactly our
tables with exactly our columns and a schema_version row that agrees; they are migrated. Anything
else is refused with a StoreError that says what the file is, and is left untouched.
"""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

APPLICATION_ID = 0x5241494C  # "RAIL"
MAGIC = b"SQLite format 3\x00"
HEADER_SIZE = 100

Layout = dict[str, tuple[tuple[str, str, int, int], ...]]  # table -> (name, type, notnull, pk) per column


class StoreRefused(Exception):
    """The file is not ours or cannot be a store; the message says which and why."""


class Kind(Enum):
    NEW = "new"  # no file, or an empty one: ours to create
    OURS = "ours"  # our application_id
    LEGACY = "legacy"  # a store from before the application_id (schema ``version``)


@dataclass(frozen=True)
class Identity:
    kind: Kind
    version: int = 0  # the schema version of a LEGACY store


def layout(db: sqlite3.Connection) -> Layout:
    """Tables and their columns, SQLite's own tables left out."""
    names = [r[0] for r in db.execute(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' ORDER BY name")]
    return {n: tuple((c[1], c[2].upper(), c[3], c[5]) for c in db.execute(f'PRAGMA table_info("{n}")'))
            for n in names}


def identify(path: Path, legacy: Mapping[int, Layout]) -> Identity:
    """What ``path`` is, given the layouts of our schema versions that had no application_id."""
    _check_place(path)
    if not path.exists() or path.stat().st_size == 0:
        return Identity(Kind.NEW)
    if not path.is_file():
        raise StoreRefused(f"{path}: not a regular file")
    try:
        with open(path, "rb") as f:
            header = f.read(HEADER_SIZE)
    except OSError as exc:
        raise StoreRefused(f"{path}: cannot read: {exc.strerror}") from exc
    if len(header) < HEADER_SIZE or not header.startswith(MAGIC):
        raise StoreRefused(f"{path}: not an SQLite database, so not a railc-hil store; refusing to touch it")
    app_id = int.from_bytes(header[68:72], "big")
    if app_id == APPLICATION_ID:
        return Identity(Kind.OURS)
    if app_id != 0:
        raise StoreRefused(f"{path}: an SQLite database of another application (application_id 0x{app_id:08X}),"
                           " not a railc-hil store; refusing to touch it")
    # the header lags a WAL that was never checkpointed (a killed process): ask SQLite, read-only
    app_id, found, version = _read_only_look(path)
    if app_id == APPLICATION_ID:
        return Identity(Kind.OURS)
    if app_id != 0:
        raise StoreRefused(f"{path}: an SQLite database of another application (application_id 0x{app_id:08X}),"
                           " not a railc-hil store; refusing to touch it")
    for v, expected in legacy.items():
        if found == expected and version == v:
            return Identity(Kind.LEGACY, v)
    tables = ", ".join(found) or "no tables"
    raise StoreRefused(f"{path}: an SQLite database without railc-hil's application_id whose tables ({tables}) "
                       "are not those of a railc-hil store; refusing to touch it")


def _check_place(path: Path) -> None:
    """A store path that is a folder, or under a file, is refused by name."""
    if path.is_dir():
        raise StoreRefused(f"{path}: is a folder; store.path names the database file")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise StoreRefused(f"{path}: {parent} is a file, not a folder")
            if not path.exists() and not os.access(parent, os.W_OK | os.X_OK):
                raise StoreRefused(f"{path}: cannot create the store, {parent} is not writable")
            return


def _read_only_look(path: Path) -> tuple[int, Layout, int | None]:
    """application_id, layout and schema_version of a file opened read-only (nothing is
    written, no checkpoint)."""
    wal = Path(f"{path}-wal")
    # with no WAL content pending the file alone is the database: read it as immutable, which
    # takes no lock and, unlike mode=ro on a WAL database, creates no -wal / -shm files
    pending = wal.exists() and wal.stat().st_size > 0
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?{'mode=ro' if pending else 'immutable=1'}", uri=True)
    except sqlite3.Error as exc:
        raise StoreRefused(f"{path}: cannot open read-only to identify it: {exc}") from exc
    try:
        app_id = db.execute("PRAGMA application_id").fetchone()[0]
        found = layout(db)
        version = None
        if "schema_version" in found:
            rows = db.execute("SELECT version FROM schema_version").fetchall()
            version = rows[0][0] if len(rows) == 1 else None
        return app_id, found, version
    except sqlite3.Error as exc:
        raise StoreRefused(f"{path}: unreadable as SQLite ({exc}), so not a railc-hil store") from exc
    finally:
        db.close()
