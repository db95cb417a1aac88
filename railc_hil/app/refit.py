"""`[learning] model = "identified"`: the controller's model re-fitted to the arm between passes.

After each completed pass the pass's measured q and held torque join the fit's equations
(railc_hil/model/identification.py); the masses and friction are fitted again from every pass
so far, and when the fit has moved from the model in use (some identified parameter by more than
MOVE of itself and more than SIGNIFICANT standard errors) the model is replaced by the fit:

- noilc re-linearises: its solution is solved again along the reference for the fitted model
  (through the store's cache) and installed in the law (``NoIlc.use_solution``);
- the inverse-dynamics start uses the fit as soon as there is one: when the first fit comes
  from the run's first pass, which ran on the nominal model's inverse dynamics and nothing
  learned yet, the next pass starts from the fitted model's inverse dynamics instead of the
  nominal one's with a correction (``learning.initial = "inverse-dynamics"``);
- the gains are checked at the fit (its masses within three standard errors): a warning if the
  arm as fitted would make them unstable. `run --resume` of an identified run fits the stored
  passes first, and its start check uses that fit (railc_hil/app/run_sequence.py).

This is the one place the re-fit touches the law: ``ModelRefit.after_pass``, the session's
``on_learned`` hook."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from railc_hil.app.assemble import make_arm, make_friction, make_model_loop, noilc_linearisation
from railc_hil.app.config import Config
from railc_hil.app.gain_check import unstable
from railc_hil.app.identify import fitted_config, stored_passes
from railc_hil.control.laws import LawState, LearningLaw, PassRecord
from railc_hil.control.noilc import NoIlc, SolutionCache
from railc_hil.control.trajectory import Reference
from railc_hil.data.store import Store
from railc_hil.model.identification import (
    Equations,
    Fit,
    IdentificationError,
    MeasuredPass,
    implausible,
    nominal_values,
    solve,
    usable,
)
from railc_hil.runtime.session import OnLearned

log = logging.getLogger(__name__)

MOVE = 0.02  # relative change of a parameter that re-linearises (when also SIGNIFICANT standard errors)
SIGNIFICANT = 3.0


class ModelRefit:
    """The fit so far and the model in use (``config``: the nominal one until a fit moves it)."""

    def __init__(self, config: Config, reference: Reference) -> None:
        self.nominal, self.reference, self.config = config, reference, config
        self.arm, self.friction = make_arm(config), make_friction(config)
        self.equations = Equations.for_arm(self.arm)
        self.in_use = nominal_values(self.arm, self.friction)
        self.fit: Fit | None = None
        self.law: LearningLaw | None = None
        self.cache: SolutionCache | None = None
        self.restart = config.learning.initial == "inverse-dynamics"  # until the law has learned anything

    def seed(self, passes: Sequence[MeasuredPass]) -> None:
        """Passes from before this run (the run it resumes): fitted before the law is made."""
        for measured in passes:
            self.equations.add(self.arm, measured)
        self.restart = False
        if passes and self._refit():
            self._adopt()

    def attach(self, law: LearningLaw, cache: SolutionCache | None) -> None:
        self.law, self.cache = law, cache

    def after_pass(self, record: PassRecord) -> str | None:
        """The session's on_learned hook: fit again with this pass, and move the law's model when
        the fit has moved. Returns what it did, for the log."""
        restart, self.restart = self.restart, False
        if record.q is None:
            return None
        try:
            self.equations.add(self.arm, MeasuredPass(record.q, record.applied, self.reference.sample_time))
        except IdentificationError as exc:
            return f"not used for the model's fit: {exc}"
        if not self._refit():
            return None
        self._adopt()
        note = f"model re-fitted from {self.fit.passes} passes ({self._describe()})"
        if isinstance(self.law, NoIlc):
            self.law.use_solution(*noilc_linearisation(self.config, self.cache, self.reference))
            note += ", noilc re-linearised"
        if restart and self.law is not None:
            r = self.reference
            start = make_model_loop(self.config, r).feedforward(r.q, r.qdot, r.qddot)
            law = self.law
            law.load_state(LawState(law.iteration, law.kp, law.kd, start, law.learning_gain))
            note += ", the next pass from its inverse dynamics"
        for line in unstable(self.config, self.reference):
            log.warning("the arm as fitted: %s", line)
        return note

    def _refit(self) -> bool:
        """Fit all equations so far; whether the fit has moved from the model in use."""
        try:
            fit = solve(self.equations, nominal_values(self.arm, self.friction))
        except IdentificationError as exc:
            log.info("no model fit yet: %s", exc)
            return False
        self.fit = fit
        doubts = implausible(self.arm, fit)
        if doubts:  # a force the model lacks (the disturbance) taken up by the parameters
            log.info("model fit from %d passes not used: %s", fit.passes, "; ".join(doubts))
            return False
        ok = usable(self.arm, fit)
        change = np.abs(fit.values[ok] - self.in_use[ok])
        return bool(np.any((change > MOVE * np.abs(self.in_use[ok])) & (change > SIGNIFICANT * fit.std_errors[ok])))

    def _adopt(self) -> None:
        assert self.fit is not None
        self.config = fitted_config(self.nominal, self.fit)
        self.in_use = np.where(usable(self.arm, self.fit), self.fit.values, self.in_use)

    def _describe(self) -> str:
        assert self.fit is not None
        return ", ".join(f"{name} {value:.4g}" for name, value in zip(self.fit.names, self.fit.values)
                         if np.isfinite(value))


def model_refit(config: Config, reference: Reference, resume: int | None = None) -> ModelRefit | None:
    """The re-fit of an identified run (None for the nominal model), seeded with the completed
    passes whose signals are kept of the run it resumes, if any."""
    if config.learning.model != "identified":
        return None
    refit = ModelRefit(config, reference)
    if resume is not None:
        with Store(config.store.path, read_only=True) as store:
            try:
                found = stored_passes(store, resume, None, reference.sample_time)
            except IdentificationError:  # nothing kept to fit: the run goes on from the nominal model
                found = []
        refit.seed([measured for _, measured in found])
    return refit


def learning_hook(refit: ModelRefit | None, law: LearningLaw, cache: SolutionCache | None) -> OnLearned | None:
    """The session's on_learned hook for ``law`` (None for the nominal model)."""
    if refit is None:
        return None
    refit.attach(law, cache)
    return refit.after_pass
