"""Joint positions and velocities from the card's 32-bit encoder registers.

Unwrapping: a register is a signed 32-bit counter that wraps from 2^31 - 1 to -2^31. The
difference of two reads taken modulo 2^32 as a signed number is the motion between them as
long as that is under 2^31 counts (over half an hour at 10^6 counts/s), so the driver adds
these differences to a Python int, which never wraps.

Velocity: the slope at the newest sample of the parabola through the last three velocity
samples (unwrapped counts at t0, t1, t2, any spacing), through a first-order low-pass filter,

    v += a (v_parabola - v),   a = 1 - exp(-2 pi f_c dt).

Why the estimator's lag matters: the learning law drives Kp e + Kd edot to zero, so a velocity
estimate that lags by tau makes the passes converge to e = -(Kd / Kp) qddot tau, not to e = 0
(with the shipped Kd / Kp = 0.02 and the reference's 4 rad/s^2: 8e-5 tau/ms rad). The two-point
difference (c2 - c1) / dt lags by half a sample; the parabola's slope is exact for constant
acceleration, so only the filter's lag 1 / (2 pi f_c) is left (0.8 ms at 200 Hz). The filter
is the exact discretisation of 1 / (1 + s / (2 pi f_c)) for the actual dt, so it keeps its
cutoff at any loop rate or when a sample comes late. It smooths the quantisation: one count per
sample is a velocity step of 1 / (counts_per_unit Ts), and the parabola's weights 3/2, -2, 1/2
amplify that 1.8 times more than a plain difference. Measured trade-off: docs/dmc2610.md.

A read less than ``min_interval`` after the last velocity sample (a second read in the same
loop tick) refreshes the positions only: one count over microseconds would read as a huge speed.

Glitch check: a change faster than ``max_count_rate`` (counts/s) cannot come from motion
under a position-mode servo fed at most the pulse-rate limit; it is noise on the encoder
lines, and from then on the axis's position is not to be trusted (latched until restart).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

WRAP = 1 << 32
HALF = 1 << 31


class EncoderFeedback:
    def __init__(
        self,
        counts_per_unit: Sequence[float],
        cutoff_hz: float,
        min_interval: float,
        max_count_rate: Sequence[float],
    ) -> None:
        self.scale = tuple(1.0 / c for c in counts_per_unit)
        self.omega = 2 * math.pi * cutoff_hz
        self.min_interval = min_interval
        self.max_count_rate = tuple(max_count_rate)
        n = len(self.scale)
        self.counts = [0] * n  # unwrapped
        self.glitched = [False] * n
        self.last_jump = [0] * n  # the offending change per axis, counts
        self._raw = [0] * n
        self._counts_at_v = [0] * n
        self._counts_before = [0] * n
        self._h_prev = 0.0
        self._t_v = 0.0
        self.velocity = [0.0] * n

    def start(self, raw: Sequence[int], t: float) -> None:
        """Take the registers as they are now, at rest (open(): no motion yet)."""
        n = len(self.scale)
        self._raw = list(raw)
        self.counts = list(raw)
        self._counts_at_v = list(raw)
        self._counts_before = list(raw)
        self._h_prev = 0.0
        self._t_v = t
        self.velocity = [0.0] * n
        self.glitched = [False] * n
        self.last_jump = [0] * n

    def update(self, raw: Sequence[int], t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Positions (counts / counts_per_unit) and filtered velocities after a read at time t."""
        counts = self.counts
        for j, (r, r0) in enumerate(zip(raw, self._raw)):
            counts[j] += (r - r0 + HALF) % WRAP - HALF
        self._raw = list(raw)
        h2 = t - self._t_v
        if h2 >= self.min_interval:
            h1 = self._h_prev
            a = 1.0 - math.exp(-self.omega * h2)
            v = self.velocity
            # derivative at t of the parabola through the last three samples (the first after
            # start uses two): exact for constant acceleration, where a two-point difference
            # would lag by half a sample
            w0 = h2 / (h1 * (h1 + h2)) if h1 else 0.0
            w1 = (h1 + h2) / (h1 * h2) if h1 else 1.0 / h2
            w2 = (h1 + 2 * h2) / (h2 * (h1 + h2)) if h1 else 1.0 / h2
            for j, (c, c1, c0, s, m) in enumerate(
                zip(counts, self._counts_at_v, self._counts_before, self.scale, self.max_count_rate)
            ):
                step = c - c1
                if abs(step) > m * h2 + 1 and not self.glitched[j]:
                    self.glitched[j] = True
                    self.last_jump[j] = step
                v[j] += a * ((w2 * c - w1 * c1 + w0 * c0) * s - v[j])
            self._counts_before = self._counts_at_v
            self._counts_at_v = list(counts)
            self._t_v = t
            self._h_prev = h2
        return tuple(c * s for c, s in zip(counts, self.scale)), tuple(self.velocity)
