"""`railc-hil daemon`: the long-running service on the robot's industrial PC.

Passes run on the schedule of [service] (a count, or until stopped, each ``period`` after the
previous one). SIGTERM / SIGINT end the pass in flight through the abort path (zero command,
disable, store it as interrupted) and the process exits 0 after the commit. A fault-aborted
pass exits 3, which the unit file keeps systemd from restarting: a robot that tripped waits
for a person. systemd's readiness and watchdog notifications are sent when NOTIFY_SOCKET is set.
"""

from __future__ import annotations

import logging
import time

from railc_hil.app.config import Config
from railc_hil.app.journal import configure_logging
from railc_hil.app.run_sequence import RunObserver, RunPlan, execute_run
from railc_hil.app.sd_notify import Notifier
from railc_hil.app.start_checks import drift_warning
from railc_hil.control.laws import LearningLaw
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.signals import PassSignals
from railc_hil.data.states import LoopState, RunStatus
from railc_hil.data.store import RunInfo
from railc_hil.runtime.session import EXIT_ABORTED, Session
from railc_hil.telemetry.alerts import AlertWatch

log = logging.getLogger("railc_hil.app.daemon")

# store.signal_retention when the config leaves it unset: full-rate signals of a run's newest
# 100 passes (about 90 MB at 1 kHz for the paper's 6.28 s pass), since a daemon runs until
# stopped. Summaries and profiles are all kept; `railc-hil store prune` thins them.
DAEMON_SIGNAL_RETENTION = 100


class SystemdReporter(RunObserver):
    """systemd's side of the run: READY once the drives are enabled, a status line per pass, the
    watchdog kicked from inside the loop and between passes (a long gap between kicks is an
    alert: systemd ends the service after WATCHDOG_USEC without one), STOPPING at the end."""

    def __init__(self, config: Config, notifier: Notifier) -> None:
        self.config, self.notifier, self.run_id = config, notifier, 0
        self.watch: AlertWatch | None = None
        self._kicked: float | None = None  # time.monotonic() of the last keep-alive once READY

    def started(self, run: RunInfo, law: LearningLaw, resumed: bool) -> None:
        self.run_id, d = run.id, run.descriptor
        log.info("store %s: full-rate signals of each run's newest %d passes are kept (store.signal_retention)",
                 self.config.store.path, self.config.store.signal_retention)
        log.info("run %d: law %s on backend %s (%s mode), joints %s, Ts %g s, %s passes", run.id, d.law.name,
                 d.backend, d.command_mode, ", ".join(d.joint_names), d.sample_time,
                 self.config.service.passes or "unlimited")

    def alerting(self, watch: AlertWatch) -> None:
        self.watch = watch

    def on_pass(self, summary: IterationSummary, signals: PassSignals | None) -> None:
        self.notifier.status(f"run {self.run_id}: pass {summary.iteration} {summary.status}")
        self.keepalive()

    def on_status(self, state: LoopState, iteration: int, reason: str | None) -> None:
        # READY only once the drives are open and enabled (the first status comes after
        # enable): the watchdog starts with READY, and opening CAN drives can take seconds
        if not self.notifier.is_ready:
            self.notifier.ready(f"run {self.run_id} started")
            self._kicked = time.monotonic()

    def keepalive(self) -> None:
        interval = self.notifier.watchdog_timeout
        if interval is not None and self._kicked is not None and self.watch is not None:
            now = time.monotonic()
            self.watch.keepalive_gap(now - self._kicked, interval)
            self._kicked = now
        self.notifier.keepalive()

    def finished(self, session: Session) -> None:
        self.notifier.stopping()


def run_daemon(config: Config, config_text: str) -> int:
    configure_logging(logging.INFO, force=True)  # with syslog priorities when stderr is the journal
    config = bounded_retention(config)
    plan = RunPlan(config.service.passes or None, config.service.period)
    warning = drift_warning(config.learning.law, plan.passes)
    if warning is not None:
        log.warning("%s", warning)
    result = execute_run(config, config_text, plan, SystemdReporter(config, Notifier.from_env()))
    level = logging.ERROR if result.status == RunStatus.ABORTED else logging.INFO
    log.log(level, "run %d %s%s", result.run_id, result.status, f": {result.reason}" if result.reason else "")
    return EXIT_ABORTED if result.status == RunStatus.ABORTED else 0


def bounded_retention(config: Config) -> Config:
    """The config with DAEMON_SIGNAL_RETENTION where store.signal_retention is unset."""
    if config.store.signal_retention is not None:
        return config
    return config.model_copy(update={"store": config.store.model_copy(update={"signal_retention":
                                                                                 DAEMON_SIGNAL_RETENTION})})
