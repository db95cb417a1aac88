"""The fleet commands of ``railc-hil``: watching many robots through a Zenoh router.
See docs/fleet.md. ``railc-hil monitor --fleet`` is in railc_hil/telemetry/monitor.py."""

from __future__ import annotations

import argparse

from railc_hil.app import history_server
from railc_hil.web import foxglove
from railc_hil.web import server as web_server


def add_commands(sub: argparse._SubParsersAction) -> None:
    """``history-server``, ``web`` and ``foxglove``."""
    history_server.add_command(sub)
    web_server.add_command(sub)
    foxglove.add_command(sub)
