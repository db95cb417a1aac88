"""Axis labels with units, from the joints' kinds: a revolute joint is q_j in rad (rad/s, N·m),
a prismatic one d_j in m (m/s, N). The learned feed-forward H is in the command's units: a
torque (N·m / N) in torque mode, a velocity correction (rad/s / m/s) in velocity mode."""

from __future__ import annotations

from collections.abc import Sequence

POSITION = {"revolute": "rad", "prismatic": "m"}
VELOCITY = {"revolute": "rad/s", "prismatic": "m/s"}
EFFORT = {"revolute": "N·m", "prismatic": "N"}


def joint_name(kinds: Sequence[str], j: int) -> str:
    """q1, q2, d3 for the de-icing arm: q for a revolute joint, d for a prismatic one."""
    return f"{'d' if kinds[j] == 'prismatic' else 'q'}{j + 1}"


def position_unit(kind: str) -> str:
    return POSITION[kind]


def command_unit(kind: str, command_mode: str | None) -> str:
    """The unit of the law's output on a joint; ``None`` mode (not known): both, honestly."""
    if command_mode == "velocity":
        return VELOCITY[kind]
    if command_mode == "torque":
        return EFFORT[kind]
    return f"{EFFORT[kind]} or {VELOCITY[kind]}"
