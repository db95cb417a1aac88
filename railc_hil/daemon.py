"""`railc-hil daemon`: the long-running service on the robot's industrial PC.

Passes run on the schedule of [service] (a count, or until stopped, each ``period`` after the
previous one). SIGTERM / SIGINT end the pass in flight through the abort path (zero command,
disable, store it as interrupted) and the process exits 0 after the commit. A fault-aborted
pass exits 3, which the unit file keeps systemd from restarting: a robot that tripped waits
for a person. systemd's readiness and watchdog notifications are sent when NOTIFY_SOCKET is set.
"""

from __future__ import annotations

import logging
import sys

from railc_hil.assemble import make_law, make_reference, make_session
from railc_hil.backends import create_backend
from railc_hil.config import Config
from railc_hil.loop import PassSignals
from railc_hil.metrics import IterationSummary
from railc_hil.sd_notify import Notifier
from railc_hil.session import EXIT_ABORTED
from railc_hil.store import Store
from railc_hil.telemetry import start_telemetry

log = logging.getLogger("railc_hil.daemon")


def run_daemon(config: Config, config_text: str) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr,
                        force=True)
    notifier = Notifier.from_env()
    reference = make_reference(config)
    with start_telemetry(config) as telemetry, Store(config.store.path) as store:
        law = make_law(config, reference.n_samples, cache=store, reference=reference)
        axes = create_backend(config)  # a backend that cannot be made fails before a run is recorded
        run_id = store.create_run(law.name, config.backend.name, reference.n_axes, reference.sample_time,
                                  reference.n_samples, config_text)
        hooks = telemetry.session_hooks(run_id, law, reference.sample_time)

        def on_pass(summary: IterationSummary, signals: PassSignals | None) -> None:
            notifier.status(f"run {run_id}: pass {summary.iteration} {summary.status}")
            notifier.keepalive()
            hooks.on_pass(summary, signals)

        def on_status(state: str, iteration: int, reason: str | None) -> None:
            # READY only once the drives are open and enabled (the first status comes after
            # enable): the watchdog starts with READY, and opening CAN drives can take seconds
            if not notifier.is_ready:
                notifier.ready(f"run {run_id} started")
            if hooks.on_status is not None:
                hooks.on_status(state, iteration, reason)

        session = make_session(config, reference, law, store, run_id, on_pass, notifier.keepalive, hooks.on_sample,
                               on_status, axes=axes)
        session.stop_on_signals()
        log.info("run %d: law %s on backend %s, Ts %g s, %s passes", run_id, law.name, config.backend.name,
                 reference.sample_time, config.service.passes or "unlimited")
        try:
            with store.recording_failure(run_id):
                session.run(config.service.passes or None, config.service.period)
        finally:
            notifier.stopping()
        status, reason = session.outcome()
        store.set_run_status(run_id, status, reason)
    log.info("run %d %s%s", run_id, status, f": {reason}" if reason else "")
    return EXIT_ABORTED if status == "aborted" else 0
