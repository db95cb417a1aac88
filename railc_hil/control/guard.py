"""The divergence guard: learning that makes things worse is rolled back, and learns slower.

A learning gain that is too high for the plant (or a plant that changed) makes the error grow
from pass to pass; on a robot that ends at a following-error trip or worse. The guard keeps the
law state that gave the best pass so far (it equals the profile stored for that pass); when the
error has grown for ``grow_passes`` passes in a row, or a pass was aborted by a learning-caused
trip, it reinstalls that state and multiplies the learning gain by ``shrink``. What it did is
returned as a sentence that goes into the pass's summary (store, table, telemetry). It
recovers at most MAX_RECOVERIES aborted passes in a row, and never one that tripped during its
reset (that is not the profile's doing).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from railc_hil.control.laws import LawState, LearningLaw

# Trips a bad profile can cause; drive faults, lost feedback and stop requests are not the
# law's doing and end the run as before.
LEARNING_TRIPS = ("following error", "position limit", "velocity limit", "non-finite command")


@dataclass
class _Best:
    error: float
    iteration: int
    state: LawState


class DivergenceGuard:
    MAX_RECOVERIES = 3  # aborted passes in a row the guard recovers from; then the abort stands

    def __init__(self, grow_passes: int, shrink: float, recover_aborts: bool) -> None:
        if grow_passes < 1 or not 0 < shrink < 1:
            raise ValueError("guard: grow_passes must be >= 1 and 0 < shrink < 1")
        self.grow_passes, self.shrink, self.recover_aborts = grow_passes, shrink, recover_aborts
        self._recoveries = 0
        self._best: _Best | None = None
        self._last: np.ndarray | None = None
        self._scale: np.ndarray | None = None
        self._growing = 0

    def _score(self, rms: np.ndarray) -> float:
        """Worst per-axis RMS relative to the first pass seen: one number across rad and m."""
        if self._scale is None:
            self._scale = np.where(rms > 0, rms, 1.0)
        return float(np.max(rms / self._scale))

    def remember_start(self, law: LearningLaw) -> None:
        """The state a pass starts from; the first one is the fallback before any pass is best."""
        if self._best is None:
            self._best = _Best(float("inf"), law.iteration, _copy(law.state))

    def after_pass(
        self, iteration: int, rms_error: Sequence[float], law: LearningLaw, started_from: LawState
    ) -> str | None:
        """Review a completed pass after the law learned from it; maybe roll back. Growth is
        counted when any axis's RMS error grew, so one axis diverging cannot hide behind others
        converging."""
        self._recoveries = 0
        rms = np.asarray(rms_error, dtype=float)
        score = self._score(rms)
        assert self._best is not None
        if score < self._best.error:
            self._best = _Best(score, iteration, _copy(started_from))
        grew = self._last is not None and bool(np.any(rms > self._last))
        self._growing = self._growing + 1 if grew else 0
        self._last = rms
        if self._growing >= self.grow_passes:
            return self._roll_back(law, f"error grew for {self._growing} passes")
        return None

    def after_abort(self, reason: str, law: LearningLaw) -> str | None:
        """An aborted pass: roll back if the trip is one learning can cause and recovery is on."""
        if not self.recover_aborts or not any(t in reason for t in LEARNING_TRIPS):
            return None
        if self._recoveries >= self.MAX_RECOVERIES:  # rolling back has not helped: a person must look
            return None
        self._recoveries += 1
        # the aborted pass used up its iteration index: the next pass is the one after it
        return self._roll_back(law, f"pass aborted ({reason})", next_iteration=law.iteration + 1)

    def _roll_back(self, law: LearningLaw, why: str, next_iteration: int | None = None) -> str:
        """Reinstall the best state with the learning gain shrunk (it is part of the law's state,
        so a resumed run continues with the gain the guard reached)."""
        assert self._best is not None
        best = self._best
        old = law.learning_gain
        iteration = law.iteration if next_iteration is None else next_iteration
        gain = None if old is None else old * self.shrink
        law.load_state(LawState(iteration, best.state.kp, best.state.kd, best.state.feedforward.copy(), gain))
        self._growing = 0
        self._last = None
        if old is None:
            return f"guard: {why}; rolled back to the profile pass {best.iteration} ran with"
        return (f"guard: {why}; rolled back to the profile pass {best.iteration} ran with, "
                f"{law.gain_name} {old:.3g} -> {law.learning_gain:.3g}")


def _copy(state: LawState) -> LawState:
    return LawState(state.iteration, state.kp, state.kd, state.feedforward.copy(), state.learning_gain)
