"""The small manipulator interface: matrices for analysis, a scalar fast path for integration."""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Sequence
from typing import Annotated, Protocol, runtime_checkable

import annotated_types as at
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


# The bounds of an arm's parameters, declared on its parameter dataclass's fields: the arm's own
# check (check_parameters) and the config's [model] section (derived from the dataclass) read them.
Mass = Annotated[float, at.Gt(0)]  # kg (or kg m^2 for an inertia), positive
Length = Annotated[float, at.Gt(0)]  # m, positive
Gravity = Annotated[float, at.Ge(0)]  # m/s^2, 0 for a bench lying flat


@functools.cache
def parameter_bounds(params: type) -> dict[str, tuple[at.Gt | at.Ge, ...]]:
    """Each field of a parameter dataclass with the bounds (annotated_types Gt, Ge) its annotation carries."""
    hints = typing.get_type_hints(params, include_extras=True)
    return {f.name: tuple(m for m in getattr(hints[f.name], "__metadata__", ()) if isinstance(m, at.Gt | at.Ge))
            for f in dataclasses.fields(params)}


def check_parameters(params: object) -> None:
    """Every parameter finite and within the bounds its field declares (masses and lengths
    positive, gravity >= 0): the arms' parameter check, run by each dataclass's __post_init__."""
    for name, bounds in parameter_bounds(type(params)).items():
        value = getattr(params, name)
        within = all(value > b.gt if isinstance(b, at.Gt) else value >= b.ge for b in bounds)
        if not (isinstance(value, int | float) and math.isfinite(value) and within):
            limits = "".join(f" and > {b.gt:g}" if isinstance(b, at.Gt) else f" and >= {b.ge:g}" for b in bounds)
            raise ValueError(f"arm parameter {name} must be finite{limits}, got {value!r}")
