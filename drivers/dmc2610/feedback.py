"""Joint positions and velocities from the card's 32-bit encoder registers.

Unwrapping: a register is a signed 32-bit counter that wraps from 2^31 - 1 to -2^31. The
difference of two reads taken modulo 2^32 as a signed number is the motion between them as
long as that is under 2^31 counts (over half an hour at 10^6 counts/s), so the driver adds
these differences to a Python int, which never wraps.

Velocity: an alpha-beta-gamma tracker per axis, the steady-state Kalman filter of motion at
constant acceleration, on the unwrapped counts. Each sample it predicts position, velocity and
acceleration over the actual dt and corrects them by the residual r = counts - predicted:

    q += g r,   v += h r / dt,   a += 2 k r / dt^2,
    g = 1 - th^3,  h = 1.5 (1 - th)^2 (1 + th),  k = 0.5 (1 - th)^3,  th = exp(-2 pi f dt)

(the fading-memory gains: the estimation error's three poles all at th, critically damped;
th = 0 is the parabola through the last three samples). Why: the learning law drives
Kp e + Kd edot to zero, so a velocity estimate that lags by tau makes the passes converge to
e = -(Kd / Kp) qddot tau, not to e = 0, and a plain low-pass lags by 1 / (2 pi f). The tracker
follows constant acceleration without lag, so it can filter the quantisation (one count per
sample is a velocity step of 1 / (counts_per_unit Ts)) without that bias. Measured trade-off:
docs/dmc2610.md.

Only the velocity is estimated: the positions reported are the counts as read.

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
        bandwidth_hz: float,
        min_interval: float,
        max_count_rate: Sequence[float],
    ) -> None:
        self.scale = tuple(1.0 / c for c in counts_per_unit)
        self.omega = 2 * math.pi * bandwidth_hz
        self.min_interval = min_interval
        self.max_count_rate = tuple(max_count_rate)
        n = len(self.scale)
        self.counts = [0] * n  # unwrapped
        self.glitched = [False] * n
        self.last_jump = [0] * n  # the offending change per axis, counts
        self._raw = [0] * n
        self._counts_at_v = [0] * n
        self._t_v = 0.0
        self._state = [[0.0, 0.0, 0.0] for _ in range(n)]  # per axis: counts, counts/s, counts/s^2
        self.velocity = [0.0] * n

    def start(self, raw: Sequence[int], t: float) -> None:
        """Take the registers as they are now, at rest (open(): no motion yet)."""
        n = len(self.scale)
        self._raw = list(raw)
        self.counts = list(raw)
        self._counts_at_v = list(raw)
        self._t_v = t
        self._state = [[float(c), 0.0, 0.0] for c in raw]
        self.velocity = [0.0] * n
        self.glitched = [False] * n
        self.last_jump = [0] * n

    def update(self, raw: Sequence[int], t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Positions (counts / counts_per_unit) and tracked velocities after a read at time t."""
        counts = self.counts
        for j, (r, r0) in enumerate(zip(raw, self._raw)):
            counts[j] += (r - r0 + HALF) % WRAP - HALF
        self._raw = list(raw)
        dt = t - self._t_v
        if dt >= self.min_interval:
            th = math.exp(-self.omega * dt)
            g, h, k = 1.0 - th**3, 1.5 * (1.0 - th) ** 2 * (1.0 + th) / dt, (1.0 - th) ** 3 / (dt * dt)
            half_dt2 = 0.5 * dt * dt
            v = self.velocity
            for j, (c, c1, x, s, m) in enumerate(zip(counts, self._counts_at_v, self._state, self.scale,
                                                     self.max_count_rate)):
                step = c - c1
                if abs(step) > m * dt + 1 and not self.glitched[j]:
                    self.glitched[j] = True
                    self.last_jump[j] = step
                r = c - (x[0] + x[1] * dt + x[2] * half_dt2)
                x[0] += x[1] * dt + x[2] * half_dt2 + g * r
                x[1] += x[2] * dt + h * r
                x[2] += k * r
                v[j] = x[1] * s
            self._counts_at_v = list(counts)
            self._t_v = t
        return tuple(c * s for c, s in zip(counts, self.scale)), tuple(self.velocity)
