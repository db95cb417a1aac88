"""`railc-hil history-server`: a robot's history, served read-only from its store while its
daemon is stopped (after a fault, the daemon exits and a person must look first; its history
must stay reachable meanwhile). It answers the same selectors as the daemon's own history
queryables (``history/**`` and the per-pass keys ``run/**``) and nothing else: no status, no
``alive`` token, so no monitor takes the robot for running.

The store is opened read-only per query (SQLite ``mode=ro``): a missing file is an error, never
created; nothing is ever written, so it is safe beside a daemon that may start again.
"""

from __future__ import annotations

import argparse
import signal
import sqlite3
import threading
from pathlib import Path
from urllib.parse import quote

import zenoh

from railc_hil.app.config import load_config
from railc_hil.data.store import Store, StoreError
from railc_hil.telemetry.publisher import (
    TelemetryError,
    arm_prefix,
    declare_history,
    publisher_config,
    subscriber_config,
    zenoh_message,
)


class ReadOnlyStore(Store):
    """A Store opened with SQLite's ``mode=ro``: reads only, never creates the file, the
    schema or a migration. A store of a schema version a read-only opening cannot read as it is
    is refused (say which; Store._check_schema)."""

    def __init__(self, path: Path) -> None:  # replaces Store.__init__, which creates and migrates
        self.path = Path(path)
        if not self.path.is_file():
            raise StoreError(f"{self.path}: no store there (the history server never creates one)")
        self.db = sqlite3.connect(f"file:{quote(str(self.path.resolve()))}?mode=ro", uri=True, isolation_level=None)
        try:
            self._check_schema()
        except sqlite3.Error as exc:
            self.db.close()
            raise StoreError(f"{self.path}: not a railc-hil store ({exc})") from exc
        except StoreError:
            self.db.close()
            raise


def serve(session: zenoh.Session, robot: str, arm: str, store_path: Path, stop: threading.Event) -> None:
    """Answer history queries for ``robot``/``arm`` from ``store_path`` until ``stop`` is set."""
    with ReadOnlyStore(store_path):  # fail at start, not at the first query, on a missing or foreign file
        pass
    handles = declare_history(session, arm_prefix(robot, arm), store_path, open_store=ReadOnlyStore)
    try:
        stop.wait()
    finally:
        for handle in handles:
            handle.undeclare()


def cmd_history_server(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    section = config.telemetry
    # default: the daemon's own Zenoh file (the same router, credentials and ACL)
    zconfig = publisher_config(section) if args.zenoh_config is None else subscriber_config(None, args.zenoh_config)
    store_path = config.store.path
    try:
        session = zenoh.open(zconfig)
    except zenoh.ZError as exc:
        raise TelemetryError(f"history-server: cannot open the Zenoh session: {zenoh_message(exc)}") from exc
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        print(f"history-server: serving {arm_prefix(section.robot, section.arm)}/{{history,run}}/** from "
              f"{store_path} (read-only)", flush=True)
        serve(session, section.robot, section.arm, store_path, stop)
    finally:
        session.close()
    return 0
