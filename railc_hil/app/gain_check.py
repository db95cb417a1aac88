"""The gain checks of `gain-bound`, `run` and `daemon`: the sampled loop of the configured gains
(and of the reset's PID) linearised along the reference, for every point of the box of masses
``[model] mass_uncertainty`` (each mass scaled independently), not only at the nominal model.

Torque mode: the exact ZOH discretisation of the arm (railc_hil/control/stability.py). Velocity
mode: the gains act on a velocity command that position-mode drives follow; the drives are tuned
on the arm they move and hide its masses, so the loop checked is the drives' ideal one (the joint
moves at the command held over the sample, and that is the velocity measured next): mass-free.
The model of the arm behind its drives (``ServoArm``) is not used for this: it has no velocity
measurement of the driver's and puts the (q2, d3) block's light mode near the drives' own
sampling limit at q2 = 0, where it calls the shipped configs/dmc2610.toml unstable although the
emulated card runs it (docs/gain-bound.md). Why the box's corners and the points between them
find the worst case: docs/gain-bound.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from railc_hil.app.assemble import make_arm
from railc_hil.app.config import Config
from railc_hil.control.stability import STABLE, SampledLoops, WorstCase, mass_box
from railc_hil.control.trajectory import Reference

CONFIGURATION_STEP = 0.05  # s between the configurations of the reference the loop is frozen at
BOX_LEVELS = 3  # values per mass: the corners, the middle of each edge and face, the centre


@dataclass(frozen=True)
class Family:
    """The loops of one config: over the mass box and at the nominal model, with the
    configurations (times along the reference) they were frozen at."""

    box: SampledLoops
    nominal: SampledLoops
    times: np.ndarray  # s, of each configuration
    configurations: np.ndarray  # (C, n)
    uncertainty: tuple[float, float]
    mass_free: bool = False  # velocity mode: the drives' loop, which the masses do not enter

    def describe(self) -> str:
        """What the family covers, in one line."""
        if self.mass_free:
            return "velocity mode: the loop of drives that follow their command (the masses do not enter)"
        lo, hi = self.uncertainty
        return (f"masses each within [{lo:g}, {hi:g}] x the model's (model.mass_uncertainty): {len(self.box.scales)} "
                f"points of the box, at {len(self.configurations)} configurations of the reference "
                f"{CONFIGURATION_STEP * 1e3:g} ms apart")

    def where(self, worst: WorstCase) -> str:
        """The worst case in words: the masses' scales, the time and the configuration."""
        if self.mass_free:
            return "the drives' loop"
        q = ", ".join(f"{x:.3g}" for x in self.configurations[worst.configuration])
        scale = ", ".join(f"{s:.3g}" for s in worst.mass_scale)
        return f"masses x({scale}) of the model's, t = {self.times[worst.configuration]:.3g} s (q = {q})"


@dataclass(frozen=True)
class Verdict:
    """Worst spectral radius of a set of gains over the box, where it is, and at the nominal model."""

    what: str  # "gains" or "reset"
    radius: float
    worst: WorstCase
    nominal_radius: float

    @property
    def stable(self) -> bool:
        return self.radius < STABLE


def loop_family(config: Config, reference: Reference) -> Family:
    """The model's sampled loops along ``reference`` for the box of ``[model] mass_uncertainty``."""
    step = max(1, int(round(CONFIGURATION_STEP / reference.sample_time)))
    configurations = reference.q[::step]
    arm = make_arm(config)
    lo, hi = config.model.mass_uncertainty
    scales = mass_box(arm.n, lo, hi, BOX_LEVELS)
    friction = config.model.friction
    viscous = np.asarray(friction.viscous if friction.enabled else [0.0] * config.n_joints, float)
    ts = reference.sample_time
    if config.learning.command_mode == "torque":
        box = SampledLoops.of_arm(arm, configurations, viscous, ts, scales, arm.with_masses_scaled)
        nominal = SampledLoops.of_arm(arm, configurations, viscous, ts)
    else:
        box = nominal = ideal_drives(arm.n, ts)
    times = np.arange(len(configurations)) * step * ts
    return Family(box, nominal, times, configurations, (lo, hi), config.learning.command_mode != "torque")


def ideal_drives(n: int, sample_time: float) -> SampledLoops:
    """Velocity mode with drives that follow their command: per joint q_{k+1} = q_k + Ts w_k, and
    the velocity measured at k + 1 is w_k; state (q_k, w_{k-1})."""
    phi = np.zeros((1, 2 * n, 2 * n))
    phi[0, :n, :n] = np.eye(n)
    gamma = np.concatenate([np.eye(n) * sample_time, np.eye(n)])[None]
    return SampledLoops(phi, gamma, np.zeros((1, 2), int), np.ones((1, n)))


def check(family: Family, what: str, kp: np.ndarray, kd: np.ndarray, ki: np.ndarray | None = None,
          sample_time: float = 0.0) -> Verdict:
    """The worst spectral radius of gains (a PID with ``ki``) over the family's box."""
    radii = family.box.radii(kp, kd, ki, sample_time)
    nominal = family.nominal.radii(kp, kd, ki, sample_time)
    return Verdict(what, float(np.max(radii)), family.box.worst(radii), float(np.max(nominal)))


def pass_gains(config: Config) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(config.gains.kp, float), np.asarray(config.gains.kd, float)


def reset_gains(config: Config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = config.reset
    return np.asarray(r.kp, float), np.asarray(r.kd, float), np.asarray(r.ki, float)


def reset_moves(config: Config) -> bool:
    """Whether the reset may move the arm under its PID (not on an emulator's ideal reset only)."""
    return config.reset.mode != "ideal"


def check_config(config: Config, reference: Reference, family: Family | None = None) -> list[Verdict]:
    """The pass gains' verdict, and the reset PID's when the reset may move."""
    family = family or loop_family(config, reference)
    verdicts = [check(family, "gains", *pass_gains(config))]
    if reset_moves(config):
        verdicts.append(check(family, "reset", *reset_gains(config), sample_time=reference.sample_time))
    return verdicts


def scale_statement(kp: np.ndarray, kd: np.ndarray, scale: float, ki: np.ndarray | None = None) -> str:
    """The bound as what it is: one factor on Kp and Kd (and Ki) together, not a limit on each."""
    def scaled(gains: np.ndarray) -> list[float]:
        return [round(float(k) * scale, 2) for k in gains]

    at = [f"Kp = {scaled(kp)}", f"Kd = {scaled(kd)}"] + ([] if ki is None else [f"Ki = {scaled(ki)}"])
    both = "Kp, Kd and Ki" if ki is not None else "Kp and Kd"
    return (f"stable while {both} are scaled together by a factor s < {scale:.3f} "
            f"(one factor for all; at s = {scale:.3f}: {', '.join(at)})")


def named(config: Config, what: str) -> str:
    if what == "gains":
        return f"gains Kp = {config.gains.kp}, Kd = {config.gains.kd}"
    return f"reset gains kp = {config.reset.kp}, kd = {config.reset.kd}, ki = {config.reset.ki}"


def bound(family: Family, config: Config, what: str, sample_time: float) -> tuple[float, WorstCase | None]:
    """The largest factor on ``what``'s gains that keeps every loop of the family stable."""
    if what == "gains":
        return family.box.scale_bound(*pass_gains(config))
    return family.box.scale_bound(*reset_gains(config), sample_time)


def statement(family: Family, config: Config, verdict: Verdict, sample_time: float) -> str:
    """One line naming the unstable gains, where the box makes them so, and the bound."""
    scale, _ = bound(family, config, verdict.what, sample_time)
    gains = (*pass_gains(config), None) if verdict.what == "gains" else reset_gains(config)
    box = "" if family.mass_free else (f" with the masses within [{family.uncertainty[0]:g}, {family.uncertainty[1]:g}]"
                                       " x the model's (model.mass_uncertainty)")
    return (f"{named(config, verdict.what)} make the sampled loop unstable at Ts = {sample_time:g} s{box}: "
            f"spectral radius {verdict.radius:.3g} at {family.where(verdict.worst)}; "
            f"{scale_statement(*gains[:2], scale, gains[2])} (docs/gain-bound.md)")


class UnstableGains(ValueError):
    """Gains the sampled loop cannot take: refused before anything moves (exit 2)."""


def unstable(config: Config, reference: Reference) -> list[str]:
    """A line per set of gains (the passes', the reset's) that is unstable somewhere in the box."""
    family = loop_family(config, reference)
    return [statement(family, config, v, reference.sample_time) for v in check_config(config, reference, family)
            if not v.stable]
