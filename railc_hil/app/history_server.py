"""`railc-hil history-server`: a robot's history, served read-only from its store while its
daemon is stopped (after a fault, the daemon exits and a person must look first; its history
must stay reachable meanwhile). It answers the same selectors as the daemon's own history
queryables (``history/**`` and the per-pass keys ``run/**``) and ``status``, which a watcher asks
first: the last state the store holds (the newest run, stopped or aborted, its last pass), as the
daemon's last status said it. It holds no ``alive`` token, so no monitor takes the robot for running,
and a watcher that starts late still sees the robot's last state.

The store is opened read-only per query, the way every reader opens it (``Store(path,
read_only=True)``: identified as a railc-hil store first, then SQLite's ``mode=ro``): a missing or
foreign file is an error, never created; nothing is ever written, so it is safe beside a daemon
that may start again.
"""

from __future__ import annotations

import argparse
import signal
import threading
from datetime import datetime
from pathlib import Path

import zenoh

from railc_hil.app.config import load_config
from railc_hil.data.states import LoopState, PassStatus, RunStatus
from railc_hil.data.store import Store, StoreError
from railc_hil.telemetry.publisher import (
    JSON,
    TelemetryError,
    arm_prefix,
    declare_history,
    encode_json,
    publisher_config,
    status_payload,
    subscriber_config,
    zenoh_message,
)


def last_status(store: Store) -> bytes:
    """The ``status`` message of the store's newest run as the daemon's last one said it: aborted
    (a fault ended it) or stopped, at the pass the session would have run next (the aborted pass,
    or the one after the last completed), its reason; stamped with the run's start, so any status
    the robot itself sent later (a router's storage has it) is the newer. A store without runs:
    idle."""
    runs = store.runs()
    if not runs:
        return status_payload(LoopState.IDLE, None, 0, None, 0, 0.0, store.uuid)
    run = runs[-1]
    summaries = store.summaries(run.id)
    last = summaries[-1] if summaries else None
    iteration = 0 if last is None else last.iteration + (last.status == PassStatus.COMPLETED)
    state = LoopState.ABORTED if run.status == RunStatus.ABORTED else LoopState.STOPPED
    started = datetime.fromisoformat(run.created_at).timestamp()
    return status_payload(state, run.id, iteration, run.reason, 0, started, store.uuid)


def declare_status(session: zenoh.Session, prefix: str, store_path: Path) -> zenoh.Queryable:
    """``<prefix>/status``, answered with last_status from the store opened read-only per query."""

    def reply(query: zenoh.Query) -> None:
        try:
            with Store(store_path, read_only=True) as store:
                payload = last_status(store)
        except StoreError as exc:  # a damaged or removed store: the querier hears why
            query.reply_err(encode_json({"error": str(exc)}))
            return
        query.reply(f"{prefix}/status", payload, encoding=JSON)

    return session.declare_queryable(f"{prefix}/status", reply)


def serve(session: zenoh.Session, robot: str, arm: str, store_path: Path, stop: threading.Event) -> None:
    """Answer history queries for ``robot``/``arm`` from ``store_path`` until ``stop`` is set."""
    with Store(store_path, read_only=True):  # fail at start, not at the first query, on a missing or foreign file
        pass
    prefix = arm_prefix(robot, arm)
    handles = [*declare_history(session, prefix, store_path), declare_status(session, prefix, store_path)]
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
        print(f"history-server: serving {arm_prefix(section.robot, section.arm)}/{{status,history/**,run/**}} from "
              f"{store_path} (read-only)", flush=True)
        serve(session, section.robot, section.arm, store_path, stop)
    finally:
        session.close()
    return 0
