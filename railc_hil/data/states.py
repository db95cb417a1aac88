"""The states a run, a pass and the loop can be in: one vocabulary for the session, the store,
telemetry and the CLI. StrEnums, so they compare equal to, and serialise as, the strings the
store's CHECK constraints and the telemetry documents use."""

from __future__ import annotations

from enum import StrEnum


class RunStatus(StrEnum):
    RUNNING = "running"  # passes are being run (if its process died, it is shown as interrupted: run_owner.py)
    COMPLETED = "completed"  # the requested passes are done
    INTERRUPTED = "interrupted"  # stopped on request (SIGTERM, Ctrl-C) or found dead
    ABORTED = "aborted"  # the last pass ended in a fault


class PassStatus(StrEnum):
    COMPLETED = "completed"  # learned from, stored with its profile
    ABORTED = "aborted"  # stored with its reason, nothing learned


class LoopState(StrEnum):
    """What the session is doing now, as telemetry's status key reports it."""

    IDLE = "idle"
    RESETTING = "resetting"
    RUNNING = "running"
    ABORTED = "aborted"
    STOPPED = "stopped"
