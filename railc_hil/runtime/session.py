"""The iteration lifecycle: reset, run one pass, learn, persist, report; and the abort path.

Learning happens only from a completed pass, and the summary of pass i together with the
profile and gains learned from it (and its full-rate signals) is committed in one transaction
before pass i+1 starts, so a crash never leaves a profile without the pass that made it.

Abort (a safety trip, lost feedback, a signal, a failed reset, an AxisError of the backend):
zero command and disable first, then store the pass as aborted with its reason and what it
recorded; nothing is learned from it, and earlier passes are untouched. The run then ends,
unless the divergence guard installs a safer state for a trip learning can cause. Any other
exception is a bug, not a fault of the plant: it takes the same abort path, disabling first,
and is logged with its traceback.

A learning update that fails (LearningFailed: it overflowed or is not finite) is the law's
failure, not the pass's: the pass ran and is stored as completed, the next pass runs the
profile this one ran with (learning gain halved), and the summary says why; a second failure
in a row ends the run as aborted (exit 3), its passes kept.

The pass index, the injected faults and the ideal reset are an emulator's (EmulatorControl:
the backend's own ``axes.emulator``, or the side channel of the emulator behind a driver's
wire); a real drive never sees them. Between passes the axes are told to ``hold()``.
"""

from __future__ import annotations

import gc
import logging
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from typing import Any

from railc_hil.control.guard import DivergenceGuard
from railc_hil.control.laws import LawState, LearningFailed, LearningLaw, PassRecord
from railc_hil.control.trajectory import Reference
from railc_hil.data.metrics import IterationSummary, summarize
from railc_hil.data.signals import PassSignals
from railc_hil.data.states import LoopState, PassStatus, RunStatus
from railc_hil.data.store import Store, StoredProfile
from railc_hil.hal.axes import AxisGroup, BackendUnavailable, CommandMode
from railc_hil.hal.emulator import EmulatorControl
from railc_hil.hal.errors import AxisError
from railc_hil.runtime.loop import Clock, PassInterrupted, SampleHook, run_pass
from railc_hil.runtime.reset import Gravity, ResetSettings, move_to_start
from railc_hil.runtime.safety import ActuatorLimits, PassAborted, Supervisor

log = logging.getLogger(__name__)

EXIT_ABORTED = 3  # process status after a fault-aborted pass; the unit file has RestartPreventExitStatus=3
OnPass = Callable[[IterationSummary, PassSignals | None], None]
OnStatus = Callable[[LoopState, int, str | None], None]  # (state, iteration, reason) on each change
OnLearned = Callable[[PassRecord], str | None]  # the completed pass the law learned from -> a note to log
OnProfile = Callable[[StoredProfile], None]


@dataclass
class Rig:
    """The hardware side of a session: the axes and what guards and paces them."""

    axes: AxisGroup
    limits: ActuatorLimits
    supervisor: Supervisor
    clock: Clock
    reset: ResetSettings
    reset_gravity: Gravity | None = None  # the nominal model's G(q), held during a torque-mode reset move
    emulator: EmulatorControl | None = None  # the side channel of an emulator behind the wire, if any
    max_reset_samples: int | None = None  # a longer reset move is refused before it is built (memory budget)


@dataclass
class SessionHooks:
    """Who hears about the session: each pass's summary and signals, each state change, decimated
    live samples from inside the loop, a keep-alive (systemd's watchdog) called while it runs,
    the completed pass the law just learned from (a model re-fit), and the profile learned from
    each completed pass, the very one the session commits (after its ``on_pass``), so what leaves
    the session is what the store keeps."""

    on_pass: OnPass | None = None
    on_status: OnStatus | None = None
    on_sample: SampleHook | None = None
    keepalive: Callable[[], None] | None = None
    on_learned: OnLearned | None = None  # after the law learned from a completed pass (a model re-fit)
    on_profile: OnProfile | None = None


@dataclass
class Recorder:
    """Where completed and aborted passes are committed: a store and the run they belong to."""

    store: Store
    run_id: int
    signal_retention: int | None = None  # keep full-rate signals of the newest N passes; None: all

    def commit(self, summary: IterationSummary, profile: StoredProfile | None, signals: PassSignals | None) -> None:
        stored = signals.stored() if signals is not None else None
        self.store.commit_iteration(self.run_id, summary, profile, stored, self.signal_retention)


@contextmanager
def gc_paused() -> Iterator[None]:
    """No collector pauses inside a pass: collect before, freeze what survives, disable.

    What was frozen stays frozen until the session ends (Session.run unfreezes), so the
    collection between passes only scans what the last pass left, not the whole heap again:
    14 ms per pass here otherwise. Frozen objects are still freed by reference counting; only
    cyclic garbage waits for the unfreeze."""
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


class Session:
    def __init__(
        self,
        rig: Rig,
        law: LearningLaw,
        reference: Reference,
        hooks: SessionHooks | None = None,
        recorder: Recorder | None = None,
        guard: DivergenceGuard | None = None,
    ) -> None:
        if rig.axes.n_axes != reference.n_axes:
            raise ValueError(f"backend has {rig.axes.n_axes} axes, the reference {reference.n_axes}")
        hooks = hooks or SessionHooks()
        self.rig, self.law, self.reference, self.recorder, self.guard = rig, law, reference, recorder, guard
        self.axes, self.limits, self.supervisor, self.clock = rig.axes, rig.limits, rig.supervisor, rig.clock
        self.reset_gravity = rig.reset_gravity if rig.axes.command_mode is CommandMode.TORQUE else None
        self.on_pass = hooks.on_pass or (lambda summary, signals: None)
        self.on_status = hooks.on_status or (lambda state, iteration, reason: None)
        self.on_sample, self.keepalive = hooks.on_sample, hooks.keepalive
        self.on_learned, self.on_profile = hooks.on_learned, hooks.on_profile
        self.aborted: IterationSummary | None = None
        self.ended: str | None = None  # why the run ends after a completed pass (learning failed again)
        self._resumes = False  # the guard installed a safer state after the last abort: go on
        self._failed_updates = 0  # learning updates in a row that failed
        self._counted: dict[str, int] = {}  # bus counters when the last summary was made
        self.emulator = rig.emulator  # the side channel of an emulator behind the wire; else axes.emulator
        self._handlers_before: dict[int, Any] = {}  # the signal handlers stop_on_signals replaced

    @property
    def control(self) -> EmulatorControl | None:
        """The emulator's controls, or None on real hardware."""
        return self.emulator if self.emulator is not None else self.axes.emulator

    def run(self, iterations: int | None, period: float = 0.0) -> list[IterationSummary]:
        """Passes until the law has done ``iterations`` (None: until stopped; a resumed law counts
        its earlier ones), each starting ``period`` s after the previous one, or until a pass
        aborts. The axes are enabled only while this runs."""
        summaries: list[IterationSummary] = []
        try:
            self.axes.open()
        except Exception as exc:
            self._restore_signals()
            raise BackendUnavailable(str(exc)) from exc
        self._counted = self.axes.bus_counters()
        try:
            if self.supervisor.stop_reason is None:  # a stop during start-up: never power up
                self.axes.enable()
            started = time.monotonic()
            while (iterations is None or self.law.iteration < iterations) and self.supervisor.stop_reason is None:
                summary = self.run_one()
                summaries.append(summary)
                if self.ended is not None:
                    break
                if summary.status != PassStatus.COMPLETED:
                    if not self._resumes:
                        break
                    self.axes.enable()  # the guard installed a safer state: power up again and go on
                self.on_status(LoopState.IDLE, self.law.iteration, None)
                started = self._wait_for_next(started, period)
        finally:
            self.axes.close()
            log.info("axes disabled and closed")
            gc.unfreeze()
            self._restore_signals()
            state, reason = self.outcome()
            self.on_status(LoopState.ABORTED if state is RunStatus.ABORTED else LoopState.STOPPED,
                           self.law.iteration, reason)
        return summaries

    def stop_on_signals(self) -> None:
        """SIGTERM / SIGINT end the pass in flight through the abort path, at the next tick, until
        ``run`` returns: then the handlers of before are back (a second session, or the process's
        own Ctrl-C, are not left answered by this one's supervisor)."""

        def handler(signum: int, frame: object) -> None:
            self.supervisor.request_stop(f"stopped by {signal.Signals(signum).name}")

        self._handlers_before = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}

    def _restore_signals(self) -> None:
        for signum, before in self._handlers_before.items():
            signal.signal(signum, before)
        self._handlers_before = {}

    def outcome(self) -> tuple[RunStatus, str | None]:
        """(status, reason) of the run: completed, interrupted (a stop request) or aborted."""
        stop = self.supervisor.stop_reason
        if self.ended is not None:
            return RunStatus.ABORTED, self.ended
        if self.aborted is None:  # a stop between passes interrupts
            return (RunStatus.COMPLETED, None) if stop is None else (RunStatus.INTERRUPTED, stop)
        return (RunStatus.INTERRUPTED if stop is not None else RunStatus.ABORTED), self.aborted.reason

    def _wait_for_next(self, started: float, period: float) -> float:
        """Sleep until the next scheduled start, waking for stop requests and keep-alives."""
        due = started + period
        while (left := due - time.monotonic()) > 0 and self.supervisor.stop_reason is None:
            if self.keepalive is not None:
                self.keepalive()
            time.sleep(min(left, 0.1))
        return max(due, time.monotonic()) if period > 0 else time.monotonic()

    def run_one(self) -> IterationSummary:
        law = self.law
        i, kp, kd = law.iteration, law.kp, law.kd
        started = law.state  # end_pass installs new arrays, so this stays as it is
        reset_error = None
        control = self.control
        try:
            self.on_status(LoopState.RESETTING, i, None)
            reset_error = self._reset()
            if control is not None:
                control.start_pass(i)
            self.on_status(LoopState.RUNNING, i, None)
            with gc_paused():
                signals = run_pass(
                    self.axes, law, self.reference, self.limits, self.supervisor, self.clock, self.keepalive,
                    self.on_sample,
                )
            self.axes.hold()
            if control is not None:
                control.end_pass()
        except PassInterrupted as exc:  # a trip or an AxisError inside the loop: with what it recorded
            return self._abort(started, exc.reason, exc.signals if reset_error is not None else None,
                               reset_error)
        except (PassAborted, AxisError) as exc:
            return self._abort(started, str(exc), None, reset_error)
        except Exception as exc:  # not a fault of the plant or its wiring: a bug (ours or a driver's)
            return self._abort(started, f"bug: {type(exc).__name__}: {exc} (traceback in the log)", None,
                               reset_error, bug=exc)
        summary = self._summary(signals, i, kp, kd, reset_error)
        note = self._learn(signals, started)
        if note is None and self.guard is not None:
            note = self.guard.after_pass(i, summary.rms_error, law, started)
        if note is not None:
            log.warning("pass %d: %s", i, note)
            summary = replace(summary, guard=note)
        learned = StoredProfile(self.recorder.run_id if self.recorder is not None else 0, i, law.kp, law.kd,
                                self.reference.sample_time, law.feedforward, law.learning_gain)
        if self.recorder is not None:
            self.recorder.commit(summary, learned, signals)
        self.aborted = None  # the run's outcome is its last pass's
        log.info("pass %d %s: max|e| %s", i, summary.status, " ".join(f"{x:.3g}" for x in summary.max_abs_error))
        self.on_pass(summary, signals)
        if self.on_profile is not None:
            self.on_profile(learned)
        return summary

    def _learn(self, signals: PassSignals, started: LawState) -> str | None:
        """The law learns from the completed pass; a failed update keeps the profile the pass
        ran with (learning gain halved) and says so, and a second failure in a row ends the run."""
        record = signals.record()
        try:
            self.law.end_pass(record)
        except LearningFailed as exc:
            self._failed_updates += 1
            gain = started.learning_gain if started.learning_gain is None else 0.5 * started.learning_gain
            self.law.load_state(LawState(started.iteration + 1, started.kp, started.kd, started.feedforward, gain))
            if self._failed_updates >= 2:
                self.ended = f"learning failed in {self._failed_updates} passes in a row ({exc})"
                return f"learning update failed ({exc}); the run ends with this pass"
            what = "" if gain is None else f", {self.law.gain_name} {started.learning_gain:.3g} -> {gain:.3g}"
            return f"learning update failed ({exc}); the next pass runs this pass's profile again{what}"
        self._failed_updates = 0
        if self.on_learned is not None:
            try:
                note = self.on_learned(record)
            except (ValueError, ArithmeticError) as exc:  # a re-fit that failed: the model in use stays
                note = f"model update failed ({type(exc).__name__}: {exc}); the model in use stays"
            if note is not None:
                log.info("pass %d: %s", started.iteration, note)
        return None

    def _reset(self) -> list[float]:
        """Assumption 2 where the backend can honour it (ideal), else a move to q_d(0) at rest."""
        q0, v0 = self.reference.q_rows[0], self.reference.qdot_rows[0]
        mode = self.rig.reset.mode
        control = self.control
        if mode in ("auto", "ideal") and control is not None and control.place(tuple(q0), tuple(v0)):
            self.axes.cycle()  # reports the placed state without a plant step, so tick 0 reads it
            return [0.0] * len(q0)
        if mode == "ideal":
            raise PassAborted("reset.mode = 'ideal' but this backend offers no ideal reset")
        try:
            with gc_paused():
                return move_to_start(self.axes, list(q0), self.rig.reset, self.limits, self.supervisor,
                                     self.clock, self.reference.sample_time, self.reset_gravity, self.keepalive,
                                     self.rig.max_reset_samples)
        except PassInterrupted as exc:
            raise PassAborted(f"during reset: {exc.reason}") from exc

    def _summary(self, signals: PassSignals, i: int, kp, kd, reset_error) -> IterationSummary:
        return replace(summarize(signals, i, self.law.name, kp, kd),
                       timing=asdict(self.clock.stats()), reset_error=reset_error, bus=self._bus_share())

    def _bus_share(self) -> dict[str, int] | None:
        """The bus counters since the previous summary: consecutive passes' shares add up to
        the totals, so nothing between passes (the reset, the keeper's writes) is dropped."""
        now = self.axes.bus_counters()
        share = {k: v - self._counted.get(k, 0) for k, v in now.items()}
        self._counted = now
        return share or None

    def _abort(self, started: LawState, reason: str, signals: PassSignals | None, reset_error,
               bug: Exception | None = None) -> IterationSummary:
        i, kp, kd = started.iteration, started.kp, started.kd
        try:
            self.axes.disable()  # zero command, power off: before anything that could fail or block
        except Exception:
            log.exception("pass %d: disable failed", i)
        if bug is not None:
            log.error("pass %d: %s: a bug, not a fault of the axes", i, type(bug).__name__, exc_info=bug)
        control = self.control
        if control is not None:
            try:
                control.end_pass()
            except AxisError as exc:  # its faults may fire in the next reset; this pass is stored anyway
                log.error("pass %d: telling the emulator the pass ended failed: %s", i, exc)
        self.on_status(LoopState.STOPPED if self.supervisor.stop_reason is not None else LoopState.ABORTED, i, reason)
        level = logging.WARNING if self.supervisor.stop_reason is not None else logging.ERROR
        log.log(level, "pass %d aborted: %s", i, reason)
        if signals is not None and signals.e.shape[0] > 0:
            summary = self._summary(signals, i, kp, kd, reset_error)
        else:
            n = self.reference.n_axes
            # no pass samples; the clock's statistics are the reset move's if the reset failed
            timing = asdict(self.clock.stats()) if reset_error is not None else None
            summary = IterationSummary(i, self.law.name, PassStatus.ABORTED, [None] * n, [None] * n, [None] * n,
                                       [0] * n, list(kp), list(kd), timing=timing, reset_error=reset_error,
                                       bus=self._bus_share())
        summary = replace(summary, status=PassStatus.ABORTED, reason=reason)
        # the guard only answers for passes that ran: a reset that trips is not the profile's doing
        self._resumes = False
        if self.guard is not None and self.supervisor.stop_reason is None and reset_error is not None:
            recovery = self.guard.after_abort(reason, self.law, started)
            if recovery is not None:
                log.warning("pass %d: %s", i, recovery.note)
                summary = replace(summary, guard=recovery.note)
                self._resumes = recovery.goes_on
        if self.recorder is not None:
            self.recorder.commit(summary, None, signals)
        self.aborted = summary
        self.on_pass(summary, signals)
        return summary
