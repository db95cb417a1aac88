"""The ``railc_hil.laws`` entry ``noilc``: norm-optimal ILC on the controller's model
(railc_hil/control/noilc.py), its settings in the table ``[learning.noilc]``."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from railc_hil.control.law_spec import PER_JOINT, LawContext, LawSpec, NonNegative, Positive, Settings
from railc_hil.control.noilc import (
    CoulombCorrection,
    NoIlc,
    NoilcSettings,
    NoilcSolution,
    Problem,
    SampledLoop,
    SolutionCache,
    cached_solve,
)
from railc_hil.control.trajectory import Reference


class NoilcSection(Settings):
    """Norm-optimal ILC on the model's linearised sampled loop (railc_hil/control/noilc.py)."""

    q: Annotated[list[Positive], PER_JOINT] = [1.0, 1.0, 1.0]  # weight on z = e + lambda edot, per axis
    r: Annotated[list[Positive], PER_JOINT] = [1e-10, 1e-10, 1e-10]  # weight on the change of H per pass, per axis
    # learning gain on the optimal change. Below 1 for a model that is wrong: a plant 1/0.7 times
    # as responsive (masses at 0.7) is overcorrected at 1, and where a joint leaves rest, stuck
    # until its torque clears the Coulomb band, that settles into a two-pass cycle (docs/learning.md)
    gamma: Annotated[float, Field(gt=0, le=2)] = 0.8
    z_lambda: NonNegative = 0.03  # s
    mu: NonNegative = 0.0  # s, a further weight mu^2 Q on edot
    velocity_cutoff: NonNegative = 0.0  # Hz, zero-phase low-pass on e before its derivative; 0: none
    coulomb_width: NonNegative = 0.01  # rad/s (m/s), smoothed sign of the Coulomb correction; 0: off
    # rad/s (m/s): a joint the reference holds still that moved slower than this over a sample of
    # the pass counts as held by its friction there (the linearisation gives it no gain); faster,
    # something pushed it (a disturbance) and the update must push back. Above the encoders'
    # noise over one sample (noise std / Ts times a few), else a held joint looks pushed.
    rest_velocity: Annotated[list[Positive], PER_JOINT] = [1e-4, 1e-4, 1e-4]


def linearisation(nc: NoilcSection, loop: SampledLoop, reference: Reference, kp: tuple[float, ...],
                  kd: tuple[float, ...], cache: SolutionCache | None
                  ) -> tuple[Problem, NoilcSolution, CoulombCorrection | None]:
    """noilc's problem and solution along the reference for a model's loop (solved, or from
    ``cache``), and its Coulomb correction: at the start, and again for a model re-fitted between
    passes (railc_hil.app.assemble.noilc_linearisation)."""
    settings = NoilcSettings(tuple(nc.q), tuple(nc.r), nc.z_lambda, nc.mu)
    problem = Problem(loop, reference.q, reference.qdot, reference.qddot, kp, kd, settings)
    solution = cached_solve(cache, problem)
    coulomb = CoulombCorrection(loop.coulomb, reference.qdot, nc.coulomb_width) if nc.coulomb_width > 0 else None
    return problem, solution, coulomb


def _noilc(c: LawContext[NoilcSection]) -> NoIlc:
    assert c.model_loop is not None and c.reference is not None  # needs_model: given by the builder
    nc, reference = c.settings, c.reference
    problem, solution, coulomb = linearisation(nc, c.model_loop(), reference, c.kp, c.kd, c.cache)
    return NoIlc(c.n_samples, c.kp, c.kd, solution, nc.gamma, reference.sample_time, nc.velocity_cutoff, coulomb,
                 problem, c.cache, tuple(nc.rest_velocity))


NOILC = LawSpec("noilc", NoilcSection, _noilc, table="noilc", needs_model=True, scheduled=False)
