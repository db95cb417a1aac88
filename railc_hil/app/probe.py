"""`railc-hil probe`: what hardware answers, without moving it, like `ros2 control
list_hardware_interfaces`. The backend is opened (communication up, feedback readable), each
axis asked what it is and in what state (AxisGroup.identify: CiA 402 identity and statusword,
the DMC2610's card and I/O status, the state every backend has), and closed; it is never
enabled, so no drive is powered and no command is written."""

from __future__ import annotations

from railc_hil.app.assemble import create_backend
from railc_hil.app.config import Config


def probe(config: Config) -> tuple[str, list[dict]]:
    """(command mode, one dict per axis) of the configured backend, each axis named by its joint
    (``joint``, its ``kind`` and the unit of q) before what the backend says of it."""
    axes = create_backend(config)
    axes.open()
    try:
        mode, found = axes.command_mode.value, axes.identify()
    finally:
        axes.close()
    return mode, [{"joint": j.name, "kind": j.kind, "unit": j.position_unit, **entry}
                  for j, entry in zip(config.joints, found)]


def describe(backend: str, mode: str, found: list[dict]) -> str:
    """The probe for a person: a line for the backend, then each joint's entries."""
    lines = [f"backend {backend}: {len(found)} axes, {mode} mode; opened, read, closed (never enabled)"]
    for entry in found:
        rest = {k: v for k, v in entry.items() if k not in ("joint", "kind", "unit", "axis")}
        lines.append(f"{entry['joint']} ({entry['kind']}, q in {entry['unit']}; axis {entry['axis']}):")
        lines += [f"  {key:<14} {value:.6g}" if isinstance(value, float) else f"  {key:<14} {value}"
                  for key, value in rest.items()]
    return "\n".join(lines)
