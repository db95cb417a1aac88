"""The ``railc_hil.laws`` entry ``noilc``: norm-optimal ILC on the controller's model
(railc_hil/control/noilc.py), its settings in the table ``[learning.noilc]``."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from railc_hil.control.law_spec import PER_JOINT, LawContext, LawSpec, NonNegative, Positive, Settings
from railc_hil.control.noilc import CoulombCorrection, NoIlc, NoilcSettings, cached_solve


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


def _noilc(c: LawContext[NoilcSection]) -> NoIlc:
    assert c.model_loop is not None and c.reference is not None  # needs_model: given by the builder
    nc, reference = c.settings, c.reference
    loop = c.model_loop()
    settings = NoilcSettings(tuple(nc.q), tuple(nc.r), nc.z_lambda, nc.mu)
    solution = cached_solve(c.cache, loop, reference.q, reference.qdot, reference.qddot, c.kp, c.kd, settings)
    coulomb = CoulombCorrection(loop.coulomb, reference.qdot, nc.coulomb_width) if nc.coulomb_width > 0 else None
    return NoIlc(c.n_samples, c.kp, c.kd, solution, nc.gamma, reference.sample_time, nc.velocity_cutoff, coulomb)


NOILC = LawSpec("noilc", NoilcSection, _noilc, table="noilc", needs_model=True, scheduled=False)
