"""The abstract axis interface every backend implements (emulator, CAN, serial, motion card).

Lifecycle, as in ros2_control: open() (communication up, feedback readable, no motion) ->
enable() (drives powered, commands accepted) -> cyclic read() / write(u) / cycle(), and hold()
after each pass -> disable() -> close(). The base class enforces the order, so no backend can
accept a command while disabled; backends implement the underscored hooks. Failures in use are
railc_hil.hal.errors.AxisError. What only an emulator can do (pass index, ideal placement,
fault injection) is not here: railc_hil.hal.emulator.

Per-tick values are plain float tuples of length n in SI units (rad, m, rad/s, m/s, N·m, N):
the loop touches them a dozen times per tick, where NumPy (3,) arrays would cost more than the
plant itself. ``numpy.asarray(state.q)`` gives an array where one is wanted.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from enum import Enum, IntFlag, StrEnum
from typing import ClassVar, NamedTuple, Protocol

from mypy_extensions import mypyc_attr

from railc_hil.hal.axis_types import AxisFault, AxisStatus, BackendUnavailable, LifecycleError
from railc_hil.hal.emulator import EmulatorControl

__all__ = ["AxisFault", "AxisGroup", "AxisState", "AxisStatus", "BackendUnavailable", "CommandMode", "LifecycleError",
           "Phase", "TrafficCapture"]


class CommandMode(StrEnum):
    TORQUE = "torque"  # N·m / N (CiA 402 cyclic synchronous torque, the emulator)
    VELOCITY = "velocity"  # rad/s / m/s (pulse-train cards driving position-mode servos)


class AxisState(NamedTuple):
    """One sample of the whole group. A NamedTuple: immutable like a frozen dataclass, at a
    quarter of its construction cost, which the loop pays every tick."""

    t: float  # time stamp of the sample, s (backend clock)
    q: tuple[float, ...]
    qdot: tuple[float, ...]
    faults: tuple[AxisFault, ...]
    status: tuple[AxisStatus, ...]
    fresh: bool = True  # False when any axis's feedback was not renewed since the last cycle


class Phase(Enum):
    CLOSED = "closed"
    OPEN = "open"
    ENABLED = "enabled"


class TrafficCapture(Protocol):
    """A backend's own record of its traffic in a file (a CAN capture, backend.options.capture):
    named after the run once it is recorded, with markers at the pass boundaries."""

    def name_after(self, run_id: int) -> None: ...

    def mark(self, text: str) -> None: ...


@mypyc_attr(allow_interpreted_subclasses=True)
class AxisGroup(ABC):
    """n axes driven together at one rate in one command mode.

    A backend sets ``n_axes`` on the instance (in __init__) and ``command_mode`` on its class or
    its instance. This class is compiled (railc_hil/compiled.py): its declared attributes live in
    the object itself, where a subclass's class attribute of the same name would not be seen, so
    ``command_mode`` is declared a class variable, looked up as Python looks up any attribute.
    """

    n_axes: int
    command_mode: ClassVar[CommandMode]
    capture: TrafficCapture | None  # a backend that records its traffic sets its own, after __init__

    def __init__(self) -> None:
        self.phase = Phase.CLOSED
        self.capture = None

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

    def write(self, command: Sequence[float]) -> None:
        if self.phase is not Phase.ENABLED:
            raise LifecycleError(f"write() refused in phase {self.phase.value}: enable() first")
        self._write(command)

    def cycle(self) -> None:
        """The synchronisation point: SYNC on CAN, one plant step in lockstep emulation."""
        if self.phase is Phase.CLOSED:
            raise LifecycleError("cycle() before open()")
        self._cycle()

    def cyclic(self) -> tuple[Callable[[], AxisState], Callable[[Sequence[float]], None], Callable[[], None]]:
        """(read, write, cycle) for a whole pass, the phase checked once here rather than in each
        of the three calls of every tick (0.6 us of the simulated loop's 6 us tick here): the loop
        is the only caller while a pass runs, and a pass leaves the enabled phase only through
        its abort path, after the last of these calls."""
        if self.phase is not Phase.ENABLED:
            raise LifecycleError(f"a pass needs the enabled phase, not {self.phase.value}: enable() first")
        return self._read, self._write, self._cycle

    # -- between passes --------------------------------------------------------------------
    def hold(self) -> None:
        """Told when a pass has completed: no cyclic command comes now until the next reset or
        pass (the session learns, commits, maybe waits for the schedule). The group keeps its
        axes safe on its own meanwhile: a pulse-train card, which would go on pulsing at the
        pass's last rate, decelerates to rest; a serial drive whose command watchdog would
        expire has the last command repeated; a CiA 402 drive in cyclic synchronous torque keeps
        its last target torque without SYNCs and needs nothing. Only while enabled."""
        if self.phase is Phase.ENABLED:
            self._hold()

    @property
    def emulator(self) -> EmulatorControl | None:
        """The emulator's controls when this backend is the plant emulator itself; None for a
        driver, which only talks to drives (an emulator behind its wire has its own side
        channel, railc_hil.hal.registry.emulator_control)."""
        return None

    # -- inspection -------------------------------------------------------------------------
    def identify(self) -> list[dict]:
        """What each axis says about itself, one dict per axis, for `railc-hil probe`: called
        open, never enabled. Here its state from one read() (SI units, flag names); backends add
        what their devices report (identity objects, registers, card status)."""
        if self.phase is Phase.CLOSED:
            raise LifecycleError("identify() before open()")
        state = self.read()
        return [{"axis": j, "q": state.q[j], "qdot": state.qdot[j], "status": _flags(state.status[j]),
                 "faults": _flags(state.faults[j]), "fresh": state.fresh} for j in range(self.n_axes)]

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
    def _write(self, command: Sequence[float]) -> None: ...

    @abstractmethod
    def _cycle(self) -> None: ...

    @abstractmethod
    def _hold(self) -> None: ...

    def __enter__(self) -> AxisGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _flags(value: IntFlag) -> str:
    """``READY|ENABLED``, or ``NONE``."""
    return "|".join(f.name or "" for f in type(value) if f.value and f in value) or "NONE"
