"""Learning laws beyond the paper: phase lead, a zero-phase Q-filter, an adaptive learning gain.

All three keep RAILC's structure, u^i = Kp e^i + Kd edot^i + H^i, and change the update

    railc           H^{i+1}(k) = H^i(k) + alpha tau_e^i(k)
    railc-lead      H^{i+1}(k) = H^i(k) + alpha tau_e^i(k + l)
    railc-q         H^{i+1}    = Q[ H^i + alpha tau_e^i(. + l) ]
    railc-adaptive  as railc-q, with alpha^{i+1} = clip(alpha^i * (grow if the pass improved
                    else shrink), alpha_min, alpha_max)

Why: the command at sample k first shows in the error at k+1 and, through the inertia, most at
a few samples later; a learning update that uses e(k) to correct u(k) lags by that much, and the
lag makes the high-frequency part of the profile grow from pass to pass instead of shrinking.
Shifting the update by l samples (phase lead, non-causal in time but causal in iterations: it
uses the completed previous pass) removes most of that lag. Q, a zero-phase low-pass (a
Gaussian kernel applied centred, with odd extension at the ends), removes what still cannot
converge (and non-repeating noise, which learning would otherwise integrate). The adaptive gain
learns faster while the error falls and backs off as soon as it rises.
"""

from __future__ import annotations

import math

import numpy as np

from railc_hil.control.laws import PassRecord, Railc
from railc_hil.control.schedule import Gains, GainSchedule


def gaussian_kernel(cutoff_hz: float, sample_time: float) -> np.ndarray:
    """A unit-gain Gaussian whose -3 dB frequency is ``cutoff_hz``: its response is
    exp(-2 pi^2 sigma_t^2 f^2), which is 1/sqrt(2) at fc for sigma_t = sqrt(ln 2) / (2 pi fc);
    a centred, symmetric kernel has zero phase."""
    sigma_samples = math.sqrt(math.log(2)) / (2 * math.pi * cutoff_hz * sample_time)
    radius = max(1, int(math.ceil(4 * sigma_samples)))
    x = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (x / sigma_samples) ** 2)
    return kernel / kernel.sum()


def zero_phase(profile: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Filter each column with ``kernel`` centred on every sample. The ends are extended by odd
    reflection (2 x[0] - x[r..1]), which keeps value and slope at the boundary, so the filter
    does not pull the profile towards zero at t = 0 and t_f."""
    r = len(kernel) // 2
    if profile.shape[0] <= r:
        return profile.copy()
    head = 2 * profile[:1] - profile[r:0:-1]
    tail = 2 * profile[-1:] - profile[-2 : -r - 2 : -1]
    padded = np.vstack([head, profile, tail])
    return np.column_stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(profile.shape[1])])


def advanced(signal: np.ndarray, lead: int) -> np.ndarray:
    """signal(k + lead), the last sample held at the end."""
    if lead == 0:
        return signal
    return np.vstack([signal[lead:], np.repeat(signal[-1:], min(lead, len(signal)), axis=0)])


class EnhancedRailc(Railc):
    """RAILC with phase lead, optional Q-filter and optional adaptive alpha (see the module)."""

    def __init__(
        self,
        name: str,
        n_samples: int,
        kp: Gains,
        kd: Gains,
        schedule: GainSchedule,
        alpha: float,
        sample_time: float,
        lead: int = 0,
        q_cutoff: float = 0.0,
        adaptive: tuple[float, float, float, float] | None = None,
    ) -> None:
        if lead < 0:
            raise ValueError(f"{name}: lead must be >= 0 samples, got {lead}")
        if q_cutoff < 0 or q_cutoff >= 0.5 / sample_time:
            raise ValueError(f"{name}: q_cutoff must be in [0, Nyquist {0.5 / sample_time:g} Hz), got {q_cutoff}")
        self.name = name
        self.lead = lead
        self.kernel = gaussian_kernel(q_cutoff, sample_time) if q_cutoff > 0 else None
        self.adaptive = adaptive  # (alpha_min, alpha_max, grow, shrink)
        self._last_error: float | None = None
        super().__init__(n_samples, kp, kd, schedule, alpha)

    def _next_profile(self, record: PassRecord) -> np.ndarray:
        profile = self.feedforward + self.alpha * advanced(self.feedback(record), self.lead)
        if self.kernel is not None:
            profile = zero_phase(profile, self.kernel)
        if self.adaptive is not None:
            self._adapt(float(np.sum(np.sqrt(np.mean(record.e**2, axis=0)))))
        return profile

    def _adapt(self, error: float) -> None:
        """Grow alpha while the summed RMS error falls, shrink it when it rises."""
        lo, hi, grow, shrink = self.adaptive
        if self._last_error is not None:
            factor = grow if error < self._last_error else shrink
            self.alpha = min(hi, max(lo, self.alpha * factor))
        self._last_error = error
