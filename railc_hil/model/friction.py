"""Joint friction of eq. (29): viscous plus Coulomb, f_j = b_j qdot_j + c_j sgn(qdot_j).

The coefficients only: the controller's model evaluates the law in its sampled step
(railc_hil/model/sampled.py, sgn(0) = 0 there, or a smoothed sign for its linearisation), and the
emulator integrates it as the discontinuous ODE it is, a joint at rest held by up to c_j
(sim_backend/plant.py, docs/model.md).
"""

from __future__ import annotations

from dataclasses import dataclass

from railc_hil.model.manipulator import Vector


@dataclass(frozen=True)
class ViscousCoulombFriction:
    """Per-joint coefficients; the defaults are eq. (29): b = (20, 4, 4), c = (0.8, 2, 2)."""

    viscous: Vector = (20.0, 4.0, 4.0)
    coulomb: Vector = (0.8, 2.0, 2.0)

    def __post_init__(self) -> None:
        if len(self.viscous) != len(self.coulomb):
            raise ValueError("friction: viscous and coulomb need one coefficient per joint each")
        if any(c < 0 for c in (*self.viscous, *self.coulomb)):
            raise ValueError("friction coefficients must be >= 0")
