"""The robot's alerts: what needs a person, raised by the robot itself from what its session
reports, as one message per alert (docs/telemetry.md, *alert*).

Kinds: ``divergence`` (a joint's max|e| growing over passes by a robust trend:
railc_hil/telemetry/divergence.py), ``saturation`` (a joint's command at its limit), ``guard``
(the divergence guard rolled back or slowed learning), ``fault`` (a pass or the run aborted by
anything but a stop asked for), ``overrun`` (more than OVERRUN_SHARE of a pass's ticks begun
late: the loop cannot keep its period on this machine), ``watchdog`` (systemd's watchdog
kept waiting long enough to be at risk). A stop asked for (SIGTERM, Ctrl-C, the passes
reached) is a state, never an alert: its pass reports ``stopped``, not ``aborted``.

Conditions that persist from pass to pass (saturation, overruns, a divergence) are reported
when they start, and again only after a pass without them, so a robot at its limit for an
hour sends one alert, not one a pass. Every alert goes to every sink: the log (the journal,
at warning or err) and telemetry's ``alert`` key.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum

from railc_hil.data.metrics import IterationSummary
from railc_hil.data.signals import PassSignals
from railc_hil.data.states import LoopState, PassStatus
from railc_hil.telemetry.divergence import DivergenceJudge

log = logging.getLogger("railc_hil.alerts")
OVERRUN_SHARE = 0.01  # of a pass's ticks begun late: beyond it the loop does not keep its period


class AlertKind(StrEnum):
    DIVERGENCE = "divergence"
    SATURATION = "saturation"
    GUARD = "guard"
    FAULT = "fault"
    OVERRUN = "overrun"
    WATCHDOG = "watchdog"


class Severity(StrEnum):
    """As the journal's priorities: ``warning`` (4) needs a look, ``error`` (3) needs a person."""

    WARNING = "warning"
    ERROR = "error"


LEVELS = {Severity.WARNING: logging.WARNING, Severity.ERROR: logging.ERROR}
SEVERITIES = {
    AlertKind.DIVERGENCE: Severity.ERROR, AlertKind.FAULT: Severity.ERROR, AlertKind.SATURATION: Severity.WARNING,
    AlertKind.GUARD: Severity.WARNING, AlertKind.OVERRUN: Severity.WARNING, AlertKind.WATCHDOG: Severity.WARNING,
}


@dataclass(frozen=True)
class Alert:
    """One alert: its kind, the run and pass it is about, a sentence for a person, its severity
    and when it was raised (Unix time, s)."""

    kind: AlertKind
    run: int
    iteration: int
    message: str
    severity: Severity
    time: float

    def to_json(self) -> dict:
        return {"kind": str(self.kind), "pass": self.iteration, "run": self.run, "message": self.message,
                "severity": str(self.severity), "time": self.time}


AlertSink = Callable[[Alert], None]


def log_alert(alert: Alert) -> None:
    """The alert as a log line at its severity: under systemd, a journal entry at priority 4 or 3."""
    log.log(LEVELS[alert.severity], "%s alert, run %d pass %d: %s", alert.kind, alert.run, alert.iteration,
            alert.message)


@dataclass(frozen=True)
class Joint:
    """What an alert says about a joint: its name and the units of its error and command."""

    name: str
    unit: str  # of the position error: rad or m
    command_unit: str  # N·m or N
    command_limit: float


class Episodes:
    """Which of a set of conditions have just started: each is reported when it turns true, and
    again only after it was false."""

    def __init__(self) -> None:
        self._on: set[object] = set()

    def started(self, key: object, now: bool) -> bool:
        was = key in self._on
        if now:
            self._on.add(key)
        else:
            self._on.discard(key)
        return now and not was


class AlertWatch:
    """A session's hooks (``on_pass``, ``on_status``) and the watchdog's (``keepalive_gap``, from
    the daemon's systemd side) that raise the robot's alerts for run ``run_id`` and hand each to
    every sink."""

    def __init__(self, run_id: int, joints: Sequence[Joint], sinks: Sequence[AlertSink],
                 judge: DivergenceJudge | None = None, clock: Callable[[], float] = time.time) -> None:
        self.run_id, self.joints, self.sinks, self.clock = run_id, list(joints), list(sinks), clock
        self.judge = judge or DivergenceJudge(len(self.joints))
        self.episodes = Episodes()
        self.iteration = 0  # the pass the session is at, for the watchdog's alerts
        self._faulted: set[tuple[int, str | None]] = set()

    def raise_alert(self, kind: AlertKind, iteration: int, message: str, severity: Severity | None = None) -> None:
        alert = Alert(kind, self.run_id, iteration, message, severity or SEVERITIES[kind], self.clock())
        for sink in self.sinks:
            sink(alert)

    def on_status(self, state: LoopState, iteration: int, reason: str | None) -> None:
        """A fault: the session says ``aborted`` (a stop asked for says ``stopped``). The same
        abort is reported by its pass and again as the run's end: one alert."""
        self.iteration = iteration
        if state is LoopState.ABORTED and (iteration, reason) not in self._faulted:
            self._faulted.add((iteration, reason))
            self.raise_alert(AlertKind.FAULT, iteration, reason or "aborted, no reason given")

    def on_pass(self, summary: IterationSummary, signals: PassSignals | None) -> None:
        i = summary.iteration
        if summary.guard is not None:
            self.raise_alert(AlertKind.GUARD, i, summary.guard.removeprefix("guard: "))
        if summary.status != PassStatus.COMPLETED:
            return
        for d in self.judge.observe(i, summary.max_abs_error):
            joint = self.joints[d.axis]
            self.raise_alert(AlertKind.DIVERGENCE, i,
                             f"{joint.name}: max|e| grew {d.growth:.3g}x over passes {d.first}-{d.last} (robust "
                             f"trend, {d.per_pass:.3g}x a pass) to {d.value:.3g} {joint.unit}")
        for j, (joint, count) in enumerate(zip(self.joints, summary.saturated_samples, strict=False)):
            if self.episodes.started(("saturation", j), count > 0):
                self.raise_alert(AlertKind.SATURATION, i,
                                 f"{joint.name}: command at its limit {joint.command_limit:g} {joint.command_unit} "
                                 f"for {count} sample{'' if count == 1 else 's'} of the pass")
        timing = summary.timing or {}
        overruns, ticks = timing.get("overruns") or 0, timing.get("ticks") or 0
        if self.episodes.started("overrun", overruns > OVERRUN_SHARE * ticks):
            late = timing.get("lateness_max") or 0.0
            self.raise_alert(AlertKind.OVERRUN, i, f"{overruns} of {ticks} ticks began late (overruns), the latest "
                                                   f"by {late * 1e3:.3g} ms")

    def keepalive_gap(self, gap: float, interval: float) -> None:
        """``gap`` s passed between two keep-alives of systemd's watchdog, which ends the service
        after ``interval`` s without one: from half of it on, the margin is gone."""
        if self.episodes.started("watchdog", gap > interval / 2):
            severity = Severity.ERROR if gap >= interval else Severity.WARNING
            self.raise_alert(AlertKind.WATCHDOG, self.iteration,
                             f"{gap:.3g} s without a watchdog keep-alive (systemd ends the service after "
                             f"{interval:g} s): the loop or the work between passes held it up", severity)

