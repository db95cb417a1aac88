"""The external disturbance f1 of eq. (28), generalised to a sum of terms that switch by pass.

A term is a sinusoid A_j sin(omega_j t + phi_j) or a step (a constant force F_j from a time in
the pass on), each acting from the pass it switches on at until, optionally, the pass it
switches off at. The paper's f1 is one sinusoid, A = 5, omega = 5, phi = 0 on every joint,
from the fifth pass on. t is the time within the pass, which restarts at zero each pass
(Assumption 2), so a term repeats from pass to pass and learning can cancel it; a term that
switches on or changes is what a learning law has to recover from.

The plant subtracts the terms from the actuator input one after the other, in their order
(u - f_1 - f_2 ...), and the compiled plant (sim_backend/native/arm_plant.c) does the same
operations in the same order, so both round alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from railc_hil.model.manipulator import Vector

MAX_TERMS = 8  # terms one disturbance may have: the compiled plant's fixed-size table (ARM_PLANT_MAX_TERMS)


@dataclass(frozen=True)
class Switching:
    """The passes a term acts in: from ``start_iteration`` on, before ``stop_iteration`` (None:
    to the end of the run)."""

    start_iteration: int = 0
    stop_iteration: int | None = None

    def active(self, iteration: int) -> bool:
        return iteration >= self.start_iteration and (self.stop_iteration is None or iteration < self.stop_iteration)

    def passes(self) -> str:
        """The passes it acts in, in words: "passes 5 on", "passes 2 to 3", "pass 2"."""
        first, stop = self.start_iteration, self.stop_iteration
        if stop is None:
            return f"passes {first} on"
        return f"pass {first}" if stop == first + 1 else f"passes {first} to {stop - 1}"


@dataclass(frozen=True)
class Sinusoid(Switching):
    """f_j(t) = amplitude_j sin(omega_j t + phase_j); the defaults are eq. (28) on three joints."""

    amplitude: Vector = (5.0, 5.0, 5.0)
    omega: Vector = (5.0, 5.0, 5.0)
    phase: Vector = (0.0, 0.0, 0.0)

    def subtract(self, u: list[float], t: float) -> None:
        for j, (a, w, p) in enumerate(zip(self.amplitude, self.omega, self.phase)):
            u[j] = u[j] - a * math.sin(w * t + p)

    def describe(self, names: Sequence[str]) -> str:
        parts = [f"{name}: {a:g} sin({w:g} t{_signed(p)})" for name, a, w, p in
                 zip(names, self.amplitude, self.omega, self.phase) if a != 0.0]
        return ", ".join(parts) or "zero"


@dataclass(frozen=True)
class Step(Switching):
    """f_j(t) = amplitude_j for t >= time (s into the pass), zero before it."""

    amplitude: Vector = (0.0, 0.0, 0.0)
    time: float = 0.0

    def subtract(self, u: list[float], t: float) -> None:
        if t >= self.time:
            for j, a in enumerate(self.amplitude):
                u[j] = u[j] - a

    def describe(self, names: Sequence[str]) -> str:
        parts = [f"{name}: {a:g}" for name, a in zip(names, self.amplitude) if a != 0.0]
        return f"step at t = {self.time:g} s, " + (", ".join(parts) or "zero")


Term = Sinusoid | Step


@dataclass(frozen=True)
class Disturbance:
    """f1(t) = the sum of the terms that act in the pass (``in_pass``)."""

    terms: tuple[Term, ...] = (Sinusoid(start_iteration=5),)

    def __post_init__(self) -> None:
        if not 1 <= len(self.terms) <= MAX_TERMS:
            raise ValueError(f"a disturbance has 1 to {MAX_TERMS} terms, got {len(self.terms)}")
        if len({len(term.amplitude) for term in self.terms}) != 1:
            raise ValueError("every term of a disturbance has one amplitude per joint, and as many joints")

    @property
    def n(self) -> int:
        return len(self.terms[0].amplitude)

    def active(self, iteration: int) -> bool:
        return any(term.active(iteration) for term in self.terms)

    def in_pass(self, iteration: int) -> Disturbance | None:
        """The terms acting in pass ``iteration``, or None when none does."""
        acting = tuple(term for term in self.terms if term.active(iteration))
        if len(acting) == len(self.terms):
            return self
        return Disturbance(acting) if acting else None

    def shifted(self, phases: Sequence[float]) -> Disturbance:
        """Every sinusoid's phase advanced by its entry of ``phases`` (one per sinusoid, in order):
        the scenario's random phase per pass, which makes the sinusoids non-repeating."""
        if len(phases) != self.sinusoids:
            raise ValueError(f"shifted: {self.sinusoids} sinusoids, {len(phases)} phases")
        shifts = iter(phases)
        terms = []
        for term in self.terms:
            if isinstance(term, Sinusoid):
                phi = next(shifts)
                term = replace(term, phase=tuple(p + phi for p in term.phase))
            terms.append(term)
        return Disturbance(tuple(terms))

    @property
    def sinusoids(self) -> int:
        return sum(isinstance(term, Sinusoid) for term in self.terms)

    def force(self, t: float) -> Vector:
        """f1(t) of every term (whether it is switched on or not: ``in_pass`` chooses those)."""
        (u,) = self.subtract((0.0,) * self.n, (t,))
        return tuple(-x for x in u)

    def subtract(self, u: Vector, times: Sequence[float]) -> list[list[float]]:
        """u - f1(t) for each t in ``times``: what the actuator input leaves after the disturbance
        acts against it (the integrator asks for its three stage times in one call)."""
        out = []
        for t in times:
            left = list(u)
            for term in self.terms:
                term.subtract(left, t)
            out.append(left)
        return out

    def describe(self, names: Sequence[str]) -> list[str]:
        """One line per term as it acts: the passes it is on in and its force per joint."""
        return [f"{term.passes()}: {term.describe(names)}" for term in self.terms]


def _signed(x: float) -> str:
    return "" if x == 0.0 else (f" + {x:g}" if x > 0 else f" - {-x:g}")
