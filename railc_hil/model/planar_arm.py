"""A planar two-link arm (R-R) in the vertical plane: the second model the product runs, so that
nothing but the robot description assumes the de-icing arm's three joints.

Point masses m1 at the end of link 1 (length l1) and m2 at the end of link 2 (length l2); q1 from
the horizontal, q2 relative to link 1. With c2 = cos q2, h = m2 l1 l2 sin q2:

    D = [[(m1 + m2) l1^2 + m2 l2^2 + 2 m2 l1 l2 c2,  m2 l2^2 + m2 l1 l2 c2],
         [m2 l2^2 + m2 l1 l2 c2,                      m2 l2^2              ]]
    C = [[-h qdot2, -h (qdot1 + qdot2)], [h qdot1, 0]]
    G = [(m1 + m2) g l1 cos q1 + m2 g l2 cos(q1 + q2),  m2 g l2 cos(q1 + q2)]

C comes from the Christoffel symbols, so Ddot - 2C is skew-symmetric (Property 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from railc_hil.model.arm_spec import ArmSpec
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Gravity, Length, Mass, Vector, check_parameters


@dataclass(frozen=True)
class PlanarArmParameters:
    m1: Mass = 1.0
    m2: Mass = 1.0
    l1: Length = 0.5
    l2: Length = 0.4
    g: Gravity = 9.8

    def __post_init__(self) -> None:
        check_parameters(self)


class PlanarTwoLinkArm:
    n = 2
    joint_kinds: tuple[str, ...] = ("revolute", "revolute")
    identifiable = ("m1", "m2")  # D, C and G are sums of a term per point mass

    def __init__(self, params: PlanarArmParameters | None = None) -> None:
        self.params = p = params or PlanarArmParameters()
        self._a = (p.m1 + p.m2) * p.l1**2 + p.m2 * p.l2**2
        self._b = p.m2 * p.l1 * p.l2
        self._d = p.m2 * p.l2**2
        self._g1 = (p.m1 + p.m2) * p.g * p.l1
        self._g2 = p.m2 * p.g * p.l2

    def with_parameters(self, **values: float) -> PlanarTwoLinkArm:
        """The same arm with some parameters replaced (a fitted model, identification's probes)."""
        return PlanarTwoLinkArm(replace(self.params, **values))

    def with_masses_scaled(self, scale: Vector) -> PlanarTwoLinkArm:
        """The same geometry with m_j multiplied by scale_j (a plant heavier or lighter than the model)."""
        p = self.params
        return PlanarTwoLinkArm(replace(p, m1=p.m1 * scale[0], m2=p.m2 * scale[1]))

    def inertia(self, q: np.ndarray) -> np.ndarray:
        c2 = math.cos(q[1])
        d12 = self._d + self._b * c2
        return np.array([[self._a + 2 * self._b * c2, d12], [d12, self._d]])

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        h = self._b * math.sin(q[1])
        return np.array([[-h * qdot[1], -h * (qdot[0] + qdot[1])], [h * qdot[0], 0.0]])

    def gravity(self, q: np.ndarray) -> np.ndarray:
        c12 = math.cos(q[0] + q[1])
        return np.array([self._g1 * math.cos(q[0]) + self._g2 * c12, self._g2 * c12])

    def potential_energy(self, q: np.ndarray) -> float:
        return self._g1 * math.sin(q[0]) + self._g2 * math.sin(q[0] + q[1])

    def acceleration(self, q: Vector, qdot: Vector, force: Vector) -> list[float]:
        c2, s2 = math.cos(q[1]), math.sin(q[1])
        c12 = math.cos(q[0] + q[1])
        h = self._b * s2
        v1, v2 = qdot[0], qdot[1]
        d11, d12, d22 = self._a + 2 * self._b * c2, self._d + self._b * c2, self._d
        r1 = force[0] + h * v2 * v1 + h * (v1 + v2) * v2 - self._g1 * math.cos(q[0]) - self._g2 * c12
        r2 = force[1] - h * v1 * v1 - self._g2 * c12
        det = d11 * d22 - d12 * d12
        return [(d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det]


# Entry point ``planar-2link`` of railc_hil.models
ARM = ArmSpec("planar-2link", PlanarArmParameters, (("q1", "revolute"), ("q2", "revolute")),
              ViscousCoulombFriction((2.0, 2.0), (0.0, 0.0)), PlanarTwoLinkArm)
