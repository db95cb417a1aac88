"""Joint friction of eq. (29): viscous plus Coulomb, f_j = b_j qdot_j + c_j sgn(qdot_j)."""

from __future__ import annotations

from dataclasses import dataclass

from railc_hil.model.manipulator import Vector


def _sgn(x: float) -> float:
    """sgn with sgn(0) = 0: a joint at rest feels no Coulomb force (no stiction model).

    This is the exact sign function, as the paper writes it; no smoothing band is added, so the
    plant keeps the discontinuity that makes friction hard to learn near velocity reversals.
    """
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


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

    def force(self, qdot: Vector) -> Vector:
        return tuple(b * v + c * _sgn(v) for b, c, v in zip(self.viscous, self.coulomb, qdot))

    def subtract(self, u: Vector, qdot: Vector) -> list[float]:
        """u - f(qdot) in one pass: the plant's integrator calls this at every RK4 stage."""
        return [
            x - b * v - (c if v > 0.0 else (-c if v < 0.0 else 0.0))
            for x, b, c, v in zip(u, self.viscous, self.coulomb, qdot)
        ]
