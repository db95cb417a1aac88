"""What an emulator simulates: the plant's arm, friction and disturbance, and the scenario that
makes it less ideal than the controller's model ([plant] of the config). The controller never
sees this; a real robot has only the model."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import annotated_types as at

from railc_hil.model.disturbance import Disturbance
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator

NonNegative = Annotated[float, at.Ge(0)]


@dataclass(frozen=True)
class Scenario:
    """Imperfections of the emulated measurement and reset ([plant.scenario], docs/learning.md),
    seeded so a run is repeatable. Validated by pydantic as a config section."""

    __pydantic_config__ = {"extra": "forbid", "allow_inf_nan": False}

    seed: int = 0
    position_noise: NonNegative = 0.0  # std of white noise on measured q (rad / m); qdot is then
    velocity_from_position: bool = False  # ... measured as the difference of noisy q over Ts
    random_disturbance_phase: bool = False  # each sinusoid of f1 phase-shifted by a phi new each pass
    reset_error: tuple[NonNegative, ...] = (0.0, 0.0, 0.0)  # ideal reset lands uniformly within +- this
    mass_scale: tuple[Annotated[float, at.Gt(0)], ...] = (1.0, 1.0, 1.0)  # plant m_j = scale_j * model m_j

    @property
    def is_ideal(self) -> bool:
        """Nothing but the mass scale differs from the paper's perfect measurement and reset."""
        return (self.position_noise == 0 and not self.velocity_from_position and not self.random_disturbance_phase
                and not any(self.reset_error))


@dataclass(frozen=True)
class PlantSpec:
    arm: Manipulator  # the plant's own arm: the model's, masses scaled by the scenario
    friction: ViscousCoulombFriction | None
    disturbance: Disturbance | None
    scenario: Scenario
    substeps: int = 1  # RK4 steps per sample
    integrator: str = "auto"  # the emulator's: "native" (compiled), "python" (the reference) or "auto"
