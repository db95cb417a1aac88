"""The Python side of the emulated DMC2610 (sim_backend/dmc2610/emu.c): build, load, attach the arm.

The C library is the card and its position-mode drives; this module gives it the mechanics: the
arm of railc_hil.model with friction and disturbance (sim_backend.plant.Plant), registered as
the callback the library steps once per drive period. It reads from ``[backend.options]`` only
the wiring facts that a real card's encoders and drives would embody (card axes, encoder lines,
quadrature, gear, travel, pulses per revolution), with its own model: it shares the config
file with the driver, never the driver's code.

Lockstep: the real card has no step function, so a run against the emulator is paced from
here. ``lockstep(session, card)`` gives the session a Clock whose wait() advances the card one
sample, gives the driver the card's time as its time base, and tells the card the pass index
(the disturbance starts at a given iteration). The loop and the driver are unchanged.

    python -m sim_backend.dmc2610.emu [--config configs/dmc2610.toml] [--iterations N]

builds the library (make), runs the configured passes in lockstep and prints the errors.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from railc_hil.app.assemble import make_law, make_plant_spec, make_reference, make_session
from railc_hil.app.config import Config, load_config
from railc_hil.data.metrics import IterationSummary
from railc_hil.runtime.loop import TimingStats
from railc_hil.runtime.session import Session
from sim_backend.plant import Plant

SOURCE_DIR = Path(__file__).resolve().parent
LIBRARY_NAME = "libdmc2610_emu.so"
PLANT_FN = ctypes.CFUNCTYPE(None, ctypes.c_double, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                            ctypes.POINTER(ctypes.c_double))
ALL_AXES = 6

_EMU_SIGNATURES = {
    "emu_reset": (None, ()),
    "emu_attach_plant": (ctypes.c_int, (PLANT_FN, ctypes.c_int, ctypes.POINTER(ctypes.c_int),
                                        ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                                        ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double))),
    "emu_set_servo_period": (ctypes.c_int, (ctypes.c_double,)),
    "emu_set_cards": (None, (ctypes.c_int,)),
    "emu_set_alarm": (None, (ctypes.c_int, ctypes.c_int)),
    "emu_glitch": (None, (ctypes.c_int, ctypes.c_int)),
    "emu_advance": (ctypes.c_int, (ctypes.c_double,)),
    "emu_time": (ctypes.c_double, ()),
    "emu_pulse_rate": (ctypes.c_double, (ctypes.c_int,)),
    "emu_sevon": (ctypes.c_int, (ctypes.c_int,)),
    "emu_calls": (ctypes.c_long, (ctypes.c_char_p,)),
    "emu_last_args": (ctypes.c_int, (ctypes.c_char_p, ctypes.POINTER(ctypes.c_double), ctypes.c_int)),
    "emu_errors": (ctypes.c_int, ()),
    "emu_last_error": (ctypes.c_char_p, ()),
}


class EmulatorError(RuntimeError):
    pass


def build_library(build_dir: Path, timeout: float = 120.0) -> Path:
    """Build the library into ``build_dir`` with the Makefile (gcc), return its path."""
    try:
        done = subprocess.run(["make", "-s", "-C", str(SOURCE_DIR), f"BUILD={Path(build_dir).resolve()}"],
                              capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError as exc:
        raise EmulatorError("building the emulated DMC2610 needs make and gcc (build-essential)") from exc
    if done.returncode != 0:
        raise EmulatorError(f"building the emulated DMC2610 failed:\n{done.stdout}{done.stderr}")
    return Path(build_dir).resolve() / LIBRARY_NAME


class Wiring(BaseModel):
    """What the emulated hardware takes from ``[backend.options]``: the physical facts."""

    model_config = ConfigDict(extra="ignore")
    axes: list[int] = [0, 1, 2]
    counts_per_rev: list[int]
    quadrature: list[Literal[1, 2, 4]] = [4, 4, 4]
    gear_ratio: list[float]
    travel_per_rev: list[float]
    pulses_per_rev: list[float]

    def counts_per_unit(self) -> list[float]:
        return [c * m * g / t for c, m, g, t in
                zip(self.counts_per_rev, self.quadrature, self.gear_ratio, self.travel_per_rev)]

    def pulses_per_unit(self) -> list[float]:
        return [p * g / t for p, g, t in zip(self.pulses_per_rev, self.gear_ratio, self.travel_per_rev)]


@dataclass(frozen=True)
class DriveModel:
    """The DCS303 stand-in: PD on the pulse position with natural frequency ``bandwidth`` and
    damping ``damping`` for each joint's own inertia at q = 0, run every ``period`` s.

    Per-joint gains see the arm's coupled (q2, d3) inertia, whose fast mode is about 3.4 times
    the joint's own: 100 rad/s keeps a 1 ms drive loop stable along the whole reference (150
    does not); docs/dmc2610.md."""

    bandwidth: float = 100.0  # rad/s
    damping: float = 0.7
    period: float = 1e-3  # s


class CardFault(BaseModel):
    """A fault the emulated card raises ``time`` s into pass ``iteration``: the drive's alarm
    (ALM input), or an encoder glitch of ``counts`` counts on card axis ``axis``."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["alarm", "glitch"]
    iteration: int = Field(ge=0)
    time: float = Field(ge=0)
    axis: int = Field(ge=0, lt=ALL_AXES)
    counts: int = 0


class EmulatedCard:
    """One loaded emulator library with the arm attached. The library's state is per process
    (ctypes loads a path once), so constructing an EmulatedCard resets it to power-up."""

    def __init__(self, library: Path, config: Config, drive: DriveModel = DriveModel(),
                 faults: list[CardFault] | None = None) -> None:
        self.lib = ctypes.CDLL(str(library))
        for name, (restype, argtypes) in _EMU_SIGNATURES.items():
            fn = getattr(self.lib, name)
            fn.restype, fn.argtypes = restype, argtypes
        self.lib.emu_reset()
        spec = make_plant_spec(config)
        if not spec.scenario.is_ideal or any(x != 1.0 for x in spec.scenario.mass_scale):
            raise EmulatorError("plant.scenario: not modelled by the emulated DMC2610, whose measurement and reset "
                                "are the card's own (encoder counts, reset moves); leave it at its defaults")
        self.wiring = Wiring.model_validate(config.backend.options)
        arm = spec.arm
        self.plant = Plant(arm, spec.friction, spec.disturbance)
        self.substeps = spec.substeps
        self.duration = config.timing.duration
        self._disturbed = False
        self.faults = list(faults or [])
        self._due: list[CardFault] = []
        self.failure: str | None = None
        n = arm.n
        inertia = np.diag(arm.inertia(np.zeros(n)))
        w, z = drive.bandwidth, drive.damping
        kp = [w * w * m for m in inertia]
        kd = [2 * z * w * m for m in inertia]
        self._callback = PLANT_FN(self._step)  # kept: the library holds only the pointer
        arrays = (ctypes.c_int * n)(*self.wiring.axes), *((ctypes.c_double * n)(*v) for v in (
            self.wiring.counts_per_unit(), self.wiring.pulses_per_unit(), kp, kd))
        if self.lib.emu_set_servo_period(drive.period) != 0 or self.lib.emu_attach_plant(self._callback, n, *arrays):
            raise EmulatorError(f"emulated DMC2610: {self.last_error() or 'bad drive period'}")

    def _step(self, dt: float, tau, q, qdot) -> None:  # tau, q, qdot: ctypes double pointers
        """The plant callback: integrate dt under the drives' torques, hand back q and qdot.

        An exception cannot cross into C, so an integration that blows up (an unstable loop)
        leaves the arm where it was, at rest, and raises every drive's alarm, as a real drive
        trips on overcurrent; ``failure`` says why."""
        p = self.plant
        n = p.model.n
        if dt > 0 and self.failure is not None:
            p.t += dt  # frozen, but pass time goes on
        elif dt > 0:
            before = p.q
            p.disturbance_on = self._disturbed and p.t < self.duration
            try:
                p.step(tau[:n], dt, self.substeps)
                if not all(math.isfinite(x) for x in (*p.q, *p.qdot)):
                    raise OverflowError("non-finite state")
            except (ArithmeticError, ValueError) as exc:
                self.failure = f"plant integration failed at t = {p.t:.4g} s: {exc}"
                p.set_state(before, (0.0,) * n, p.t)
                for a in self.wiring.axes:
                    self.lib.emu_set_alarm(a, 1)
        for j in range(n):
            q[j] = p.q[j]
            qdot[j] = p.qdot[j]

    # -- pacing ------------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        """Card, drives and arm forward by ``seconds``, raising the faults that fall due."""
        end = self.plant.t + seconds
        while self._due and self._due[0].time <= end:
            fault = self._due.pop(0)
            if fault.time > self.plant.t:
                self._advance(fault.time - self.plant.t)
            if fault.kind == "alarm":
                self.lib.emu_set_alarm(fault.axis, 1)
            else:
                self.lib.emu_glitch(fault.axis, fault.counts)
            seconds = end - self.plant.t
        self._advance(seconds)

    def _advance(self, seconds: float) -> None:
        if self.lib.emu_advance(seconds) != 0:
            raise EmulatorError(f"emulated DMC2610: {self.last_error()}")

    # -- EmulatorControl (the session's, set by lockstep) -----------------------------------
    def start_pass(self, iteration: int) -> None:
        """Pass ``iteration`` starts now: pass time restarts at 0 and that pass's faults are
        armed. The disturbance belongs to the task: from its start iteration on it acts over
        each pass, [0, duration) of pass time, and not during the reset moves between passes
        (the torque-mode emulator resets in no time, so there it never acts between passes)."""
        d = self.plant.disturbance
        self._disturbed = d is not None and d.active(iteration)
        self.plant.t = 0.0
        self._due = sorted((f for f in self.faults if f.iteration == iteration), key=lambda f: f.time)

    def end_pass(self) -> None:
        """The pass's faults not yet due never come."""
        self._due = []

    def place(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> bool:
        """No: the card's servos are moved to the start like real ones (velocity mode)."""
        return False

    def time(self) -> float:
        return self.lib.emu_time()

    # -- inspection (tests) ------------------------------------------------------------------
    def pulse_rate(self, axis: int) -> float:
        return self.lib.emu_pulse_rate(axis)

    def servo_level(self, axis: int) -> int:
        """The SEVON output level of a card axis (kept while the card is closed)."""
        return self.lib.emu_sevon(axis)

    def calls(self, function: str) -> int:
        count = self.lib.emu_calls(function.encode())
        if count < 0:
            raise EmulatorError(f"the emulated library has no function {function}")
        return count

    def last_args(self, function: str, n: int) -> list[float]:
        out = (ctypes.c_double * n)()
        if self.lib.emu_last_args(function.encode(), out, n) != 0:
            raise EmulatorError(f"the emulated library has no function {function}")
        return list(out)

    def api_errors(self) -> int:
        return self.lib.emu_errors()

    def last_error(self) -> str:
        return (self.lib.emu_last_error() or b"").decode()

    def set_cards(self, n: int) -> None:
        self.lib.emu_set_cards(n)

    def set_alarm(self, axis: int, on: bool) -> None:
        self.lib.emu_set_alarm(axis, int(on))

    def glitch(self, axis: int, counts: int) -> None:
        self.lib.emu_glitch(axis, counts)


class CardClock:
    """The loop's Clock in lockstep: each wait() advances the emulated card one sample (the
    counterpart of SteppedClock, whose in-process plant steps in cycle())."""

    def __init__(self, card: EmulatedCard, sample_time: float) -> None:
        self.card, self.sample_time, self.ticks = card, sample_time, 0

    def start(self) -> None:
        self.ticks = 0

    def wait(self) -> None:
        self.card.advance(self.sample_time)
        self.ticks += 1

    def stats(self) -> TimingStats:
        return TimingStats(self.ticks, 0.0, 0.0, 0.0, 0.0, 0)


class CardTime:
    """The driver's time base in lockstep: the card's time; sleeping advances the card."""

    def __init__(self, card: EmulatedCard) -> None:
        self.card = card

    def now(self) -> float:
        return self.card.time()

    def sleep(self, seconds: float) -> None:
        self.card.advance(seconds)


def lockstep(session: Session, card: EmulatedCard) -> Session:
    """Pace ``session`` by the emulated card: its clock, its time base, and the card as the
    session's EmulatorControl (the pass index; the driver knows nothing of it)."""
    if not hasattr(session.axes, "timebase"):
        raise EmulatorError(f"backend {type(session.axes).__name__} has no timebase to run in lockstep with a card")
    session.axes.timebase = CardTime(card)
    session.emulator = card
    session.clock = CardClock(card, session.reference.sample_time)
    return session


def with_library(config: Config, library: Path) -> Config:
    """The config with ``backend.options.library`` pointing at ``library``."""
    data = config.model_dump()
    data["backend"]["options"]["library"] = str(library)
    return Config.model_validate(data)


def run(config: Config, library: Path, iterations: int | None = None, drive: DriveModel = DriveModel(),
        faults: list[CardFault] | None = None) -> tuple[list[IterationSummary], EmulatedCard, Session]:
    """The configured passes on the emulated card in lockstep."""
    config = with_library(config, library)
    card = EmulatedCard(library, config, drive, faults)
    reference = make_reference(config)
    session = lockstep(make_session(config, reference, make_law(config, reference.n_samples)), card)
    return session.run(iterations or config.run.iterations), card, session


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_backend.dmc2610.emu", description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/dmc2610.toml"))
    parser.add_argument("--iterations", type=int)
    parser.add_argument("--build-dir", type=Path, default=Path("build"))
    args = parser.parse_args(argv)
    config = load_config(args.config)
    summaries, card, _ = run(config, build_library(args.build_dir), args.iterations)
    print(f"{'it':>3}  {'max|e1|':>9} {'max|e2|':>9} {'max|e3|':>9}   {'|u1|':>6} {'|u2|':>6} {'|u3|':>6}   status")
    for s in summaries:
        e = " ".join(f"{x:9.2e}" if x is not None else f"{'-':>9}" for x in s.max_abs_error)
        u = " ".join(f"{x:6.2f}" if x is not None else f"{'-':>6}" for x in s.peak_torque)
        print(f"{s.iteration:3d}  {e}   {u}   {s.status}{': ' + s.reason if s.reason else ''}")
    first, last = summaries[0], summaries[-1]
    if last.status == "completed" and len(summaries) > 1:
        ratio = np.array(first.max_abs_error) / np.array(last.max_abs_error)
        print("reduction max|e| first/last: " + " ".join(f"{r:.0f}x" for r in ratio))
    print(f"card API misuse: {card.api_errors()}{' (' + card.last_error() + ')' if card.api_errors() else ''}")
    return 0 if last.status == "completed" else 3


if __name__ == "__main__":
    sys.exit(main())
