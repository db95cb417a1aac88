"""`railc-hil router`: Zenoh's own router (the eclipse-zenoh package opened in router mode) with
the latest-state storages of its config, for trying a fleet on one machine and for tests, where
zenohd is not installed. zenohd with configs/zenohd-router.json5 stays the production router
(docs/fleet.md); both keep the same storages, so every watcher works the same against either.

It runs until SIGTERM or SIGINT (exit 0). A config that cannot be read, is not in router mode or
names a storage it cannot keep, and an endpoint it cannot listen on (a port in use), are one line
and exit 2 (TelemetryError, railc_hil/app/cli.py), before anything listens.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import signal
import threading
from importlib.resources import as_file, files
from pathlib import Path

import zenoh

from railc_hil.telemetry.errors import TelemetryError
from railc_hil.telemetry.publisher import zenoh_message
from railc_hil.telemetry.storage import LatestStorage, storage_key_exprs

log = logging.getLogger(__name__)

DEFAULT_CONFIG = "router.json5"  # in railc_hil/app, package data


def one_line(exc: zenoh.ZError) -> str:
    """A config error of Zenoh's in one line: its JSON5 parser's multi-line report as "line L,
    column C: what it expected", a wrapped message as the message itself."""
    text = zenoh_message(exc)
    where, expected = re.search(r"--> (\d+):(\d+)", text), re.search(r"^\s*= (.+)$", text, re.M)
    if where and expected:
        return f"line {where[1]}, column {where[2]}: {expected[1].strip()}"
    wrapped = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text)
    return wrapped[1] if wrapped else " ".join(text.split())


def router_config(path: Path | None, listen: str | None) -> zenoh.Config:
    """The router's Zenoh config: ``path``, or the built-in one, with ``listen`` (if given)
    replacing its listen endpoints; TelemetryError if it cannot be read or is not a router's."""
    where = str(path) if path is not None else "the built-in router config"
    try:
        if path is None:
            with as_file(files("railc_hil.app") / DEFAULT_CONFIG) as builtin:
                config = zenoh.Config.from_file(str(builtin))
        else:
            config = zenoh.Config.from_file(str(path))
        if listen is not None:
            config.insert_json5("listen/endpoints", json.dumps([listen]))
    except zenoh.ZError as exc:
        raise TelemetryError(f"router: {where if listen is None else f'--listen {listen}'}: {one_line(exc)}") from exc
    if config.get_json("mode") != '"router"':
        raise TelemetryError(f"router: {where}: mode is {config.get_json('mode')}, expected \"router\"")
    if config.get_json("scouting/multicast/enabled") != "false":
        log.warning("router: %s leaves multicast scouting on (Zenoh's default): the router announces itself on the "
                    "local network", where)
    return config


def storages(config: zenoh.Config, path: Path | None) -> dict[str, str]:
    """The config's storages (storage_key_exprs), a problem with them named by the config's file."""
    try:
        return storage_key_exprs(config)
    except TelemetryError as exc:
        raise TelemetryError(f"router: {path or 'the built-in router config'}: {exc}") from exc


def listening(config: zenoh.Config) -> str:
    return ", ".join(json.loads(config.get_json("listen/endpoints") or "[]")) or "no endpoint"


def cmd_router(args: argparse.Namespace) -> int:
    config = router_config(args.config, args.listen)
    key_exprs = storages(config, args.config)
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise TelemetryError(f"router: cannot listen on {listening(config)}: {zenoh_message(exc)}") from exc
    try:
        storage = LatestStorage(session, list(key_exprs.values()), args.max_keys, args.max_payload)
        kept = (f"storages {', '.join(key_exprs)} (memory, up to {args.max_keys} keys of {args.max_payload} B)"
                if key_exprs else "no storage")
        print(f"router: listening on {listening(config)}; {kept}; until SIGTERM or Ctrl-C", flush=True)
        stop.wait()
        storage.close()
        if storage.dropped or storage.refused:
            log.warning("router: storage dropped %d oldest keys and refused %d oversized samples", storage.dropped,
                        storage.refused)
    finally:
        session.close()
    return 0
