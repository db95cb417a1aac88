"""Manipulator dynamics: the interface the rest of the code relies on, the de-icing arm, and the
disturbances (friction, external force) that act on it."""

from railc_hil.model.deicing_arm import ArmParameters, DeicingArm
from railc_hil.model.disturbance import Disturbance, Sinusoid, Step
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator

__all__ = [
    "ArmParameters",
    "DeicingArm",
    "Disturbance",
    "Manipulator",
    "Sinusoid",
    "Step",
    "ViscousCoulombFriction",
]
