"""The divergence guard: learning that makes things worse is rolled back, and learns slower.

A learning gain that is too high for the plant (or a plant that changed) makes the error grow
from pass to pass; on a robot that ends at a following-error trip or worse. A converged
model-based law, on the other hand, sits at a floor where a joint's error wanders up and down by
tens of percent, and an unlearned disturbance that switches on throws every law back for a few
passes; neither is divergence, and rolling back or slowing the law there only costs accuracy.

So the guard watches each joint's RMS error on its own. A joint's growth begins at the last pass
whose RMS did not exceed the one before (its anchor); a pass of that growth counts when the RMS
is more than ``growth_threshold`` times the anchor's, and the guard acts when some joint has
``grow_passes`` such passes (while it keeps growing). It then reinstalls the law state the anchor
pass ran with (the state the growth began from, which equals the profile stored for that pass;
not the best pass ever, which may predate a disturbance) and multiplies the learning gain by
``shrink``. A pass whose error jumps by more than JUMP times the previous one's, after a pass
that did not, is an outside change (a disturbance switching on), not learning running away: its
count starts again at one, and the next pass shows whether learning takes it down.

A pass aborted by a learning-caused trip is never run again as it was: the guard installs a
state safer than the one that aborted, the oldest growth's anchor or else the last completed
pass's profile (both ran to the end), with the learning gain shrunk; if no completed state is
left to go back to, or that one aborts too, the feedback alone (zero feed-forward); if that
aborts as well, the run ends with the reason. What it did is returned as a sentence that goes
into the pass's summary (store, table, telemetry). A trip during the reset is never recovered
(not the profile's doing).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from railc_hil.control.laws import LawState, LearningLaw

# Trips a bad profile can cause; drive faults, lost feedback and stop requests are not the
# law's doing and end the run as before.
LEARNING_TRIPS = ("following error", "position limit", "velocity limit", "non-finite command")


JUMP = 10.0  # a one-pass rise beyond this factor, after a pass that did not rise so, is an outside change


@dataclass(frozen=True)
class Recovery:
    """What the guard did about an aborted pass: the sentence for its summary, and whether the
    run goes on (a safer state is installed) or ends here."""

    note: str
    goes_on: bool


@dataclass(frozen=True)
class _Anchor:
    """A pass a joint's growth is measured from: its RMS on that joint and the state it ran with."""

    iteration: int
    rms: float
    state: LawState


class DivergenceGuard:
    def __init__(self, grow_passes: int, shrink: float, recover_aborts: bool, growth_threshold: float = 1.5) -> None:
        if grow_passes < 1 or not 0 < shrink < 1 or not growth_threshold >= 1:
            raise ValueError("guard: grow_passes must be >= 1, 0 < shrink < 1 and growth_threshold >= 1")
        self.grow_passes, self.shrink, self.recover_aborts = grow_passes, shrink, recover_aborts
        self.growth_threshold = growth_threshold
        self._completed: tuple[int, LawState] | None = None  # the last completed pass and the state it ran with
        self._jumped: np.ndarray | None = None  # per joint: the last pass jumped beyond JUMP
        self._anchors: list[_Anchor] = []  # one per joint, empty until a pass completed
        self._last: np.ndarray | None = None
        self._growing: np.ndarray | None = None  # per joint: passes of its growth beyond the threshold

    def after_pass(
        self, iteration: int, rms_error: Sequence[float], law: LearningLaw, started_from: LawState
    ) -> str | None:
        """Review a completed pass after the law learned from it; maybe roll back. Each joint is
        judged on its own, so one axis diverging cannot hide behind others converging."""
        self._completed = (iteration, _copy(started_from))
        rms = np.asarray(rms_error, dtype=float)
        last, self._last = self._last, rms
        if last is None or self._growing is None:
            start = _copy(started_from)
            self._anchors = [_Anchor(iteration, float(r), start) for r in rms]
            self._growing = np.zeros(len(rms), dtype=int)
            return None
        grew = rms > last
        state: LawState | None = None
        for j in np.flatnonzero(~grew):  # no growth on j: this pass is where any later growth begins
            state = state or _copy(started_from)
            self._anchors[j] = _Anchor(iteration, float(rms[j]), state)
        anchor_rms = np.array([a.rms for a in self._anchors])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(anchor_rms > 0, rms / anchor_rms, np.where(rms > 0, np.inf, 1.0))
        # a pass counts when the joint grew and is beyond the threshold: a one-pass jump (a
        # disturbance switching on) after a small rise counts once, and then falls back
        counted = grew & (ratio > self.growth_threshold)
        with np.errstate(divide="ignore", invalid="ignore"):
            jumped = rms > JUMP * last
        fresh = jumped & ~(self._jumped if self._jumped is not None else np.zeros_like(jumped))
        self._jumped = jumped
        counts = np.where(fresh, 1, self._growing + 1)  # an outside change starts the count afresh
        self._growing = np.where(counted, counts, np.where(grew, self._growing, 0))
        acting = np.flatnonzero(self._growing >= self.grow_passes)
        if acting.size == 0:
            return None
        j = min(acting, key=lambda k: self._anchors[k].iteration)
        anchor = self._anchors[j]
        why = (f"rms error of axis {j + 1} grew to {ratio[j]:.3g}x pass {anchor.iteration}'s, beyond "
               f"{self.growth_threshold:g}x for {self._growing[j]} passes")
        return self._roll_back(law, why, anchor.iteration, anchor.state)

    def after_abort(self, reason: str, law: LearningLaw, ran: LawState) -> Recovery | None:
        """An aborted pass that ran with ``ran``: if the trip is one learning can cause and
        recovery is on, install a state safer than ``ran`` (never ``ran`` itself) or end the run."""
        if not self.recover_aborts or not any(t in reason for t in LEARNING_TRIPS):
            return None
        why = f"pass aborted ({reason})"
        next_iteration = law.iteration + 1  # the aborted pass used up its iteration index
        for source, state in self._completed_states():
            if not _same(state, ran):
                return Recovery(self._roll_back(law, why, source, state, next_iteration), True)
        if np.any(ran.feedforward != 0):
            alone = LawState(ran.iteration, ran.kp, ran.kd, np.zeros_like(ran.feedforward), ran.learning_gain)
            note = self._roll_back(law, why, None, alone, next_iteration)
            self._completed = None  # nothing completed is left to go back to: next time, the end
            return Recovery(note, True)
        return Recovery(f"guard: {why} with the feedback alone (no feed-forward); nothing safer is left to run, "
                        "so the run ends (a trip of the feedback alone: the gains, the limits or the reference)", False)

    def _completed_states(self) -> list[tuple[int, LawState]]:
        """States that ran to the end, safest first: the oldest growth's anchor, the last pass."""
        states = []
        if self._anchors:
            anchor = min(self._anchors, key=lambda a: a.iteration)
            states.append((anchor.iteration, anchor.state))
        if self._completed is not None:
            states.append(self._completed)
        return states

    def _roll_back(
        self, law: LearningLaw, why: str, source: int | None, state: LawState, next_iteration: int | None = None
    ) -> str:
        """Reinstall ``state`` (what pass ``source`` ran with; None: the feedback alone) with the
        learning gain shrunk (it is part of the law's state, so a resumed run continues with the
        gain the guard reached), and start judging growth afresh from the next pass."""
        old = law.learning_gain
        iteration = law.iteration if next_iteration is None else next_iteration
        gain = None if old is None else old * self.shrink
        law.load_state(LawState(iteration, state.kp, state.kd, state.feedforward.copy(), gain))
        self._anchors, self._last, self._growing, self._jumped = [], None, None, None
        what = "the feedback alone (zero feed-forward)" if source is None else f"the profile pass {source} ran with"
        if old is None:
            return f"guard: {why}; rolled back to {what}"
        return f"guard: {why}; rolled back to {what}, {law.gain_name} {old:.3g} -> {law.learning_gain:.3g}"


def _copy(state: LawState) -> LawState:
    return LawState(state.iteration, state.kp, state.kd, state.feedforward.copy(), state.learning_gain)


def _same(a: LawState, b: LawState) -> bool:
    """Whether two states would run the same pass (profile and gains)."""
    return tuple(a.kp) == tuple(b.kp) and tuple(a.kd) == tuple(b.kd) and np.array_equal(a.feedforward, b.feedforward)
