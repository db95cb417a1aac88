"""The arguments of `railc-hil monitor` and `railc-hil fetch-profile`, kept apart from
railc_hil.telemetry.monitor so that building the parser (and every `--help`) imports neither
Zenoh nor NumPy nor pydantic; the commands import the monitor when they run."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

# TelemetrySection's defaults of telemetry.robot and telemetry.arm (tests/test_cli_basics.py keeps
# them equal), spelled out so that the help can show them without importing the config models
DEFAULT_ROBOT, DEFAULT_ARM = "deicer", "arm"


def _seconds(text: str) -> float:
    """An argparse type: a time span, a finite number of seconds >= 0 (nan would wait forever)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, got {text!r}")
    return value


def _chunk(text: str) -> str:
    """An argparse type: one Zenoh key chunk, checked as the config checks telemetry.robot."""
    from pydantic import TypeAdapter, ValidationError

    from railc_hil.telemetry.settings import KeyChunk

    try:
        return TypeAdapter(KeyChunk).validate_python(text)
    except ValidationError:
        raise argparse.ArgumentTypeError(f"{text!r} is not one key chunk (letters, digits, _ . -)") from None


def cmd_monitor(args: argparse.Namespace) -> int:
    from railc_hil.telemetry.monitor import cmd_monitor as run

    return run(args)


def cmd_fetch_profile(args: argparse.Namespace) -> int:
    from railc_hil.telemetry.monitor import cmd_fetch_profile as run

    return run(args)


def zenoh_config_option(p: argparse.ArgumentParser, rest: str = "--connect replaces its endpoints") -> None:
    """``--zenoh-config FILE``, as every command that opens a Zenoh session takes it."""
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help=f"Zenoh JSON5 config of this side (TLS, user/password); {rest}")


def zenoh_options(p: argparse.ArgumentParser, peer: str) -> None:
    """``--connect ENDPOINT`` (the robot's or the router's) and ``--zenoh-config FILE``."""
    p.add_argument("--connect", metavar="ENDPOINT",
                   help=f"Zenoh endpoint of the {peer} (default tcp/127.0.0.1:7447, or the --zenoh-config file's)")
    zenoh_config_option(p)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """The ``monitor`` and ``fetch-profile`` subcommands of ``railc-hil``."""
    mon = sub.add_parser("monitor", help="live view of arms' telemetry over Zenoh (history first)")
    zenoh_options(mon, "robot")
    mon.add_argument("--robot", default="*", help="robot name or * (default: all)")
    mon.add_argument("--arm", default="*", help="arm name or * (default: all)")
    mon.add_argument("--duration", type=_seconds, metavar="S", help="exit after S seconds (default: run until Ctrl-C)")
    mon.add_argument("--fleet", action="store_true",
                     help="one line per arm (state, pass, last max|e| per joint, trend, alerts), alerts first")
    mon.set_defaults(func=cmd_monitor)

    fetch = sub.add_parser("fetch-profile", help="save a learned profile from a robot's history to a file")
    zenoh_options(fetch, "robot")
    fetch.add_argument("--robot", type=_chunk, default=DEFAULT_ROBOT, help="default: %(default)s")
    fetch.add_argument("--arm", type=_chunk, default=DEFAULT_ARM, help="default: %(default)s")
    fetch.add_argument("--run", type=int, help="the run (default: the newest with a profile)")
    fetch.add_argument("--iteration", type=int, help="the pass the profile was learned from (needs --run)")
    fetch.add_argument("--timeout", type=_seconds, default=5.0, help="s to wait for the reply (default: %(default)s)")
    fetch.add_argument("-o", "--output", type=Path, required=True, metavar="FILE", help="profile file (.npz)")
    fetch.set_defaults(func=cmd_fetch_profile)
