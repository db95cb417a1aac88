"""A SCARA arm (R-R-P-R) with four joints: the third model the product runs, so that nothing but
the robot description fixes the number of joints (and a prismatic joint is not always the last).

Joints 1 and 2 turn links 1 and 2 (lengths l1, l2, masses m1, m2 as uniform rods, so
I_j = m_j l_j^2 / 12 about their centres) about vertical axes; joint 3 moves the quill of mass m3
(with the tool) vertically at the tip of link 2, d3 positive up; joint 4 turns the tool, of
inertia i4 about the vertical, on the quill. With c2 = cos q2 and

    a = I1 + m1 l1^2/4 + (m2 + m3) l1^2,  b = I2 + m2 l2^2/4 + m3 l2^2,  k = (m2 l2/2 + m3 l2) l1

the kinetic energy is 1/2 a w1^2 + 1/2 b w12^2 + k c2 w1 w12 + 1/2 m3 d3'^2 + 1/2 i4 w124^2 in
the absolute rates w1 = q1', w12 = q1' + q2', w124 = q1' + q2' + q4', so

    D = [[a + b + 2 k c2 + i4, b + k c2 + i4, 0, i4],
         [b + k c2 + i4,       b + i4,        0, i4],
         [0,                   0,             m3, 0],
         [i4,                  i4,            0, i4]]
    C = [[-h q2', -h (q1' + q2'), 0, 0], [h q1', 0, 0, 0], 0, 0] with h = k sin q2
    G = [0, 0, m3 g, 0]

C from the Christoffel symbols (Ddot - 2C skew-symmetric, Property 2). D is positive definite:
a b > k^2 by Cauchy-Schwarz, and the rod inertias make it strict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from railc_hil.model.arm_spec import ArmSpec
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Gravity, Length, Mass, Vector, check_parameters


@dataclass(frozen=True)
class ScaraParameters:
    """Masses (kg), lengths (m), the tool's inertia about its axis (kg m^2) and gravity (m/s^2):
    a small assembly SCARA."""

    m1: Mass = 4.0
    m2: Mass = 3.0
    m3: Mass = 1.5  # the quill and the tool: what joint 3 lifts
    l1: Length = 0.35
    l2: Length = 0.30
    i4: Mass = 0.01  # the tool about the joint-4 axis
    g: Gravity = 9.8

    def __post_init__(self) -> None:
        check_parameters(self)


class ScaraArm:
    """Dynamics of the R-R-P-R SCARA (module docstring); configuration-dependent through q2 only."""

    n = 4
    joint_kinds = ("revolute", "revolute", "prismatic", "revolute")
    # D, C and G are sums of a term per mass and the tool's inertia (rods and point masses on known
    # lengths): what identification fits
    identifiable = ("m1", "m2", "m3", "i4")

    def __init__(self, params: ScaraParameters | None = None) -> None:
        self.params = p = params or ScaraParameters()
        self._a = p.m1 * p.l1**2 / 12 + p.m1 * p.l1**2 / 4 + (p.m2 + p.m3) * p.l1**2
        self._b = p.m2 * p.l2**2 / 12 + p.m2 * p.l2**2 / 4 + p.m3 * p.l2**2
        self._k = (p.m2 * p.l2 / 2 + p.m3 * p.l2) * p.l1
        self._g3 = p.m3 * p.g

    def with_parameters(self, **values: float) -> ScaraArm:
        """The same arm with some parameters replaced (a fitted model, identification's probes)."""
        return ScaraArm(replace(self.params, **values))

    def with_masses_scaled(self, scale: Vector) -> ScaraArm:
        """m1, m2, m3 and the tool's inertia i4 multiplied by scale_1..4 (a plant heavier or
        lighter than the model; the rods' inertias follow their masses)."""
        p = self.params
        return ScaraArm(replace(p, m1=p.m1 * scale[0], m2=p.m2 * scale[1], m3=p.m3 * scale[2], i4=p.i4 * scale[3]))

    def inertia(self, q: np.ndarray) -> np.ndarray:
        c2, i4 = math.cos(q[1]), self.params.i4
        d11 = self._a + self._b + 2 * self._k * c2 + i4
        d12 = self._b + self._k * c2 + i4
        return np.array([[d11, d12, 0.0, i4], [d12, self._b + i4, 0.0, i4], [0.0, 0.0, self.params.m3, 0.0],
                         [i4, i4, 0.0, i4]])

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        h = self._k * math.sin(q[1])
        c = np.zeros((4, 4))
        c[0, 0], c[0, 1], c[1, 0] = -h * qdot[1], -h * (qdot[0] + qdot[1]), h * qdot[0]
        return c

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return np.array([0.0, 0.0, self._g3, 0.0])

    def potential_energy(self, q: np.ndarray) -> float:
        return self._g3 * q[2]

    def acceleration(self, q: Vector, qdot: Vector, force: Vector) -> list[float]:
        """D^-1 (force - C qdot - G), solved in the absolute rates (module docstring): there the
        inertia is block diagonal, a 2x2 block for (w1, w12), m3 and i4 alone. Scalar Python:
        the emulator calls this at every RK4 stage (``accelerations`` is the same for batches)."""
        c2, s2 = math.cos(q[1]), math.sin(q[1])
        v1, v2 = qdot[0], qdot[1]
        h = self._k * s2
        r1 = force[0] + h * v2 * v1 + h * (v1 + v2) * v2  # force - C qdot, joint by joint
        r2 = force[1] - h * v1 * v1
        r4 = force[3]
        s1, s12 = r1 - r2, r2 - r4  # the generalised forces of the absolute rates: T^-T r
        kc = self._k * c2
        det = self._a * self._b - kc * kc
        w1 = (self._b * s1 - kc * s12) / det
        w12 = (self._a * s12 - kc * s1) / det
        return [w1, w12 - w1, (force[2] - self._g3) / self.params.m3, r4 / self.params.i4 - w12]

    def accelerations(self, q: np.ndarray, qdot: np.ndarray, force: np.ndarray) -> np.ndarray:
        """``acceleration`` for a batch of states, (B, 4) arrays (railc_hil/model/sampled.py)."""
        p = self.params
        c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
        v1, v2 = qdot[:, 0], qdot[:, 1]
        h = self._k * s2
        r1 = force[:, 0] + h * v2 * v1 + h * (v1 + v2) * v2  # force - C qdot, joint by joint
        r2 = force[:, 1] - h * v1 * v1
        r4 = force[:, 3]
        s1, s12 = r1 - r2, r2 - r4  # the generalised forces of the absolute rates: T^-T r
        kc = self._k * c2
        det = self._a * self._b - kc * kc
        w1 = (self._b * s1 - kc * s12) / det
        w12 = (self._a * s12 - kc * s1) / det
        w124 = r4 / p.i4
        d3 = (force[:, 2] - self._g3) / p.m3
        return np.column_stack([w1, w12 - w1, d3, w124 - w12])


# Entry point ``scara-4joint`` of railc_hil.models
ARM = ArmSpec("scara-4joint", ScaraParameters,
              (("shoulder", "revolute"), ("elbow", "revolute"), ("quill", "prismatic"), ("wrist", "revolute")),
              ViscousCoulombFriction((2.0, 1.5, 8.0, 0.05), (0.3, 0.2, 1.0, 0.02)), ScaraArm)
