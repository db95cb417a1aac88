"""The emulated DMC2610's hardware side: the card, its drives and the arm, served at a shared file.

The C library (emu.c, card.c, link.c) is the card and its position-mode drives; this module
gives it the mechanics: the arm of the config's [plant] with friction and disturbance
(sim_backend.plant.Plant), registered as the callback the library steps once per drive period.
It reads from ``[backend.options]`` only the wiring facts that the real card's encoders, drives
and watchdog relay would embody (card axes, encoder lines, quadrature, gear, travel, pulses per
revolution, the relay's feed output and monitor input), with its own model: it shares the
config file with the driver, never the driver's code.

``EmulatedCard`` serves the card from this process: ``railc-hil sim-plant dmc2610`` runs one
(sim_backend/dmc2610/serve.py), and the fast tests run one beside the controller in the same
process (tests/dmc2610_lockstep.py), where each watchdog edge of the driver steps the card at
once. Either way the controller drives it through the unchanged driver and its d2610_* calls.
"""

from __future__ import annotations

import ctypes
import math
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from railc_hil.model.plant_spec import PlantSpec
from sim_backend.dmc2610.control import LIBRARY_NAME, PLANT_FN, CardControl, EmulatorError, load
from sim_backend.native_plant import plant_for

SOURCE_DIR = Path(__file__).resolve().parent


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
    quadrature: list[int] = [4, 4, 4]
    gear_ratio: list[float]
    travel_per_rev: list[float]
    pulses_per_rev: list[float]
    watchdog_output: int = 1  # general-purpose output feeding the watchdog relay
    relay_input: int | None = 1  # general-purpose input on the relay's monitor contact

    def counts_per_unit(self) -> list[float]:
        return [c * m * g / t for c, m, g, t in
                zip(self.counts_per_rev, self.quadrature, self.gear_ratio, self.travel_per_rev)]

    def pulses_per_unit(self) -> list[float]:
        return [p * g / t for p, g, t in zip(self.pulses_per_rev, self.gear_ratio, self.travel_per_rev)]


@dataclass(frozen=True)
class CardModel:
    """The hardware around the card that the config does not describe.

    Drives: the DCS303 stand-in, PD on the pulse position with natural frequency ``bandwidth``
    and damping ``damping`` for each joint's own inertia at q = 0, run every ``period`` s. The
    coupled (q2, d3) inertia puts a mode at about 3.4 times the joint's own: 100 rad/s keeps a
    1 ms drive loop stable along the whole reference (150 does not); docs/dmc2610.md.

    Watchdog relay: drops servo-on of every drive ``relay_time`` s after the last edge on its
    feed output. Holding brakes (N·m, N; 0: none) grip a joint while its drive is off: q2 and d3
    carry the arm's weight (11 N·m and 24.5 N at most), q1 turns about a vertical axis and
    coasts."""

    bandwidth: float = 100.0  # rad/s
    damping: float = 0.7
    period: float = 1e-3  # s
    relay_time: float = 0.1  # s
    brake_torque: tuple[float, ...] = (0.0, 20.0, 50.0)


_serving: EmulatedCard | None = None  # the card this process serves (the library maps one)


class EmulatedCard:
    """The card served at ``path`` by this process, with the arm attached: lockstep (one
    controller sample per watchdog edge) or free running (``serve`` steps it by the wall clock).
    A process serves one card; making another closes the previous one."""

    def __init__(self, library: Path, plant: PlantSpec, options: Mapping[str, Any], sample_time: float, path: Path,
                 lockstep: bool = True, model: CardModel = CardModel()) -> None:
        """``plant`` is what the card's drives move ([plant]: masses may differ from the model's),
        ``options`` the backend's (the wiring), ``sample_time`` the controller's (lockstep)."""
        global _serving
        if _serving is not None:
            _serving.close()
        if not plant.scenario.is_ideal:
            raise EmulatorError("plant.scenario: not modelled by the emulated DMC2610, whose measurement and reset "
                                "are the card's own (encoder counts, reset moves); only mass_scale may be set")
        self.lib = load(library)
        self.path = Path(path)
        self.wiring = Wiring.model_validate(dict(options))
        arm = plant.arm
        self.plant = plant_for(plant)
        self.substeps = plant.substeps
        self.failure: str | None = None
        if self.lib.emu_host_create(str(self.path).encode(), int(lockstep), sample_time, model.period) != 0:
            raise EmulatorError(f"cannot serve an emulated DMC2610 at {self.path} (see stderr)")
        _serving = self
        self.open = True
        self.control = CardControl(library, self.path)
        n = arm.n
        inertia = np.diag(arm.inertia(np.zeros(n)))
        w, z = model.bandwidth, model.damping
        doubles = ctypes.c_double * n
        self._callback = PLANT_FN(self._step)  # kept: the library holds only the pointer
        w_ = self.wiring
        if self.lib.emu_attach_plant(self._callback, n, (ctypes.c_int * n)(*w_.axes), doubles(*w_.counts_per_unit()),
                                     doubles(*w_.pulses_per_unit()), doubles(*(w * w * m for m in inertia)),
                                     doubles(*(2 * z * w * m for m in inertia)), doubles(*model.brake_torque)) != 0:
            self.close()
            raise EmulatorError(f"emulated DMC2610: {self.control.last_error() or 'bad wiring'}")
        if self.lib.emu_set_watchdog(w_.watchdog_output, w_.relay_input or 0, model.relay_time) != 0:
            self.close()
            raise EmulatorError(f"emulated DMC2610: relay_time {model.relay_time} s must exceed the sample time "
                                f"{sample_time} s, and I/O bits lie in 1..32")
        self.lib.emu_host_ready()

    def _step(self, dt: float, tau, q, qdot, pass_index: int, pass_time: float) -> int:
        """The plant callback: integrate dt under the drives' torques, hand back q and qdot.

        An exception cannot cross into C, so an integration that blows up (an unstable loop)
        leaves the arm where it was, at rest, and returns 1: the card raises every drive's alarm,
        as a real drive trips on overcurrent; ``failure`` says why."""
        p = self.plant
        n = p.model.n
        failed = 0
        if dt > 0:
            p.act_in_pass(pass_index if pass_index >= 0 else None)
            p.t = pass_time
            before = p.q
            try:
                p.step(tau[:n], dt, self.substeps)
                if not all(math.isfinite(x) for x in (*p.q, *p.qdot)):
                    raise OverflowError("non-finite state")
            except (ArithmeticError, ValueError) as exc:
                self.failure = f"plant integration failed at pass time {pass_time:.4g} s: {exc}"
                p.set_state(before, (0.0,) * n, p.t)
                failed = 1
        for j in range(n):
            q[j] = p.q[j]
            qdot[j] = p.qdot[j]
        return failed

    def advance(self, seconds: float) -> None:
        """Card, drives and arm forward by ``seconds`` (a test driving the card by hand)."""
        self._check_open()
        if self.lib.emu_advance(seconds) != 0:
            raise EmulatorError("emulated DMC2610: no plant attached")

    def serve(self, seconds: float) -> int:
        """Serve the controller for up to ``seconds``: lockstep, step the edges that come;
        free running, step the drive periods as the wall clock passes them."""
        self._check_open()
        if self.control.lockstep():
            return self.lib.emu_serve(seconds)
        return self.lib.emu_follow_wall(seconds)

    def skipped_periods(self) -> int:
        return self.lib.emu_skipped_periods()

    def api_errors(self) -> int:
        """Misused vendor calls so far (every run must have none)."""
        return self.control.api_errors()

    def last_error(self) -> str:
        return self.control.last_error()

    def close(self) -> None:
        global _serving
        if self.open:
            self.open = False
            self.control.close()
            self.lib.emu_host_close()
            if _serving is self:
                _serving = None

    def _check_open(self) -> None:
        if not self.open:
            raise EmulatorError(f"the emulated card at {self.path} is closed")

    def __enter__(self) -> EmulatedCard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
