"""A signed velocity per axis turned into the card's continuous-move calls.

The card's continuous move runs in one direction (``d2610_t_vmove(axis, dir)``) at a pulse
rate that ``d2610_change_speed`` may change on the fly, but only in magnitude (>= 0) and only
within the range enabled by ``d2610_variety_speed_range``. So per command:

- |rate| below the card's lowest useful rate: stop the axis (``d2610_imd_stop``); the
  position-mode servo then holds the last pulse position.
- same direction as the running move: ``d2610_change_speed`` (skipped if unchanged);
- otherwise (starting, or the sign changed): stop if moving, load a profile whose start and
  top speed are both |rate| (``d2610_set_profile``, so the move starts at that rate with no
  ramp), and start the move in the new direction (``d2610_t_vmove``).

Rates above the pulse-rate limit are clamped and counted.
"""

from __future__ import annotations

import math

from drivers.dmc2610.api import Dmc2610Library


class PulseAxis:
    def __init__(self, lib: Dmc2610Library, axis: int, max_rate: float, min_rate: float, ramp_time: float) -> None:
        self.lib, self.axis = lib, axis
        self.max_rate, self.min_rate, self.ramp_time = max_rate, min_rate, ramp_time
        self.direction = 0  # +1 / -1 while a move runs, 0 when stopped
        self.rate = 0.0  # pulses/s of the running move
        self.clamped = 0  # commands clamped to max_rate since open

    def enable(self) -> None:
        """Allow on-the-fly speed changes up to the limit."""
        self.lib.d2610_variety_speed_range(self.axis, 1, self.max_rate)

    def command(self, rate: float) -> None:
        """Run at ``rate`` pulses/s (signed)."""
        if not math.isfinite(rate):
            self.stop_now()
            raise ValueError(f"dmc2610: non-finite pulse rate {rate} for card axis {self.axis}; axis stopped")
        speed = abs(rate)
        if speed > self.max_rate:
            speed = self.max_rate
            self.clamped += 1
        if speed < self.min_rate:
            self.stop_now()
            return
        direction = 1 if rate > 0 else -1
        if direction == self.direction:
            if speed != self.rate:
                self.lib.d2610_change_speed(self.axis, speed)
                self.rate = speed
            return
        self.stop_now()
        self.lib.d2610_set_profile(self.axis, speed, speed, self.ramp_time, self.ramp_time)
        self.lib.d2610_t_vmove(self.axis, 1 if direction > 0 else 0)
        self.direction, self.rate = direction, speed

    def stop_now(self) -> None:
        if self.direction:
            self.lib.d2610_imd_stop(self.axis)
        self.stopped()

    def stopped(self) -> None:
        """The card has stopped this axis (a stop issued elsewhere)."""
        self.direction, self.rate = 0, 0.0
