"""The de-icing robot's three-link arm (R-R-P), a consistent Lagrangian reconstruction of eq. (27).

Geometry (docs/model.md gives the derivation and where it departs from the print): joint 1 turns
about a vertical axis; link 1 (length l1) is horizontal; joint 2 tilts link 2 (length l2) in the
vertical plane through link 1; the prismatic joint d3 slides parallel to the joint-1 axis at the
tip of link 2. Point masses: m1 at l1/2, m2 at the middle of link 2, m3 at the tip. Then

    D11 = m1 l1^2/4 + m2 (l1 + l2 c2/2)^2 + m3 (l1 + l2 c2)^2
    D22 = m2 l2^2/4 + m3 l2^2,  D23 = D32 = m3 l2 c2,  D33 = m3,  D12 = D13 = 0
    G   = [0, (m2/2 + m3) g l2 c2, m3 g]

and C follows from the Christoffel symbols, so Ddot - 2C is skew-symmetric (Property 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from railc_hil.model.arm_spec import ArmSpec
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Gravity, Length, Mass, Vector, check_parameters


@dataclass(frozen=True)
class ArmParameters:
    """Masses (kg), lengths (m) and gravity (m/s^2); the defaults are the paper's section IV."""

    m1: Mass = 3.0
    m2: Mass = 2.0
    m3: Mass = 2.5
    l1: Length = 0.14
    l2: Length = 0.32
    g: Gravity = 9.8

    def __post_init__(self) -> None:
        check_parameters(self)


class DeicingArm:
    """Dynamics of the R-R-P arm; the only configuration dependence is through q2."""

    n = 3
    joint_kinds: tuple[str, ...] = ("revolute", "revolute", "prismatic")
    # D, C and G are sums of a term per mass (point masses on known lengths): what identification fits
    identifiable = ("m1", "m2", "m3")

    def __init__(self, params: ArmParameters | None = None) -> None:
        self.params = p = params or ArmParameters()
        self._d22 = p.m2 * p.l2**2 / 4 + p.m3 * p.l2**2
        self._g2 = (p.m2 / 2 + p.m3) * p.g * p.l2
        self._g3 = p.m3 * p.g
        # constants of the scalar fast path, so ``acceleration`` does no attribute chasing
        self._fast = (p.m1 * p.l1**2 / 4, p.m2, p.m3, p.l1, p.l2, p.m3 * p.l2)

    def with_parameters(self, **values: float) -> DeicingArm:
        """The same arm with some parameters replaced (a fitted model, identification's probes)."""
        return DeicingArm(replace(self.params, **values))

    def with_masses_scaled(self, scale: Vector) -> DeicingArm:
        """The same geometry with m_j multiplied by scale_j (a plant heavier or lighter than the model)."""
        p = self.params
        return DeicingArm(replace(p, m1=p.m1 * scale[0], m2=p.m2 * scale[1], m3=p.m3 * scale[2]))

    def integration_constants(self) -> tuple[float, ...]:
        """(m1 l1^2/4, m2, m3, l1, l2, m3 l2, D22, (m2/2 + m3) g l2, m3 g): the very floats
        ``acceleration`` computes with, for a compiled integrator that must round as it does
        (sim_backend/native/arm_plant.c)."""
        return (*self._fast, self._d22, self._g2, self._g3)

    def _d11_and_slope(self, c2: float, s2: float) -> tuple[float, float]:
        """D11 and dD11/dq2, the two quantities every Coriolis term is built from."""
        p = self.params
        r2 = p.l1 + p.l2 * c2 / 2  # radius of m2 about the joint-1 axis
        r3 = p.l1 + p.l2 * c2  # radius of m3
        d11 = p.m1 * p.l1**2 / 4 + p.m2 * r2**2 + p.m3 * r3**2
        d11_q2 = -p.l2 * s2 * (p.m2 * r2 + 2 * p.m3 * r3)
        return d11, d11_q2

    def inertia(self, q: np.ndarray) -> np.ndarray:
        p = self.params
        c2 = math.cos(q[1])
        d11, _ = self._d11_and_slope(c2, math.sin(q[1]))
        d23 = p.m3 * p.l2 * c2
        return np.array([[d11, 0.0, 0.0], [0.0, self._d22, d23], [0.0, d23, p.m3]])

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        p = self.params
        s2 = math.sin(q[1])
        _, d11_q2 = self._d11_and_slope(math.cos(q[1]), s2)
        v1, v2 = qdot[0], qdot[1]
        half = d11_q2 / 2
        return np.array(
            [
                [half * v2, half * v1, 0.0],
                [-half * v1, 0.0, 0.0],
                [0.0, -p.m3 * p.l2 * s2 * v2, 0.0],
            ]
        )

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return np.array([0.0, self._g2 * math.cos(q[1]), self._g3])

    def potential_energy(self, q: np.ndarray) -> float:
        return self._g2 * math.sin(q[1]) + self._g3 * q[2]

    def acceleration(self, q: Vector, qdot: Vector, force: Vector) -> list[float]:
        # D11 and its slope are inlined from _d11_and_slope: this runs four times per RK4 step,
        # and tests/test_model.py checks it against the matrix form.
        d11_m1, m2, m3, l1, l2, m3l2 = self._fast
        c2 = math.cos(q[1])
        s2 = math.sin(q[1])
        r2 = l1 + 0.5 * l2 * c2
        r3 = l1 + l2 * c2
        d11 = d11_m1 + m2 * r2 * r2 + m3 * r3 * r3
        d11_q2 = -l2 * s2 * (m2 * r2 + 2.0 * m3 * r3)
        v1 = qdot[0]
        v2 = qdot[1]
        d23 = m3l2 * c2
        # joint 1 is inertially decoupled (D12 = D13 = 0); (q2, d3) is a 2x2 block, solved directly
        b2 = force[1] + 0.5 * d11_q2 * v1 * v1 - self._g2 * c2
        b3 = force[2] + m3l2 * s2 * v2 * v2 - self._g3
        det = self._d22 * m3 - d23 * d23
        return [
            (force[0] - d11_q2 * v1 * v2) / d11,
            (m3 * b2 - d23 * b3) / det,
            (self._d22 * b3 - d23 * b2) / det,
        ]

    def accelerations(self, q: np.ndarray, qdot: np.ndarray, force: np.ndarray) -> np.ndarray:
        """``acceleration`` for a batch of states, (B, 3) arrays: the controller's sampled model
        (railc_hil/model/sampled.py) linearises along a whole pass in one call, where a loop over
        the scalar path would take seconds. Same formulas; tests/test_sampled.py compares them."""
        d11_m1, m2, m3, l1, l2, m3l2 = self._fast
        c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
        r2, r3 = l1 + 0.5 * l2 * c2, l1 + l2 * c2
        d11 = d11_m1 + m2 * r2 * r2 + m3 * r3 * r3
        d11_q2 = -l2 * s2 * (m2 * r2 + 2.0 * m3 * r3)
        v1, v2 = qdot[:, 0], qdot[:, 1]
        d23 = m3l2 * c2
        b2 = force[:, 1] + 0.5 * d11_q2 * v1 * v1 - self._g2 * c2
        b3 = force[:, 2] + m3l2 * s2 * v2 * v2 - self._g3
        det = self._d22 * m3 - d23 * d23
        return np.column_stack([(force[:, 0] - d11_q2 * v1 * v2) / d11, (m3 * b2 - d23 * b3) / det,
                                (self._d22 * b3 - d23 * b2) / det])


# Entry point ``deicing-arm`` of railc_hil.models; friction: eq. (29)
ARM = ArmSpec("deicing-arm", ArmParameters, (("q1", "revolute"), ("q2", "revolute"), ("d3", "prismatic")),
              ViscousCoulombFriction((20.0, 4.0, 4.0), (0.8, 2.0, 2.0)), DeicingArm)
