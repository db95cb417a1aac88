"""Telemetry's errors, apart from publisher.py so that catching them (the CLI catches them for
every command) does not import Zenoh."""

from __future__ import annotations


class TelemetryError(RuntimeError):
    """Telemetry cannot start, or a message or reply cannot be decoded; the message says why."""


class Unreachable(TelemetryError):
    """The Zenoh session could not connect (nothing listens there yet, or it refused us)."""
