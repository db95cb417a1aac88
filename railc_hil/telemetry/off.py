"""Telemetry off: what a run gets when [telemetry] is disabled, apart from publisher.py so that
such a run never imports Zenoh (start-up, docs/fast-offline.md)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from railc_hil.control.laws import LearningLaw
from railc_hil.runtime.session import SessionHooks

if TYPE_CHECKING:
    from railc_hil.data.store import RunInfo
    from railc_hil.telemetry.alerts import Alert

NO_HOOKS = SessionHooks(on_pass=lambda summary, signals: None)  # a callable on_pass, so callers may chain it


class TelemetryOff:
    """Telemetry disabled, or failed to start when not required: hooks that do nothing."""

    dropped = 0

    def alert(self, alert: Alert) -> None:
        pass

    def session_hooks(self, run: RunInfo, law: LearningLaw, store: str | None = None) -> SessionHooks:
        return NO_HOOKS

    def close(self) -> None:
        pass

    def __enter__(self) -> TelemetryOff:
        return self

    def __exit__(self, *exc: object) -> None:
        pass
