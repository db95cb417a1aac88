"""Learning laws (PD, ASL-PD, RAILC, Arimoto ILC) and the gain schedules they switch with."""

from railc_hil.control.laws import (
    ArimotoIlc,
    AslPd,
    FixedPd,
    LawState,
    LearningLaw,
    PassRecord,
    Railc,
)
from railc_hil.control.schedule import GainSchedule

__all__ = [
    "AslPd",
    "ArimotoIlc",
    "FixedPd",
    "GainSchedule",
    "LawState",
    "LearningLaw",
    "PassRecord",
    "Railc",
]
