"""Leadshine DMC2610 motion card as an axis group in velocity mode (entry point ``dmc2610``).

The card outputs step/direction pulse trains to position-mode drives (DCS303) and counts the
motor encoders; it has no analog output. So the group takes velocities (rad/s, m/s), sends them
as pulse rates, and reads positions from the encoder registers; velocities are filtered encoder
differences (drivers/dmc2610/feedback.py), stamped with the card's own clock, a spare axis's
pulse counter (drivers/dmc2610/timer.py). Only the vendor API is used (drivers/dmc2610/api.py).

Units at the edge, per axis (docs/dmc2610.md):

    counts per joint unit = counts_per_rev * quadrature * gear_ratio / travel_per_rev
    pulses per joint unit = pulses_per_rev * gear_ratio / travel_per_rev

with travel_per_rev = 2 pi for a revolute joint (rad per output revolution) and the lead
(m per output revolution) for a linear one.

Loss of master: the card's API has no reaction of its own (a killed controller leaves it pulsing
at the last rate), so the servo-on line runs through an external watchdog relay fed by a
general-purpose output that the driver toggles every tick; the relay drops servo-on when the
toggling stops for its time, and its monitor contact on an input tells the driver it is closed.

Stops: ``disable()`` is the abort path's last word (axes.py), so it stops every pulse output at
once with ``d2610_emg_stop`` before the servos go off; ``close()`` after a normal run, and the end
of every pass, bring the moving axes down with ``d2610_decel_stop`` over ``stop_time`` and wait
for the card to report them done. Faults: the ALM input (bit 11 of ``d2610_axis_io_status``) is
AxisFault.ALARM while asserted; an encoder glitch is AxisFault.COMMUNICATION, latched; the relay
open while enabled is AxisFault.DRIVE on every axis (the drives have lost servo-on).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.dmc2610.api import ALM_BIT, AXES_PER_CARD, MOVING, CallingConvention, Dmc2610Library
from drivers.dmc2610.feedback import EncoderFeedback
from drivers.dmc2610.motion import PulseAxis
from drivers.dmc2610.timer import CardTimer
from railc_hil.hal.axes import AxisFault, AxisGroup, AxisState, AxisStatus, CommandMode, Phase
from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.registry import BackendError, validated_options

log = logging.getLogger(__name__)

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
IoBit = Annotated[int, Field(ge=1, le=32)]
CARD = 0  # the card number of the general-purpose I/O (one card)
WALL_GUARD = 10.0  # a wait measured on the card's clock also ends after this many times its length of wall time
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
PER_AXIS = ("counts_per_rev", "quadrature", "gear_ratio", "travel_per_rev", "pulses_per_rev", "max_pulse_rate",
            "min_pulse_rate")


class Dmc2610Options(BaseModel):
    """``[backend.options]`` of the dmc2610 backend; lists have one value per axis (q1, q2, d3)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    library: str  # DMC2610.dll on Windows; the emulator's .so elsewhere
    calling_convention: CallingConvention = "cdecl"  # "stdcall" for the vendor's DLL
    axes: list[Annotated[int, Field(ge=0, le=65535)]] = [0, 1, 2]  # card axis of q1, q2, d3
    counts_per_rev: list[Annotated[int, Field(gt=0)]]  # encoder lines per motor revolution
    quadrature: list[Literal[1, 2, 4]] = [4, 4, 4]  # counts per line
    gear_ratio: list[Positive]  # motor revolutions per output revolution
    travel_per_rev: list[Positive]  # joint travel per output revolution: 2 pi rad, or the lead in m
    pulses_per_rev: list[Positive]  # step pulses per motor revolution (the drive's electronic gear)
    max_pulse_rate: list[Positive]  # pulses/s; faster commands are clamped and counted
    min_pulse_rate: list[NonNegative] = [1.0, 1.0, 1.0]  # pulses/s; slower commands stop the axis
    stop_time: Positive = 0.1  # s, deceleration of a normal stop (and Tacc/Tdec of the profiles)
    velocity_bandwidth_hz: Positive = 80.0  # the velocity tracker's poles, exp(-2 pi f dt) per sample (feedback.py)
    glitch_margin: Annotated[float, Field(gt=1, allow_inf_nan=False)] = 2.0  # x max_pulse_rate, in counts
    servo_on_level: Literal[0, 1] = 0  # SEVON output level that enables the drive
    timer_axis: Annotated[int, Field(ge=0, le=65535)] = 5  # a card axis with nothing connected: the card's clock
    timer_rate: Positive = 1e6  # pulses/s of the timer axis (within the card's maximum pulse frequency)
    watchdog_output: IoBit = 1  # general-purpose output feeding the watchdog relay on the servo-on line
    relay_input: IoBit | None = 1  # general-purpose input on the relay's monitor contact (None: not wired)
    relay_pull_in: Positive = 0.1  # s the relay may take to close once fed

    @model_validator(mode="after")
    def _consistent(self) -> Dmc2610Options:
        wrong = []
        for name in PER_AXIS:
            value = getattr(self, name)
            if len(value) != len(self.axes):
                wrong.append(f"{name}: expected {len(self.axes)} values (one per card axis), got {len(value)}")
        if len(set(self.axes)) != len(self.axes):
            wrong.append(f"axes: each joint needs its own card axis, got {self.axes}")
        elif self.timer_axis in self.axes:
            wrong.append(f"timer_axis: card axis {self.timer_axis} drives a joint; the timer needs a free one")
        if not wrong:
            for j, (lo, hi) in enumerate(zip(self.min_pulse_rate, self.max_pulse_rate)):
                if lo >= hi:
                    wrong.append(f"min_pulse_rate: {lo:g} on axis {j + 1} is not below max_pulse_rate {hi:g}")
        if wrong:
            raise ValueError("; ".join(wrong))
        return self

    def counts_per_unit(self) -> list[float]:
        return [c * m * g / t for c, m, g, t in
                zip(self.counts_per_rev, self.quadrature, self.gear_ratio, self.travel_per_rev)]

    def pulses_per_unit(self) -> list[float]:
        return [p * g / t for p, g, t in zip(self.pulses_per_rev, self.gear_ratio, self.travel_per_rev)]


class Dmc2610Axes(AxisGroup):
    """The joints on card axes, in velocity mode."""

    command_mode = CommandMode.VELOCITY

    def __init__(self, lib: Dmc2610Library, options: Dmc2610Options, sample_time: float) -> None:
        super().__init__()
        self.lib, self.options, self.sample_time = lib, options, sample_time
        self.n_axes = len(options.axes)
        self.timer = CardTimer(lib, options.timer_axis, options.timer_rate)
        self._pulses_per_unit = options.pulses_per_unit()
        counts_per_unit = options.counts_per_unit()
        max_count_rate = [options.glitch_margin * r * c / p
                          for r, c, p in zip(options.max_pulse_rate, counts_per_unit, self._pulses_per_unit)]
        self.feedback = EncoderFeedback(counts_per_unit, options.velocity_bandwidth_hz, sample_time / 2, max_count_rate)
        self.pulses = [PulseAxis(lib, a, hi, lo, options.stop_time)
                       for a, hi, lo in zip(options.axes, options.max_pulse_rate, options.min_pulse_rate)]
        self.stale_samples = 0  # reads whose card clock had not moved since the previous tick
        self._stale_reported = 0
        self._t0 = 0.0
        self._now = 0.0  # card time of the latest read
        self._seen = 0.0  # card time of the latest read before the last tick ended
        self._feed_level = 0
        self._open_since: float | None = None  # card time the relay was found open, None while closed
        self._opened_moving = False  # it was found open while the card was pulsing
        self._relay_reported = False
        self._reported_glitch = [False] * self.n_axes
        self._clamped_reported = [0] * self.n_axes
        self._healthy = (AxisFault.NONE,) * self.n_axes
        self._relay_open = (AxisFault.DRIVE,) * self.n_axes
        self._set_status(AxisStatus.READY)

    @property
    def pulse_rate_clamps(self) -> list[int]:
        """Velocity commands clamped to max_pulse_rate since open(), per axis."""
        return [p.clamped for p in self.pulses]

    # -- lifecycle -------------------------------------------------------------------------
    def _open(self) -> None:
        lib, axes = self.lib, self.options.axes
        cards = lib.d2610_board_init()
        if cards == 0:
            raise BackendError(
                f"dmc2610: d2610_board_init found no card ({self.lib.path}): is the DMC2610 seated and its "
                "driver installed? (the library may say why on stderr)"
            )
        self.cards = cards
        present = AXES_PER_CARD * cards
        missing = [a for a in axes if a >= present]
        wrong = [f"backend.options.axes: card axes {missing} do not exist"] if missing else []
        if self.options.timer_axis >= present:
            wrong.append(f"backend.options.timer_axis: card axis {self.options.timer_axis} does not exist")
        if wrong:
            lib.d2610_board_close()
            raise BackendError(f"{'; '.join(wrong)}; {cards} card(s) have axes 0..{present - 1}")
        off = 1 - self.options.servo_on_level
        for a in axes:
            lib.d2610_write_SEVON_PIN(a, off)
        self._feed_level = 0
        lib.d2610_write_outbit(CARD, self.options.watchdog_output, 0)
        for p in self.pulses:
            p.clamped = 0
            p.stopped()
        self._clamped_reported = [0] * self.n_axes
        self._reported_glitch = [False] * self.n_axes
        self._open_since, self._relay_reported = None, False
        self.stale_samples = self._stale_reported = 0
        self.timer.start()
        self._t0 = self._now = self.timer.now()
        self._seen = -1.0  # the first read after open is news
        self.feedback.start([lib.d2610_get_encoder(a) for a in axes], self._now)

    def _enable(self) -> None:
        lib, on, o = self.lib, self.options.servo_on_level, self.options
        self._feed()
        if not self._wait(o.relay_pull_in, self._relay_closed):
            raise BackendError(f"dmc2610: the watchdog relay fed by output {o.watchdog_output} did not close within "
                               f"{o.relay_pull_in:g} s (its contact on input {o.relay_input} reads open): check the "
                               "relay, its supply and its wiring (docs/dmc2610.md)")
        for p in self.pulses:
            p.enable()
            lib.d2610_write_SEVON_PIN(p.axis, on)
        wrong = [a for a in o.axes if lib.d2610_read_SEVON_PIN(a) != on]
        if wrong:
            self._servo_off()
            raise BackendError(f"dmc2610: SEVON of card axes {wrong} does not read back level {on} after writing it")
        self._open_since, self._relay_reported = None, False
        self._set_status(AxisStatus.READY | AxisStatus.ENABLED)

    def disable(self) -> None:
        """The abort path: every pulse output off at once (d2610_emg_stop, which stops the timer
        axis too, so it is restarted), then the base class zeroes the command and ``_disable``
        switches the servos off. Nothing is emergency-stopped when nothing moves (after the
        controlled stop of ``close``)."""
        if self.phase is Phase.ENABLED and any(self.lib.d2610_check_done(a) == MOVING for a in self.options.axes):
            self.lib.d2610_emg_stop()
            self.timer.run()
            for p in self.pulses:
                p.stopped()
        super().disable()

    def close(self) -> None:
        """The normal end: decelerate the moving axes over stop_time and wait until the card
        reports them done (at most twice stop_time plus 0.1 s), then disable and close."""
        try:
            if self.phase is Phase.ENABLED:
                self._decelerate()
        finally:
            super().close()

    def _hold(self) -> None:
        """The pass boundary: the card would keep pulsing at the pass's last rate (qdot_d(t_f),
        2 rad/s in the paper's reference) while the session learns and commits, so decelerate
        to rest; the position-mode servos hold there until the reset move commands again."""
        self._decelerate()
        self._report_clamps()
        self._report_stale()

    def _decelerate(self) -> None:
        lib, stop = self.lib, self.options.stop_time
        moving = [a for a in self.options.axes if lib.d2610_check_done(a) == MOVING]
        for a in moving:
            lib.d2610_decel_stop(a, stop)
        if not self._wait(2 * stop + 0.1, lambda: all(lib.d2610_check_done(a) != MOVING for a in moving)):
            log.warning("dmc2610: card axes %s still moving %.2g s after decel_stop; emergency stop", moving, stop)
            lib.d2610_emg_stop()
            self.timer.run()
        for p in self.pulses:
            p.stopped()

    def _wait(self, seconds: float, done: Callable[[], bool]) -> bool:
        """Wait up to ``seconds`` of card time until ``done()``, feeding the watchdog relay
        meanwhile (a wait must not let it drop out); a card whose clock has stopped ends the
        wait after WALL_GUARD times as long on the host's clock."""
        card_end = self.timer.now() + seconds
        wall_end = time.monotonic() + WALL_GUARD * seconds
        pause = min(self.sample_time, 0.01)
        while not done():
            if self.timer.now() >= card_end or time.monotonic() >= wall_end:
                return False
            time.sleep(pause)
            self._feed()
        return True

    def _relay_closed(self) -> bool:
        bit = self.options.relay_input
        return bit is None or self.lib.d2610_read_inbit(CARD, bit) == 1

    def _feed(self) -> None:
        """One edge on the watchdog relay's feed output."""
        self._feed_level ^= 1
        self.lib.d2610_write_outbit(CARD, self.options.watchdog_output, self._feed_level)

    def _disable(self) -> None:
        self._servo_off()
        self._set_status(AxisStatus.READY)
        self._report_clamps()
        self._report_stale()

    def _servo_off(self) -> None:
        lib, off = self.lib, 1 - self.options.servo_on_level
        for a in self.options.axes:
            lib.d2610_write_SEVON_PIN(a, off)
        still_on = [a for a in self.options.axes if lib.d2610_read_SEVON_PIN(a) != off]
        if still_on:
            log.error("dmc2610: SEVON of card axes %s does not read back 'off' (level %d)", still_on, off)

    def _close(self) -> None:
        self.lib.d2610_imd_stop(self.options.timer_axis)
        self.lib.d2610_board_close()

    # -- cyclic ----------------------------------------------------------------------------
    def _read(self) -> AxisState:
        lib, axes = self.lib, self.options.axes
        raw = [lib.d2610_get_encoder(a) for a in axes]
        alarms = [lib.d2610_axis_io_status(a) & ALM_BIT for a in axes]
        now = self.timer.now()
        fresh = now > self._seen
        if not fresh:
            self.stale_samples += 1
        self._now = now
        q, qdot = self.feedback.update(raw, now)
        glitched = self.feedback.glitched
        if any(alarms) or any(glitched):
            faults = tuple(
                (AxisFault.ALARM if alarm else AxisFault.NONE) | (AxisFault.COMMUNICATION if g else AxisFault.NONE)
                for alarm, g in zip(alarms, glitched)
            )
            self._report_glitches()
        else:
            faults = self._healthy
        if self.phase is Phase.ENABLED and not self._relay_tolerated(now):
            faults = tuple(f | d for f, d in zip(faults, self._relay_open))
            self._report_relay()
        return AxisState(now - self._t0, q, qdot, faults, self._status, fresh)

    def _write(self, command: tuple[float, ...]) -> None:
        for p, u, k in zip(self.pulses, command, self._pulses_per_unit):
            p.command(u * k)

    def _cycle(self) -> None:
        """The tick's end: feed the watchdog relay (the card generates the pulse trains on its
        own clock, so there is nothing else to synchronise)."""
        self._seen = self._now
        self._feed()

    # -- helpers ---------------------------------------------------------------------------
    def _set_status(self, flags: AxisStatus) -> None:
        self._status = (flags,) * self.n_axes

    def _relay_tolerated(self, now: float) -> bool:
        """Whether the relay is closed, or open in a way that is part of the design: a pause at
        rest without ticks (between passes: learning and the store's commit) outlasted the
        relay's time, the drives dropped onto their brakes, and the ticks since feed it again;
        it may take relay_pull_in to close. Open while the card pulses, or for longer, is a fault:
        the drives have lost servo-on in motion."""
        if self._relay_closed():
            self._open_since = None
            return True
        if self._open_since is None:
            self._open_since = now
            self._opened_moving = any(self.lib.d2610_check_done(a) == MOVING for a in self.options.axes)
            if not self._opened_moving:
                log.info("dmc2610: the watchdog relay dropped out during a pause at rest; feeding it again")
        return not self._opened_moving and now - self._open_since <= self.options.relay_pull_in

    def _report_relay(self) -> None:
        if not self._relay_reported:
            self._relay_reported = True
            why = ("in motion (ticks stopped for longer than the relay's time?)" if self._opened_moving else
                   f"and did not close again within {self.options.relay_pull_in:g} s of feeding")
            log.error("dmc2610: the watchdog relay is open while the drives are enabled, %s: servo-on is cut on "
                      "every drive", why)

    def _report_glitches(self) -> None:
        for j, (g, done) in enumerate(zip(self.feedback.glitched, self._reported_glitch)):
            if g and not done:
                self._reported_glitch[j] = True
                log.error("dmc2610: encoder of card axis %d jumped %d counts in one sample, faster than the axis "
                          "can move: noise on the encoder lines; its position is not trusted until reopened",
                          self.options.axes[j], self.feedback.last_jump[j])

    def _report_stale(self) -> None:
        new = self.stale_samples - self._stale_reported
        if new:
            log.warning("dmc2610: %d tick(s) since the last report found the card's clock standing (stale samples; "
                        "%d since open)", new, self.stale_samples)
            self._stale_reported = self.stale_samples

    def _report_clamps(self) -> None:
        new = [c - r for c, r in zip(self.pulse_rate_clamps, self._clamped_reported)]
        if any(new):
            log.warning("dmc2610: velocity commands clamped to max_pulse_rate since the last report, per axis: %s", new)
            self._clamped_reported = self.pulse_rate_clamps


    # -- inspection (railc-hil probe) -----------------------------------------------------------
    def identify(self) -> list[dict]:
        """The cards found, each joint's card axis, its I/O status word (``d2610_axis_io_status``) and encoder."""
        found = super().identify()
        for entry, axis in zip(found, self.options.axes):
            entry.update(cards=self.cards, card_axis=axis, io_status=f"0x{self.lib.d2610_axis_io_status(axis):04X}",
                         encoder=self.lib.d2610_get_encoder(axis), library=str(self.lib.path))
        return found


def create(info: HardwareInfo) -> Dmc2610Axes:
    """Entry point ``dmc2610``: the card described by ``[backend.options]``."""
    options = validated_options(Dmc2610Options, info)
    if len(options.axes) != info.n_joints:
        raise BackendError(f"backend.options.axes: expected {info.n_joints} card axes (one per joint), "
                           f"got {len(options.axes)}")
    _warn_if_limits_exceed_pulse_rate(info, options)
    return Dmc2610Axes(Dmc2610Library(options.library, options.calling_convention), options, info.sample_time)


def _warn_if_limits_exceed_pulse_rate(info: HardwareInfo, options: Dmc2610Options) -> None:
    """limits.command should bind before the pulse-rate clamp, so saturation is counted by the loop."""
    for j, (u, k, r) in enumerate(zip(info.command_limits, options.pulses_per_unit(), options.max_pulse_rate)):
        if u * k > r * (1 + 1e-9):
            log.warning("limits.command[%d] = %g is %.3g pulses/s, above max_pulse_rate %g: the driver clamps first",
                        j, u, u * k, r)

