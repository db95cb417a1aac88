"""What is checked before anything moves: the reference against the [safety] limits, and a
starting profile (``run --profile FILE``, ``run --resume RUN``) against the config.

The supervisor would trip a reference that leaves the position or velocity limits, but only
once the arm is moving towards it, and a reset move would first carry the arm to a start
outside them. A profile from elsewhere (another tool, another config, a hand-edited file)
drives the actuators from its first sample: negative gains are positive feedback, gains past
the sampled-data bound diverge (docs/gain-bound.md), and feed-forward past the actuator limit
is a profile the drives cannot follow. All of these are refused with the reason, as bad input.
"""

from __future__ import annotations

import numpy as np

from railc_hil.app.config import Config
from railc_hil.app.gain_check import check, loop_family
from railc_hil.control.laws import LawState
from railc_hil.control.trajectory import Reference, TrajectoryError
from railc_hil.data.profile_file import ProfileError, check_profile_fits
from railc_hil.data.store import StoredProfile


def check_reference(config: Config, reference: Reference) -> None:
    """q_d inside [position_min, position_max] and |qdot_d| <= velocity_max at every sample
    (so also the reset's target q_d(0)); TrajectoryError naming the first violation."""
    s = config.safety
    checks = (
        (reference.q, np.asarray(s.position_min), np.asarray(s.position_max), "q_d", "position"),
        (reference.qdot, -np.asarray(s.velocity_max), np.asarray(s.velocity_max), "qdot_d", "velocity"),
    )
    for values, lo, hi, what, limit in checks:
        outside = (values < lo) | (values > hi)
        if outside.any():
            k, j = np.argwhere(outside)[0]
            x = values[k, j]
            side, bound = ("below", f"safety.{limit}_min" if limit == "position" else f"-safety.{limit}_max") \
                if x < lo[j] else ("above", f"safety.{limit}_max")
            edge = lo[j] if x < lo[j] else hi[j]
            raise TrajectoryError(f"reference: {what} of {config.joints[j].name} is {x:.6g} at t = "
                                 f"{k * reference.sample_time:g} s, {side} {bound}[{j}] = {edge:g}"
                                 + (" (the reset's target)" if k == 0 else ""))


def check_profile(config: Config, reference: Reference, profile: StoredProfile, source: str,
                  allow_unstable: bool = False) -> None:
    """Shape and sample time (check_profile_fits), then gains (stable over the box of
    model.mass_uncertainty, unless ``allow_unstable``) and feed-forward against the config."""
    check_profile_fits(profile, reference.n_axes, reference.n_samples, reference.sample_time, source=source)
    for name, gains in (("kp", profile.kp), ("kd", profile.kd)):
        negative = [j for j, g in enumerate(gains) if g < 0]
        if negative:
            j = negative[0]
            raise ProfileError(f"{source}: {name}[{j}] = {gains[j]:g} is negative (positive feedback)")
    family = loop_family(config, reference)
    verdict = check(family, "gains", np.asarray(profile.kp, float), np.asarray(profile.kd, float))
    if not (verdict.stable or allow_unstable):
        raise ProfileError(f"{source}: gains Kp = {list(profile.kp)}, Kd = {list(profile.kd)} make the sampled loop "
                           f"unstable at Ts = {reference.sample_time:g} s (spectral radius {verdict.radius:.3g} >= 1 "
                           f"at {family.where(verdict.worst)}, docs/gain-bound.md)")
    peak = np.max(np.abs(profile.feedforward), axis=0)
    limit = np.asarray(config.limits.command, float)
    over = np.flatnonzero(peak > limit)
    if over.size:
        j = int(over[0])
        raise ProfileError(f"{source}: feed-forward of {config.joints[j].name} reaches {peak[j]:.6g}, beyond "
                           f"limits.command[{j}] = {limit[j]:g}: the actuator cannot give it")


def starting_state(config: Config, reference: Reference, profile: StoredProfile, source: str,
                   passes: int | None, allow_unstable: bool = False) -> LawState:
    """The law state a checked profile continues at; refused when that pass is not below the
    passes asked for, so that no empty 'completed' run is recorded."""
    check_profile(config, reference, profile, source, allow_unstable)
    state = LawState(profile.iteration + 1, profile.kp, profile.kd, profile.feedforward, profile.learning_gain)
    if passes is not None and state.iteration >= passes:
        raise ProfileError(f"{source}: continues at pass {state.iteration}, and only {passes} passes were asked for "
                           f"(run.iterations or --iterations): nothing to run; ask for more than {state.iteration}")
    return state


# Laws that diverge slowly after about 20 passes on the paper's experiment (docs/learning.md, "Lasting by default")
DRIFTING_LAWS = ("railc", "asl-pd")
DRIFT_PASSES = 20


def drift_warning(law: str, passes: int | None) -> str | None:
    """What to tell an operator who asks a law known to drift for more passes than it lasts
    (``passes`` None: until stopped, as a daemon may), or None."""
    if law not in DRIFTING_LAWS or (passes is not None and passes <= DRIFT_PASSES):
        return None
    asked = "passes until stopped are" if passes is None else f"{passes} passes are"
    return (f"{law} is known to drift after about {DRIFT_PASSES} passes and {asked} asked for; noilc "
            "(the default law) lasts (docs/learning.md)")
