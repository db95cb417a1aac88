"""What a point-to-point reference and the disturbance's terms ask of the rest of the config,
checked when it is loaded: one line per problem, naming the field, before anything is made.

A waypoint outside the [safety] position range would trip the supervisor only once the arm is
on its way there; a task longer than the pass would end with a joint still moving, so the next
pass would not start from rest where this one ended; a step that switches on after the pass has
ended never acts, which is a typo, not a disturbance.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from railc_hil.control import trajectory
from railc_hil.model.disturbance import MAX_TERMS

if TYPE_CHECKING:  # the config module calls in here from its validator
    from railc_hil.app.config import Config


def config_problems(config: Config) -> list[str]:
    """One line per problem (never with "; ", which separates the validator's lines)."""
    return reference_problems(config) + disturbance_problems(config)


def reference_problems(config: Config) -> list[str]:
    ref = config.reference
    if ref.kind != "point-to-point":
        return []
    names = [j.name for j in config.joints]
    s, ts, tf = config.safety, config.timing.sample_time, config.timing.duration
    lines = []
    targets = [("reference.start", ref.start)] + [(f"reference.waypoints.{k}.position", w.position)
                                                   for k, w in enumerate(ref.waypoints)]
    for where, position in targets:
        outside = [f"{name} = {x:g} is " + (f"below safety.position_min = {lo:g}" if x < lo else
                                            f"above safety.position_max = {hi:g}")
                   for name, x, lo, hi in zip(names, position, s.position_min, s.position_max) if not lo <= x <= hi]
        if outside:
            lines.append(f"{where}: {', '.join(outside)}")
    for k, w in enumerate(ref.waypoints):
        short = [f"{name} = {m:g} s" for name, m in zip(names, w.move) if not m >= ts]
        if short:
            lines.append(f"reference.waypoints.{k}.move: {', '.join(short)}: a move takes at least one sample "
                         f"(timing.sample_time = {ts:g} s)")
        negative = [f"{name} = {d:g} s" for name, d in zip(names, w.dwell) if d < 0]
        if negative:
            lines.append(f"reference.waypoints.{k}.dwell: {', '.join(negative)}: a dwell is 0 s or longer")
    if lines:
        return lines
    ends = trajectory.task_ends(np.array([w.move for w in ref.waypoints]), np.array([w.dwell for w in ref.waypoints]))
    last = trajectory.sample_count(ts, tf) - 1
    j = int(np.argmax(ends))
    if trajectory.first_sample_at(float(ends[j]), ts) > last:
        lines.append(f"timing.duration: {tf:g} s is too short for the point-to-point task: the moves and dwells of "
                     f"{names[j]} take {ends[j]:g} s, and every joint must be at rest by the pass's last sample, "
                     f"at {last * ts:g} s (make timing.duration at least {ends[j] + ts:g} s)")
    return lines


def disturbance_problems(config: Config) -> list[str]:
    d = config.plant.disturbance if config.plant is not None else None
    if d is None or not d.enabled:
        return []
    tf = config.timing.duration
    lines = [f"plant.disturbance.terms.{k}.time: {term.time:g} s is not inside the pass (timing.duration = {tf:g} s): "
             "the step would never act" for k, term in enumerate(d.terms) if term.kind == "step" and term.time >= tf]
    acting = any(d.amplitude) + sum(any(term.amplitude) for term in d.terms)
    if acting > MAX_TERMS:
        lines.append(f"plant.disturbance.terms: {acting} terms with a non-zero amplitude (this table's own sinusoid "
                     f"included), more than the {MAX_TERMS} the plant takes")
    return lines
