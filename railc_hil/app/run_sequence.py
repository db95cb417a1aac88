"""The one run sequence of `railc-hil run` and `railc-hil daemon`: reference and law from the
config, a starting state (resume or profile file) checked against them, the backend created
before a run is recorded, the session stored, published and watched for alerts (logged and
published: railc_hil/telemetry/alerts.py), its outcome recorded.

What differs between the two commands (a table and plots, or systemd's notifications) comes in
through a ``RunObserver``; the sequence itself is written once."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from railc_hil.app.assemble import create_backend, emulator_control, make_law, make_reference, make_session
from railc_hil.app.config import Config
from railc_hil.app.gain_check import UnstableGains, unstable
from railc_hil.app.refit import learning_hook, model_refit
from railc_hil.app.run_descriptor import describe_run
from railc_hil.app.start_checks import check_reference, starting_state
from railc_hil.control.laws import LearningLaw
from railc_hil.control.trajectory import Reference
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.profile_file import read_profile
from railc_hil.data.signals import PassSignals
from railc_hil.data.spill import SpillJournal, pass_bytes
from railc_hil.data.states import LoopState, RunStatus
from railc_hil.data.store import RunInfo, Store
from railc_hil.data.store_patience import Patience
from railc_hil.hal.axes import AxisGroup, CommandMode
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.runtime.loop import SampleHook
from railc_hil.runtime.sample_hooks import combine
from railc_hil.runtime.session import OnLearned, Session
from railc_hil.telemetry.alerts import AlertWatch, Joint, log_alert
from railc_hil.telemetry.off import TelemetryOff

if TYPE_CHECKING:
    from railc_hil.telemetry.publisher import Telemetry

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunPlan:
    """How many passes, how far apart, and where the law starts from."""

    passes: int | None  # None: until stopped
    period: float = 0.0  # s from one pass's start to the next's
    resume: int | None = None  # continue this stored run's last completed pass
    profile: Path | None = None  # or start from a profile file
    allow_unstable: bool = False  # run gains the sampled loop cannot take (`run --allow-unstable`): emulators only
    prepare: Callable[[], None] | None = None  # called once the inputs are checked, before anything is stored


@dataclass(frozen=True)
class RunResult:
    run_id: int
    status: RunStatus
    reason: str | None


class RunObserver:
    """What a command adds to the sequence; every method is optional."""

    def started(self, run: RunInfo, law: LearningLaw, resumed: bool) -> None:
        """The run is recorded (``run.descriptor`` says what it is); its session is about to start."""

    def on_pass(self, summary: IterationSummary, signals: PassSignals | None) -> None: ...

    def on_status(self, state: LoopState, iteration: int, reason: str | None) -> None: ...

    def keepalive(self) -> None: ...

    def alerting(self, watch: AlertWatch) -> None:
        """The run's alert watch, for what only the command sees (systemd's watchdog)."""

    def sample_hook(self, sample_time: float) -> SampleHook | None:
        """A hook on the loop's decimated samples (a progress bar), or None."""
        return None

    def finished(self, session: Session) -> None:
        """The axes are closed; called also when the run ended in an exception."""


def execute_run(config: Config, config_text: str, plan: RunPlan, observer: RunObserver) -> RunResult:
    """Everything that can be checked is checked before the store is opened or the backend made
    (a bad reference or profile file stores nothing); a Ctrl-C before the session's own signal
    handling leaves its run 'interrupted' and no drive enabled."""
    reference = make_reference(config)
    check_reference(config, reference)
    from_file = read_profile(plan.profile, (reference.n_samples, reference.n_axes)) if plan.profile else None
    refit = model_refit(config, reference, plan.resume)  # the model as fitted so far, if identified
    model = refit.config if refit is not None else config  # what the start check and the law use
    refuse_unstable(model, reference, plan.allow_unstable)
    axes = create_backend(config)  # a backend that cannot be made fails before a run is recorded
    emulator = emulator_control(config)
    if plan.allow_unstable and axes.emulator is None and emulator is None:
        raise UnstableGains(f"--allow-unstable: backend {config.backend.name!r} drives real axes (no emulator "
                            "behind it); only an emulated plant may run gains its sampled loop cannot take")
    if plan.prepare is not None:
        plan.prepare()
    patience = Patience(config.store.commit_patience).watched(observer.keepalive, None)
    with open_telemetry(config) as telemetry, Store(config.store.path, patience=patience) as store, \
            SpillJournal(store.path) as journal:
        store_ready(store, journal, pass_bytes(reference.n_samples, reference.n_axes,
                                               config.store.signal_retention != 0))
        law = make_law(model, reference.n_samples, cache=store, reference=reference)  # noilc's gains cached
        start = store.last_completed(plan.resume) if plan.resume is not None else from_file
        if start is not None:
            source = f"run {plan.resume}" if plan.resume is not None else str(plan.profile)
            law.load_state(starting_state(model, reference, start, source, plan.passes, plan.allow_unstable))
            if refit is not None:
                refit.restart = False  # the law continues a profile: nothing to start again from
        # the descriptor of the model the law starts from (a fitted one when [learning] model = identified)
        run_id = store.create_run(describe_run(model, reference, law, axes.command_mode), config_text,
                                  resumed_from=plan.resume)
        try:
            session = _start(config, reference, law, store, store.run_info(run_id), telemetry, observer, axes,
                             emulator, start is not None, learning_hook(refit, law, store))
        except KeyboardInterrupt:
            store.set_run_status(run_id, RunStatus.INTERRUPTED, "stopped by SIGINT during start-up, no drive enabled")
            raise
        try:
            with store.recording_failure(run_id):
                session.run(plan.passes, plan.period)
        finally:
            observer.finished(session)
        status, reason = session.outcome()
        store.set_run_status(run_id, status, reason)
    return RunResult(run_id, status, reason)


def store_ready(store: Store, journal: SpillJournal, one_pass: int) -> None:
    """As the store opens, before a run is recorded or the axes are opened: a damaged store is
    refused (StoreDamaged), what an earlier run spilled is committed first (StoreUnwritable while
    the store still cannot take it), and the store's disk must have room for a pass and its spill
    (StoreUnwritable if not)."""
    store.check_not_damaged()
    for line in journal.replay(store):
        log.warning("%s", line)
    journal.make_room(one_pass)


def open_telemetry(config: Config) -> Telemetry | TelemetryOff:
    """Telemetry as configured; Zenoh is imported only when it is on."""
    if not config.telemetry.enabled:
        return TelemetryOff()
    from railc_hil.telemetry.publisher import start_telemetry

    return start_telemetry(config)


def refuse_unstable(config: Config, reference: Reference, allow: bool) -> None:
    """Gains the sampled loop cannot take somewhere in the box of model.mass_uncertainty are
    refused (one line naming them and the bound), or with ``allow`` run with a warning."""
    problems = unstable(config, reference)
    if problems and not allow:
        raise UnstableGains(f"{problems[0]}; refused (`run --allow-unstable` runs them on an emulated plant)")
    for line in problems:
        log.warning("%s; running them anyway (--allow-unstable)", line)


def _start(config: Config, reference: Reference, law: LearningLaw, store: Store, run: RunInfo,
           telemetry: Telemetry | TelemetryOff, observer: RunObserver, axes: AxisGroup,
           emulator: EmulatorControl | None, resumed: bool, on_learned: OnLearned | None) -> Session:
    """The session of a recorded run, wired to the observer, telemetry, the alert watch and the
    bus capture, stopping on signals."""
    run_id = run.id
    published = telemetry.session_hooks(run, law, store.uuid)
    watch = AlertWatch(run_id, alert_joints(config, axes.command_mode), [log_alert, telemetry.alert])
    capture = axes.capture
    if capture is not None:
        capture.name_after(run_id)
    observer.started(run, law, resumed)
    observer.alerting(watch)

    def on_pass(summary: IterationSummary, signals: PassSignals | None) -> None:
        if capture is not None:
            capture.mark(f"pass {summary.iteration} {summary.status}")
        observer.on_pass(summary, signals)
        published.on_pass(summary, signals)
        watch.on_pass(summary, signals)

    def on_status(state: LoopState, iteration: int, reason: str | None) -> None:
        if capture is not None and state is LoopState.RUNNING:
            capture.mark(f"pass {iteration} start")
        observer.on_status(state, iteration, reason)
        if published.on_status is not None:
            published.on_status(state, iteration, reason)
        watch.on_status(state, iteration, reason)

    on_sample = combine(published.on_sample, observer.sample_hook(reference.sample_time))
    session = make_session(config, reference, law, store, run_id, on_pass, observer.keepalive,
                           on_sample, on_status, axes=axes, emulator=emulator, on_learned=on_learned,
                           on_profile=published.on_profile)
    session.stop_on_signals()
    return session


def alert_joints(config: Config, command_mode: CommandMode) -> list[Joint]:
    """The joints as alerts name them: name, error unit, and command limit in its unit."""
    velocity = command_mode is CommandMode.VELOCITY
    return [Joint(j.name, j.position_unit, j.velocity_unit if velocity else j.effort_unit, limit)
            for j, limit in zip(config.joints, config.limits.command, strict=True)]
