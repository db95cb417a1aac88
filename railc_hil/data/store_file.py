"""A new store is created whole or not at all.

SQLite creates a database file at its first write and then fills it statement by statement, so a
creation that fails half-way (a disk with 48 KB free, a kill) leaves a file with a header and no
tables, which every later command must refuse as not ours. Here the store is built under a
temporary name in the same folder (same file system), closed (its WAL checkpointed away), fsynced,
and only then linked into place; a failure removes the temporary file and its companions, so
nothing is left that a later command would refuse. ``os.link`` rather than a rename: if another
process created the store meanwhile, theirs stays and ours is dropped.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Callable
from pathlib import Path

from railc_hil.data.store_errors import StoreConnection, StoreError, StoreUnwritable, connect

COMPANIONS = ("-journal", "-wal", "-shm")  # SQLite's files beside a database

NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def create_whole(path: Path, build: Callable[[StoreConnection], None]) -> None:
    """Make the store at ``path`` with ``build`` (its schema) unless a store appears there first."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise unwritable(path, "cannot make its folder", exc) from exc
    temporary = path.with_name(f".{path.name}.creating-{os.getpid()}")
    try:
        db = connect(path, str(temporary))
        try:
            build(db)
        finally:
            db.close()
        _fsync(temporary)
        _link_into_place(temporary, path)
        _fsync(path.parent)
    except OSError as exc:
        raise unwritable(path, "cannot be created", exc) from exc
    except StoreUnwritable as exc:
        raise StoreUnwritable(f"{path}: cannot be created, {str(exc).split(': ', 1)[-1]}", exc.code) from exc
    finally:
        for name in ("", *COMPANIONS):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(f"{temporary}{name}")


def _link_into_place(temporary: Path, path: Path) -> None:
    """``temporary`` becomes ``path``; an empty file at ``path`` (nothing in it to lose) is
    replaced, a store another process created meanwhile is kept."""
    try:
        os.link(temporary, path)
        return
    except FileExistsError:
        if path.stat().st_size > 0:
            return  # another process made it: theirs is the store
        os.replace(temporary, path)
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP):
            raise
        if path.exists() and path.stat().st_size > 0:
            return
        os.replace(temporary, path)  # a file system without hard links (FAT, some FUSE)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def unwritable(path: Path, what: str, exc: OSError) -> StoreError:
    """An OSError while writing a store's files, as the store's kind of error."""
    if exc.errno in NO_SPACE or exc.errno in (errno.EIO, errno.EROFS):
        return StoreUnwritable(f"{path}: {what} ({exc.strerror})")
    return StoreError(f"store.path: {path}: {what} ({exc.strerror})")
