"""The iteration lifecycle: prepare, reset, run one pass, learn, persist, report.

Learning happens only from a completed pass, and the summary of pass i together with the
profile and gains learned from it is committed in one transaction before pass i+1 starts, so
a crash never leaves a profile without the pass that made it.
"""

from __future__ import annotations

from collections.abc import Callable

from railc_hil.axes import AxisGroup
from railc_hil.control.laws import LearningLaw
from railc_hil.loop import Clock, PassSignals, run_pass
from railc_hil.metrics import IterationSummary, summarize
from railc_hil.safety import ActuatorLimits
from railc_hil.store import Store, StoredProfile
from railc_hil.trajectory import Reference


class ResetError(RuntimeError):
    pass


class Session:
    def __init__(
        self,
        axes: AxisGroup,
        law: LearningLaw,
        reference: Reference,
        limits: ActuatorLimits,
        clock: Clock,
        store: Store | None = None,
        run_id: int | None = None,
        on_pass: Callable[[IterationSummary, PassSignals], None] | None = None,
    ) -> None:
        if axes.n_axes != reference.n_axes:
            raise ValueError(f"backend has {axes.n_axes} axes, the reference {reference.n_axes}")
        self.axes, self.law, self.reference, self.limits, self.clock = axes, law, reference, limits, clock
        self.store, self.run_id = store, run_id
        self.on_pass = on_pass or (lambda summary, signals: None)

    def run(self, iterations: int) -> list[IterationSummary]:
        """Run passes until the law has done ``iterations`` of them (a resumed law counts its
        earlier ones), with the axes enabled only while passes run."""
        summaries = []
        self.axes.open()
        try:
            self.axes.enable()
            while self.law.iteration < iterations:
                summaries.append(self.run_one())
        finally:
            self.axes.close()
        return summaries

    def _reset(self) -> None:
        """Assumption 2: every pass starts at (q_d(0), qdot_d(0))."""
        q0, v0 = self.reference.q_rows[0], self.reference.qdot_rows[0]
        if not self.axes.ideal_reset(tuple(q0), tuple(v0)):
            raise ResetError("this backend offers no ideal reset and reset moves are not configured")

    def run_one(self) -> IterationSummary:
        law = self.law
        i, kp, kd = law.iteration, law.kp, law.kd
        self.axes.prepare_pass(i)
        self._reset()
        signals = run_pass(self.axes, law, self.reference, self.limits, self.clock)
        summary = summarize(signals, i, law.name, kp, kd)
        law.end_pass(signals.record())
        if self.store is not None and self.run_id is not None:
            learned = StoredProfile(self.run_id, i, law.kp, law.kd, self.reference.sample_time, law.feedforward)
            self.store.commit_iteration(self.run_id, summary, learned)
        self.on_pass(summary, signals)
        return summary
