"""The ``railc_hil.laws`` entries of the paper's laws and of RAILC's variants
(railc_hil/control/laws.py, railc_hil/control/enhanced.py): each one's settings and how it is
built. Their settings share names where they mean the same (alpha is RAILC's learning gain in
every variant), so the config keeps one ``learning.alpha`` for all of them."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from railc_hil.control.enhanced import EnhancedRailc
from railc_hil.control.law_spec import PER_JOINT, LawContext, LawSpec, NonNegative, Positive, Settings
from railc_hil.control.laws import ArimotoIlc, AslPd, FixedPd, Railc


class NoSettings(Settings):
    """pd and asl-pd: nothing beyond the gains and the schedule."""


class RailcSettings(Settings):
    alpha: Positive = 0.8  # the learning gain of H^{i+1} = H^i + alpha (Kp e + Kd edot)


class ArimotoPSettings(Settings):
    gamma_p: Annotated[list[NonNegative], PER_JOINT] = [0.0, 0.0, 0.0]  # learning gain on e


class ArimotoPdSettings(ArimotoPSettings):
    gamma_d: Annotated[list[NonNegative], PER_JOINT] = [0.0, 0.0, 0.0]  # learning gain on edot


class LeadSettings(RailcSettings):
    lead: Annotated[int, Field(ge=0)] = 5  # samples the update is advanced by


class QFilterSettings(LeadSettings):
    q_cutoff: NonNegative = 60.0  # Hz, -3 dB of the zero-phase Q-filter


class AdaptiveSettings(QFilterSettings):
    alpha_min: Positive = 0.2
    alpha_max: Positive = 1.5
    alpha_grow: Annotated[float, Field(ge=1)] = 1.1
    alpha_shrink: Annotated[float, Field(gt=0, le=1)] = 0.5


def _pd(c: LawContext[NoSettings]) -> FixedPd:
    return FixedPd(c.n_samples, c.kp, c.kd)


def _asl_pd(c: LawContext[NoSettings]) -> AslPd:
    return AslPd(c.n_samples, c.kp, c.kd, c.schedule)


def _railc(c: LawContext[RailcSettings]) -> Railc:
    return Railc(c.n_samples, c.kp, c.kd, c.schedule, c.settings.alpha)


def _arimoto_p(c: LawContext[ArimotoPSettings]) -> ArimotoIlc:
    return ArimotoIlc(c.n_samples, c.kp, c.kd, tuple(c.settings.gamma_p), (0.0,) * c.n_joints, "arimoto-p")


def _arimoto_pd(c: LawContext[ArimotoPdSettings]) -> ArimotoIlc:
    return ArimotoIlc(c.n_samples, c.kp, c.kd, tuple(c.settings.gamma_p), tuple(c.settings.gamma_d), "arimoto-pd")


def _enhanced(name: str, c: LawContext, q_cutoff: float = 0.0,
              adaptive: tuple[float, float, float, float] | None = None) -> EnhancedRailc:
    s = c.settings
    return EnhancedRailc(name, c.n_samples, c.kp, c.kd, c.schedule, s.alpha, c.sample_time, s.lead, q_cutoff, adaptive)


def _railc_lead(c: LawContext[LeadSettings]) -> EnhancedRailc:
    return _enhanced("railc-lead", c)


def _railc_q(c: LawContext[QFilterSettings]) -> EnhancedRailc:
    return _enhanced("railc-q", c, c.settings.q_cutoff)


def _railc_adaptive(c: LawContext[AdaptiveSettings]) -> EnhancedRailc:
    s = c.settings
    return _enhanced("railc-adaptive", c, s.q_cutoff, (s.alpha_min, s.alpha_max, s.alpha_grow, s.alpha_shrink))


PD = LawSpec("pd", NoSettings, _pd, scheduled=False)
ASL_PD = LawSpec("asl-pd", NoSettings, _asl_pd)
RAILC = LawSpec("railc", RailcSettings, _railc)
ARIMOTO_P = LawSpec("arimoto-p", ArimotoPSettings, _arimoto_p, scheduled=False)
ARIMOTO_PD = LawSpec("arimoto-pd", ArimotoPdSettings, _arimoto_pd, scheduled=False)
RAILC_LEAD = LawSpec("railc-lead", LeadSettings, _railc_lead)
RAILC_Q = LawSpec("railc-q", QFilterSettings, _railc_q)
RAILC_ADAPTIVE = LawSpec("railc-adaptive", AdaptiveSettings, _railc_adaptive)
