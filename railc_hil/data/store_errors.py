"""What can go wrong with a store, as three kinds a caller can act on, and the SQLite connection
that sorts every error it meets into them.

- ``StoreError``: the store cannot be used as asked (no run N, a file that is not a store, bad
  arguments); the message names the problem. Bad input: exit 2.
- ``StoreUnwritable``: the machine, not the input: the disk is full, another process has held
  the write lock past the wait, an I/O error, a file system gone read-only. It may pass
  (``retryable``); what ran is kept (railc_hil/data/spill.py). Exit 5.
- ``StoreDamaged``: the file is damaged (SQLite's SQLITE_CORRUPT / SQLITE_NOTADB, text that is
  not UTF-8, a checksum that fails, a row that does not decode). It will not pass by waiting;
  ``railc-hil store check`` says where and ``store recover`` saves what can be read. Exit 6.

SQLite reports these as ``sqlite3.OperationalError`` / ``DatabaseError`` with an error code
(``sqlite_errorcode``, Python 3.11). ``StoreConnection`` turns them into the kinds above at the
one place every query passes, so no command meets a raw SQLite error of these kinds, and the
text of a damaged row (possibly a whole config) never lands in a message.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

# SQLite's primary result codes (sqlite3.h); an extended code keeps its primary in the low byte
SQLITE_PERM, SQLITE_BUSY, SQLITE_LOCKED, SQLITE_NOMEM, SQLITE_READONLY = 3, 5, 6, 7, 8
SQLITE_IOERR, SQLITE_CORRUPT, SQLITE_FULL, SQLITE_CANTOPEN, SQLITE_PROTOCOL = 10, 11, 13, 14, 15
SQLITE_NOTADB = 26
SQLITE_ERROR = 1
# SQLITE_ERROR messages that, in a file identified as ours at its schema version, mean its schema
# text (page 1's sqlite_master) was overwritten: a column or table our statements name is gone
SCHEMA_GONE = ("no such column", "no such table")

DAMAGE_CODES = frozenset({SQLITE_CORRUPT, SQLITE_NOTADB})
UNWRITABLE_CODES = frozenset({SQLITE_PERM, SQLITE_BUSY, SQLITE_LOCKED, SQLITE_NOMEM, SQLITE_READONLY, SQLITE_IOERR,
                              SQLITE_FULL, SQLITE_CANTOPEN, SQLITE_PROTOCOL})
# worth another try after a pause: a lock is released, space is freed, a flaky disk answers
RETRYABLE_CODES = frozenset({SQLITE_BUSY, SQLITE_LOCKED, SQLITE_NOMEM, SQLITE_IOERR, SQLITE_FULL, SQLITE_PROTOCOL})

MAX_DETAIL = 200  # characters of SQLite's own description kept in a message
CHECK_HINT = "`railc-hil store check` says where, `railc-hil store recover` saves the runs that can be read"


class StoreError(RuntimeError):
    """A store that cannot be used as asked; the message names the problem."""


class StoreUnwritable(StoreError):
    """The store cannot be written now (disk full, locked, I/O error, read-only); ``code`` is
    SQLite's primary result code, or 0 when the check was ours (too little free space)."""

    def __init__(self, message: str, code: int = 0) -> None:
        super().__init__(message)
        self.code = code

    @property
    def retryable(self) -> bool:
        return self.code in RETRYABLE_CODES

    @property
    def busy(self) -> bool:
        return self.code in (SQLITE_BUSY, SQLITE_LOCKED)


class StoreDamaged(StoreError):
    """The store's file is damaged; the message says what was met and names `store check`."""


def damaged(path: Path | str, detail: str) -> StoreDamaged:
    """One line: SQLite's message about a damaged schema quotes its SQL, newlines and all."""
    detail = " ".join(detail.split())
    if len(detail) > MAX_DETAIL:
        detail = detail[:MAX_DETAIL] + "..."
    return StoreDamaged(f"{path}: the store is damaged ({detail}); {CHECK_HINT}")


def primary_code(exc: sqlite3.Error) -> int:
    code = getattr(exc, "sqlite_errorcode", None)
    return -1 if code is None else code & 0xFF


def translated(path: Path | str, exc: sqlite3.Error, reading: bool = False) -> Exception:
    """The store's kind of error for SQLite's ``exc`` (``exc`` itself when it is neither damage
    nor a failure to write: a bug or a schema that is not ours). ``reading``: on a read-only
    connection, where the same causes (a full disk with no room for SQLite's -shm file, an I/O
    error) keep the store from being read."""
    code = primary_code(exc)
    if code in DAMAGE_CODES or (code == SQLITE_ERROR and str(exc).startswith(SCHEMA_GONE)):
        return damaged(path, str(exc))
    if code in UNWRITABLE_CODES:
        what = "busy: another process holds its write lock" if code in (SQLITE_BUSY, SQLITE_LOCKED) else str(exc)
        if reading and code == SQLITE_IOERR:
            what += ": a full disk leaves SQLite no room for the store's -shm file, or the disk fails"
        return StoreUnwritable(f"{path}: cannot be {'read' if reading else 'written'} ({what})", code)
    return exc


def _raise_translated(path: Path, exc: sqlite3.Error | UnicodeDecodeError, reading: bool = False) -> NoReturn:
    if isinstance(exc, UnicodeDecodeError):  # sqlite3 decoding SQLite's message, which quotes damaged bytes
        raise damaged(path, f"SQLite's own message is not UTF-8 (byte {exc.start}): the schema or a page is damaged") \
            from None
    new = translated(path, exc, reading)
    if new is exc:
        raise exc
    raise new from exc


class StoreCursor(sqlite3.Cursor):
    """A cursor whose fetches raise the store's kinds of error (see StoreConnection)."""

    connection: StoreConnection

    def fetchone(self):
        try:
            return super().fetchone()
        except (sqlite3.Error, UnicodeDecodeError) as exc:
            _raise_translated(self.connection.store_path, exc, self.connection.reading)

    def fetchall(self):
        try:
            return super().fetchall()
        except (sqlite3.Error, UnicodeDecodeError) as exc:
            _raise_translated(self.connection.store_path, exc, self.connection.reading)

    def fetchmany(self, size: int = 1):
        try:
            return super().fetchmany(size)
        except (sqlite3.Error, UnicodeDecodeError) as exc:
            _raise_translated(self.connection.store_path, exc, self.connection.reading)

    def __next__(self):
        try:
            return super().__next__()
        except (sqlite3.Error, UnicodeDecodeError) as exc:
            _raise_translated(self.connection.store_path, exc, self.connection.reading)


class StoreConnection(sqlite3.Connection):
    """sqlite3's connection, with every statement's and fetch's SQLite error sorted into
    StoreDamaged / StoreUnwritable, and TEXT decoded strictly: text that is not UTF-8 is damage
    (sqlite3's own message would quote the text)."""

    store_path: Path
    reading: bool = False  # a read-only connection (mode=ro)

    def execute(self, sql: str, parameters=(), /) -> StoreCursor:
        try:
            return self.cursor(StoreCursor).execute(sql, parameters)
        except (sqlite3.Error, UnicodeDecodeError) as exc:
            _raise_translated(self.store_path, exc, self.reading)

    def executescript(self, script: str, /) -> sqlite3.Cursor:
        try:
            return super().executescript(script)
        except (sqlite3.Error, UnicodeDecodeError) as exc:
            _raise_translated(self.store_path, exc, self.reading)


def connect(path: Path, target: str, *, uri: bool = False, timeout: float = 5.0) -> StoreConnection:
    """A StoreConnection to ``target`` (a path or a ``file:`` URI) for the store at ``path``;
    explicit transactions only. An error at open is the store's kind too."""
    try:
        db = sqlite3.connect(target, uri=uri, timeout=timeout, isolation_level=None, factory=StoreConnection)
    except sqlite3.Error as exc:
        _raise_translated(path, exc, "mode=ro" in target)
    db.store_path = path
    db.reading = "mode=ro" in target
    db.text_factory = _strict_text(path)
    return db


def _strict_text(path: Path) -> Callable[[bytes], str]:
    def decode(raw: bytes) -> str:
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise damaged(path, f"text of {len(raw)} bytes is not UTF-8 (byte {exc.start})") from None
    return decode
