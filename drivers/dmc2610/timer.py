"""The card's own clock: a spare axis's command pulse counter, pulsing at a fixed rate.

The DMC2610 has no time-stamp register, and the host's clock is the wrong one to stamp its
samples with: the encoder counts move on the card's time (its pulse generators and the drives
behind them), and between the host's clock and the registers lie the bus, the scheduler and
whatever else the host does. A continuous move on an axis with nothing connected counts pulses
of the card's oscillator, so ``d2610_get_position`` of that axis divided by its rate is the card's
time, read in the same burst of register reads as the encoders. It also tells a live card from
a stalled one: a counter that has not moved since the last tick is no news (a stale sample).

The counter is a signed 32-bit register like the encoders and is unwrapped the same way: at the
default 1 MHz it wraps every 36 minutes, and the driver reads it every tick.
"""

from __future__ import annotations

from drivers.dmc2610.api import MOVING, Dmc2610Library
from drivers.dmc2610.feedback import HALF, WRAP


class CardTimer:
    def __init__(self, lib: Dmc2610Library, axis: int, rate: float) -> None:
        self.lib, self.axis, self.rate = lib, axis, rate
        self._raw = 0
        self._count = 0  # unwrapped pulses since start()

    def start(self) -> None:
        """Start the timer's move (no ramp: start speed = top speed) and take its count as zero."""
        self.run()
        self._raw = self.lib.d2610_get_position(self.axis)
        self._count = 0

    def run(self) -> None:
        """(Re)start the pulse train, counting on from where it stopped (after d2610_emg_stop,
        which stops every axis of the card, the timer's too)."""
        lib, axis = self.lib, self.axis
        if lib.d2610_check_done(axis) == MOVING:
            lib.d2610_imd_stop(axis)
        lib.d2610_set_profile(axis, self.rate, self.rate, 0.0, 0.0)
        lib.d2610_t_vmove(axis, 1)

    def now(self) -> float:
        """The card's time in seconds since start()."""
        raw = self.lib.d2610_get_position(self.axis)
        self._count += (raw - self._raw + HALF) % WRAP - HALF
        self._raw = raw
        return self._count / self.rate
