"""The small manipulator interface: matrices for analysis, a scalar fast path for integration."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

Vector = Sequence[float]


@runtime_checkable
class Manipulator(Protocol):
    """Rigid-body dynamics D(q) qddot + C(q, qdot) qdot + G(q) = tau (eq. 1 without tau_a).

    The matrix methods serve analysis and tests (Properties 1 and 2, stability bounds). The
    emulator integrates through ``acceleration``, which works on plain float tuples because at
    one call per RK4 stage it is the hottest function of the simulator and NumPy on 3-vectors
    is about ten times slower than scalar Python.
    """

    n: int
    joint_kinds: tuple[str, ...]  # "revolute" (rad, N·m) or "prismatic" (m, N)

    def inertia(self, q: np.ndarray) -> np.ndarray: ...

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray: ...

    def gravity(self, q: np.ndarray) -> np.ndarray: ...

    def potential_energy(self, q: np.ndarray) -> float: ...

    def acceleration(self, q: Vector, qdot: Vector, force: Vector) -> list[float]:
        """qddot = D(q)^-1 (force - C(q, qdot) qdot - G(q)); force is everything but C and G."""
        ...


def check_parameters(params: object, positive: tuple[str, ...]) -> None:
    """Masses and lengths positive and finite, gravity finite and >= 0: the arms' parameter check."""
    for name in positive:
        value = getattr(params, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"arm parameter {name} must be a positive finite number, got {value!r}")
    g = params.g
    if not (math.isfinite(g) and g >= 0):
        raise ValueError(f"arm parameter g must be finite and >= 0, got {g!r}")
