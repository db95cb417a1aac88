"""The fleet commands of ``railc-hil``: watching many robots through a Zenoh router (docs/fleet.md).
``railc-hil monitor --fleet`` is in railc_hil/telemetry/commands.py. The servers are imported
when a command runs, so building the parser (and ``--help``) imports neither Zenoh nor Foxglove."""

from __future__ import annotations

import argparse
from pathlib import Path

from railc_hil.app.arg_types import positive_int
from railc_hil.telemetry.commands import zenoh_config_option, zenoh_options
from railc_hil.web.listen import parse_listen

ROUTER_MAX_KEYS, ROUTER_MAX_PAYLOAD = 100_000, 65_536  # railc_hil.telemetry.storage.MAX_KEYS, MAX_PAYLOAD


def cmd_history_server(args: argparse.Namespace) -> int:
    from railc_hil.app.history_server import cmd_history_server as run

    return run(args)


def cmd_router(args: argparse.Namespace) -> int:
    from railc_hil.app.router import cmd_router as run

    return run(args)


def add_router(sub: argparse._SubParsersAction) -> None:
    """``router``; its storage's bounds are spelled out here so that --help imports no Zenoh
    (railc_hil/telemetry/storage.py has the same defaults; tests/test_router.py keeps them equal)."""
    about = ("run a Zenoh router (eclipse-zenoh in router mode) that keeps every robot's latest state, so watchers "
             "that start late see robots that have stopped; for trying a fleet and for tests where zenohd is not "
             "installed (production: zenohd, docs/fleet.md)")
    p = sub.add_parser("router", help=about, description=about)
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="the router's Zenoh JSON5 config, its storages in zenohd's plugins/storage_manager format "
                        "(memory volumes); default: the built-in one, tcp/127.0.0.1:7447, no multicast scouting "
                        "(configs/zenoh-router.json5)")
    p.add_argument("--listen", metavar="ENDPOINT", help="replace the config's listen endpoints with this one, "
                   "e.g. tcp/127.0.0.1:7448")
    p.add_argument("--max-keys", type=positive_int, default=ROUTER_MAX_KEYS, metavar="N",
                   help="keys the storage keeps at most; the least recently written is dropped for a new one "
                        "(default: %(default)s)")
    p.add_argument("--max-payload", type=positive_int, default=ROUTER_MAX_PAYLOAD, metavar="BYTES",
                   help="largest sample kept, payload and attachment (default: %(default)s)")
    p.set_defaults(func=cmd_router)


def cmd_web(args: argparse.Namespace) -> int:
    from railc_hil.web.server import cmd_web as run

    return run(args)


def cmd_foxglove(args: argparse.Namespace) -> int:
    from railc_hil.web.foxglove import cmd_foxglove as run

    return run(args)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """``router``, ``history-server``, ``web`` and ``foxglove``."""
    add_router(sub)
    about = ("serve a robot's stored history read-only over Zenoh while its daemon is stopped, so the monitor and "
             "the web view still see it")
    p = sub.add_parser("history-server", help=about, description=about)
    p.add_argument("--config", type=Path, required=True, metavar="FILE",
                   help="the robot's TOML config: its [store] and [telemetry]")
    zenoh_config_option(p, "default: the config's telemetry.zenoh_config")
    p.set_defaults(func=cmd_history_server)

    about = "a live web view of every arm, in a browser: server-sent events from a Zenoh subscriber"
    web = sub.add_parser("web", help=about, description=about)
    web.add_argument("--listen", type=parse_listen, default=("127.0.0.1", 8080), metavar="HOST:PORT",
                     help="where the page is served (default 127.0.0.1:8080)")
    zenoh_options(web, "router")
    web.set_defaults(func=cmd_web)

    about = "bridge the fleet's telemetry to Foxglove Studio: a WebSocket server with Foxglove's own schemas"
    fox = sub.add_parser("foxglove", help=about, description=about)
    fox.add_argument("--listen", type=parse_listen, default=("127.0.0.1", 8765), metavar="HOST:PORT",
                     help="where Foxglove connects (default 127.0.0.1:8765)")
    zenoh_options(fox, "router")
    fox.set_defaults(func=cmd_foxglove)
