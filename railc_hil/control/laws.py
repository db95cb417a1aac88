"""Learning laws: PD feedback plus a per-sample feed-forward profile that each law updates.

Every law here applies, at tick k of pass i,

    u^i(k) = Kp^i e^i(k) + Kd^i edot^i(k) + H^i(k)

and differs only in how it makes H^{i+1} and the gains of the next pass from a completed pass.
So the loop calls ``tick`` per sample (plain float tuples, the hot path) and ``end_pass`` once
per pass (NumPy, vectorised over the whole pass).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from mypy_extensions import mypyc_attr

from railc_hil.control.schedule import Gains, GainSchedule

FIXED = GainSchedule()


@dataclass(frozen=True)
class PassRecord:
    """What a completed pass leaves for learning: (N, n) arrays, SI units.

    ``command`` is the law's output before saturation, ``applied`` what reached the axes;
    ``q`` and ``qdot`` what the axes measured (None where a caller has only the errors), for
    what learns the arm itself rather than only its error (a model re-fitted between passes,
    a linearisation about the pass that ran).
    """

    e: np.ndarray
    edot: np.ndarray
    command: np.ndarray
    applied: np.ndarray
    q: np.ndarray | None = None
    qdot: np.ndarray | None = None


class LearningFailed(ValueError):
    """A learning update that could not be made (it overflowed, its solve failed, it is not
    finite): the law's failure, never bad input. The pass it learned from ran and is kept.
    (A ValueError, so building a law whose first solve fails is a config error as before.)"""


@dataclass(frozen=True)
class LawState:
    """Everything a law needs to continue: the next pass's index, gains and profile, and its
    learning gain (alpha, gamma) as the law or the divergence guard left it; None keeps the
    law's own (a fresh start, or a law without one)."""

    iteration: int
    kp: Gains
    kd: Gains
    feedforward: np.ndarray
    learning_gain: float | None = None


@mypyc_attr(allow_interpreted_subclasses=True)
class LearningLaw(ABC):
    name: str  # its learning.law name: the class's, or the instance's where one class serves several
    gain_name: ClassVar[str | None] = None  # the attribute holding the learning gain, if the law has one

    def __init__(self, n_samples: int, kp: Gains, kd: Gains, schedule: GainSchedule = FIXED) -> None:
        if len(kp) != len(kd):
            raise ValueError("law: kp and kd need one gain per axis each")
        self.schedule = schedule
        self.load_state(LawState(0, tuple(kp), tuple(kd), np.zeros((n_samples, len(kp)))))

    @property
    def learning_gain(self) -> float | None:
        return None if self.gain_name is None else float(getattr(self, self.gain_name))

    @property
    def state(self) -> LawState:
        return LawState(self.iteration, self.kp, self.kd, self.feedforward, self.learning_gain)

    def load_state(self, state: LawState) -> None:
        """Install gains and profile (a fresh start, or a resume from the store)."""
        if state.feedforward.ndim != 2 or state.feedforward.shape[1] != len(state.kp):
            raise ValueError(f"law: profile shape {state.feedforward.shape} does not fit {len(state.kp)} axes")
        self.iteration = state.iteration
        self.kp, self.kd = tuple(map(float, state.kp)), tuple(map(float, state.kd))
        self.feedforward = np.array(state.feedforward, dtype=float)
        self._rows: list[list[float]] = self.feedforward.tolist()
        if state.learning_gain is not None and self.gain_name is not None:
            if not state.learning_gain > 0:
                raise ValueError(f"law: {self.gain_name} must be > 0, got {state.learning_gain}")
            setattr(self, self.gain_name, float(state.learning_gain))

    def tick(self, k: int, e: Sequence[float], edot: Sequence[float]) -> list[float]:
        h = self._rows[k]
        return [p * a + d * b + c for p, d, a, b, c in zip(self.kp, self.kd, e, edot, h)]

    def feedback(self, record: PassRecord) -> np.ndarray:
        """tau_e = Kp e + Kd edot of the pass just run (with that pass's gains)."""
        return np.asarray(self.kp) * record.e + np.asarray(self.kd) * record.edot

    def end_pass(self, record: PassRecord) -> None:
        """Learn from a completed pass; never call this for an aborted one. An update that is
        not finite raises LearningFailed and leaves the law as it was."""
        with np.errstate(over="ignore", invalid="ignore"):
            try:
                profile = self._next_profile(record)
            except LearningFailed:
                raise
            except (ArithmeticError, np.linalg.LinAlgError) as exc:
                raise LearningFailed(f"{self.name}: {exc}") from exc
            except MemoryError as exc:
                raise LearningFailed(f"{self.name}: the update ran out of memory") from exc
        kp, kd = self.schedule.next_gains(self.iteration, self.kp, self.kd)
        if not (np.isfinite(profile).all() and np.isfinite(kp).all() and np.isfinite(kd).all()):
            raise LearningFailed(f"{self.name}: the update is not finite")
        self.load_state(LawState(self.iteration + 1, kp, kd, profile, self.learning_gain))

    @abstractmethod
    def _next_profile(self, record: PassRecord) -> np.ndarray: ...


@mypyc_attr(allow_interpreted_subclasses=True)
class FixedPd(LearningLaw):
    """No learning and no switching: the baseline every learning law must beat."""

    name = "pd"

    def __init__(self, n_samples: int, kp: Gains, kd: Gains) -> None:
        super().__init__(n_samples, kp, kd, FIXED)

    def _next_profile(self, record: PassRecord) -> np.ndarray:
        return self.feedforward


@mypyc_attr(allow_interpreted_subclasses=True)
class AslPd(LearningLaw):
    """ASL-PD (Ouyang, Zhang, Gupta 2006): the previous pass's whole applied torque becomes the
    feed-forward, H^{i+1} = tau^i = tau_e^i + H^i, with switched gains. Without saturation this
    is RAILC with alpha = 1; with saturation it learns what the actuator really gave."""

    name = "asl-pd"

    def _next_profile(self, record: PassRecord) -> np.ndarray:
        return np.array(record.applied, dtype=float)


@mypyc_attr(allow_interpreted_subclasses=True)
class Railc(LearningLaw):
    """RAILC, eqs. (3)-(5): H^{i+1} = H^i + alpha tau_e^i with H^0 = 0 and switched gains."""

    name = "railc"
    gain_name = "alpha"

    def __init__(self, n_samples: int, kp: Gains, kd: Gains, schedule: GainSchedule, alpha: float) -> None:
        if not alpha > 0:
            raise ValueError(f"railc: alpha must be > 0, got {alpha}")
        self.alpha = alpha
        super().__init__(n_samples, kp, kd, schedule)

    def _next_profile(self, record: PassRecord) -> np.ndarray:
        return self.feedforward + self.alpha * self.feedback(record)


@mypyc_attr(allow_interpreted_subclasses=True)
class ArimotoIlc(LearningLaw):
    """Arimoto-type ILC: u^{i+1} = u^i + Gamma_p e^i (+ Gamma_d edot^i for the PD type).

    Unlike RAILC the learning gains are independent of the feedback gains, which stay fixed;
    set kp = kd = 0 for the classical open-loop form."""

    def __init__(self, n_samples: int, kp: Gains, kd: Gains, gamma_p: Gains, gamma_d: Gains,
                 name: str = "arimoto-pd") -> None:
        self.name = name  # arimoto-p is the PD type with gamma_d = 0, stored under its own name
        self.gamma_p, self.gamma_d = np.asarray(gamma_p, float), np.asarray(gamma_d, float)
        super().__init__(n_samples, kp, kd, FIXED)

    def _next_profile(self, record: PassRecord) -> np.ndarray:
        return self.feedforward + self.gamma_p * record.e + self.gamma_d * record.edot
