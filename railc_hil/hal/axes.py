"""The abstract axis interface every backend implements (emulator, CAN, serial, motion card).

Lifecycle, as in ros2_control: open() (communication up, feedback readable, no motion) ->
enable() (drives powered, commands accepted) -> cyclic read() / write(u) / cycle() ->
disable() -> close(). The base class enforces the order, so no backend can accept a command
while disabled; backends implement the underscored hooks.

Per-tick values are plain float tuples of length n in SI units (rad, m, rad/s, m/s, N·m, N):
the loop touches them a dozen times per tick, where NumPy (3,) arrays would cost more than the
plant itself. ``numpy.asarray(state.q)`` gives an array where one is wanted.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from enum import Enum, IntFlag, StrEnum
from typing import NamedTuple


class CommandMode(StrEnum):
    TORQUE = "torque"  # N·m / N (CiA 402 cyclic synchronous torque, the emulator)
    VELOCITY = "velocity"  # rad/s / m/s (pulse-train cards driving position-mode servos)


class AxisFault(IntFlag):
    NONE = 0
    DRIVE = 1  # the drive reports a fault (statusword fault bit, error register)
    COMMUNICATION = 2  # heartbeat lost, no reply, port gone
    ALARM = 4  # alarm input asserted (pulse-train servos)
    EMERGENCY = 8  # an emergency message was received


class AxisStatus(IntFlag):
    NONE = 0
    READY = 1  # communication up, feedback valid
    ENABLED = 2  # power stage on, commands accepted


class AxisState(NamedTuple):
    """One sample of the whole group. A NamedTuple: immutable like a frozen dataclass, at a
    quarter of its construction cost, which the loop pays every tick."""

    t: float  # time stamp of the sample, s (backend clock)
    q: tuple[float, ...]
    qdot: tuple[float, ...]
    faults: tuple[AxisFault, ...]
    status: tuple[AxisStatus, ...]
    fresh: bool = True  # False when any axis's feedback was not renewed since the last cycle


class BackendUnavailable(RuntimeError):
    """open() failed: the port, bus or drives cannot be reached or brought up. Its own exit
    status (railc_hil/app/exit_codes.py), because unlike bad input it may clear by itself."""


class LifecycleError(RuntimeError):
    """A call out of lifecycle order (e.g. write before enable)."""


class Phase(Enum):
    CLOSED = "closed"
    OPEN = "open"
    ENABLED = "enabled"


class AxisGroup(ABC):
    """n axes driven together at one rate in one command mode."""

    n_axes: int
    command_mode: CommandMode

    def __init__(self) -> None:
        self.phase = Phase.CLOSED

    # -- lifecycle -----------------------------------------------------------------------
    def open(self) -> None:
        if self.phase is not Phase.CLOSED:
            raise LifecycleError(f"open() in phase {self.phase.value}")
        self._open()
        self.phase = Phase.OPEN

    def enable(self) -> None:
        if self.phase is not Phase.OPEN:
            raise LifecycleError(f"enable() in phase {self.phase.value}; open() first")
        self._enable()
        self.phase = Phase.ENABLED

    def disable(self) -> None:
        """Zero the command and remove power. Safe in any phase and idempotent, because it is
        the abort path's last word."""
        if self.phase is Phase.ENABLED:
            try:
                self._write(tuple(0.0 for _ in range(self.n_axes)))
            finally:
                self.phase = Phase.OPEN
                self._disable()

    def close(self) -> None:
        try:
            self.disable()
        finally:
            if self.phase is not Phase.CLOSED:
                self.phase = Phase.CLOSED
                self._close()

    # -- cyclic --------------------------------------------------------------------------
    def read(self) -> AxisState:
        if self.phase is Phase.CLOSED:
            raise LifecycleError("read() before open()")
        return self._read()

    def write(self, command: tuple[float, ...]) -> None:
        if self.phase is not Phase.ENABLED:
            raise LifecycleError(f"write() refused in phase {self.phase.value}: enable() first")
        self._write(command)

    def cycle(self) -> None:
        """The synchronisation point: SYNC on CAN, one plant step in lockstep emulation."""
        if self.phase is Phase.CLOSED:
            raise LifecycleError("cycle() before open()")
        self._cycle()

    # -- hooks for emulators ----------------------------------------------------------------
    def prepare_pass(self, iteration: int) -> None:
        """Told after the reset, just before tick 0 of pass ``iteration``: emulators restart their
        pass clock and switch disturbances and injected faults on by pass index. Real hardware
        ignores it."""

    def end_pass(self) -> None:
        """Told when a pass has ended (after the abort path's disable if it was aborted):
        emulators end that pass's injected faults, so they do not act during the next reset; a
        pulse-train card that would keep running at the last rate while the session learns
        brings its axes to rest. Torque drives ignore it (they hold the last torque)."""

    def ideal_reset(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> bool:
        """Put the axes exactly at (q, qdot) if the backend can (an emulator); False if not,
        and then the session moves there."""
        return False

    def bus_counters(self) -> dict[str, int]:
        """What the bus did since open(), as running totals (requests, retries, CRC errors,
        stray bytes...): recovered faults leave no other trace, so the session reports each
        pass's share in its summary. {} for a backend without a bus."""
        return {}

    # -- implemented by backends -----------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _enable(self) -> None: ...

    @abstractmethod
    def _disable(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def _read(self) -> AxisState: ...

    @abstractmethod
    def _write(self, command: tuple[float, ...]) -> None: ...

    @abstractmethod
    def _cycle(self) -> None: ...

    def __enter__(self) -> AxisGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
