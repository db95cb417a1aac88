"""The fleet commands of ``railc-hil``: watching many robots through a Zenoh router (docs/fleet.md).
``railc-hil monitor --fleet`` is in railc_hil/telemetry/commands.py. The servers are imported
when a command runs, so building the parser (and ``--help``) imports neither Zenoh nor Foxglove."""

from __future__ import annotations

import argparse
from pathlib import Path

from railc_hil.telemetry.commands import zenoh_config_option, zenoh_options
from railc_hil.web.listen import parse_listen


def cmd_history_server(args: argparse.Namespace) -> int:
    from railc_hil.app.history_server import cmd_history_server as run

    return run(args)


def cmd_web(args: argparse.Namespace) -> int:
    from railc_hil.web.server import cmd_web as run

    return run(args)


def cmd_foxglove(args: argparse.Namespace) -> int:
    from railc_hil.web.foxglove import cmd_foxglove as run

    return run(args)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """``history-server``, ``web`` and ``foxglove``."""
    p = sub.add_parser("history-server", help="serve a robot's stored history read-only over Zenoh (daemon stopped)")
    p.add_argument("--config", type=Path, required=True, help="the robot's TOML config ([store], [telemetry])")
    zenoh_config_option(p, "default: the config's telemetry.zenoh_config")
    p.set_defaults(func=cmd_history_server)

    web = sub.add_parser("web", help="live web view of every arm (server-sent events from a Zenoh subscriber)")
    web.add_argument("--listen", type=parse_listen, default=("127.0.0.1", 8080), metavar="HOST:PORT",
                     help="where the page is served (default 127.0.0.1:8080)")
    zenoh_options(web, "router")
    web.set_defaults(func=cmd_web)

    fox = sub.add_parser("foxglove", help="bridge the fleet's telemetry to Foxglove (WebSocket, well-known schemas)")
    fox.add_argument("--listen", type=parse_listen, default=("127.0.0.1", 8765), metavar="HOST:PORT",
                     help="where Foxglove connects (default 127.0.0.1:8765)")
    zenoh_options(fox, "router")
    fox.set_defaults(func=cmd_foxglove)
