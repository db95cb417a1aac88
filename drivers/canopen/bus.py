"""Opening the CAN channel and the bus-load budget of the configured cycle.

The channel is whatever python-can resolves from the options given plus its own configuration
(files, environment), so a bench PC and the robot differ in ``~/.canrc``, not in our config.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import can

from drivers.canopen.options import CanOptions
from railc_hil.hal.errors import BackendError, CommunicationLost

log = logging.getLogger(__name__)

LOAD_WARNING = 0.70  # fraction of the bit rate above which a cycle has no margin for SDO, EMCY, retries
ASSUMED_BITRATE = 1_000_000  # CANopen's highest rate, when neither we nor python-can's config name one


def resolve_channel(options: CanOptions) -> dict[str, Any]:
    """The bus arguments: ours where set, python-can's configuration for the rest."""
    given = {k: v for k, v in (("interface", options.interface), ("channel", options.channel),
                               ("bitrate", options.bitrate)) if v is not None}
    try:
        resolved = dict(can.util.load_config(config=given))
    except can.CanInterfaceNotImplementedError as exc:
        if options.interface is None:
            raise BackendError("backend.options.interface: not set, and python-can's configuration gives no "
                               f"usable one ({exc})") from exc
        raise BackendError(f"backend.options.interface: {exc}") from exc
    if resolved.get("channel") is None:
        raise BackendError("backend.options.channel: not set, and python-can's configuration names none")
    return resolved


def open_bus(settings: dict[str, Any]) -> can.BusABC:
    try:
        return can.Bus(**settings)
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        where = f"{settings.get('interface')}:{settings.get('channel')}"
        raise CommunicationLost(f"backend.options.channel: cannot open CAN channel {where}: {exc}") from exc


def frame_bits(dlc: int) -> tuple[int, int]:
    """Bits one standard (11-bit) data frame occupies, with the 3-bit intermission: nominal,
    and with the worst-case stuff bits (one per 4 of the 34 + 8 dlc stuffed bits after the first)."""
    nominal = 47 + 8 * dlc
    return nominal, nominal + (34 + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class BusLoad:
    frames: int  # per cycle
    nominal: float  # fraction of the bit rate
    worst: float
    bitrate: int

    def describe(self, rate: float) -> str:
        return (f"{self.frames} frames per cycle at {rate:g} Hz: {100 * self.nominal:.0f} % of "
                f"{self.bitrate / 1e3:g} kbit/s nominal, {100 * self.worst:.0f} % with worst-case bit stuffing")


def bus_load(frame_dlcs: list[int], rate: float, bitrate: int) -> BusLoad:
    nominal = sum(frame_bits(d)[0] for d in frame_dlcs)
    worst = sum(frame_bits(d)[1] for d in frame_dlcs)
    return BusLoad(len(frame_dlcs), nominal * rate / bitrate, worst * rate / bitrate, bitrate)


def log_bus_load(frame_dlcs: list[int], rate: float, settings: dict[str, Any]) -> BusLoad:
    """Logged at open; a warning when the worst case exceeds LOAD_WARNING (stuffing depends on
    the data, so only the worst case is a guarantee)."""
    bitrate = settings.get("bitrate")
    assumed = "" if bitrate else " (bit rate not configured; assuming 1 Mbit/s)"
    load = bus_load(frame_dlcs, rate, int(bitrate or ASSUMED_BITRATE))
    text = f"CAN bus load on {settings['interface']}:{settings['channel']}: {load.describe(rate)}{assumed}"
    if load.worst > LOAD_WARNING:
        log.warning("%s: above %.0f %%; lower the rate, raise the bit rate or map fewer PDOs", text,
                    100 * LOAD_WARNING)
    else:
        log.info("%s", text)
    return load
