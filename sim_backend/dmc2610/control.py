"""The emulated DMC2610's side channel: emulator control and inspection from any process.

The card lives in a shared file (link.c); the vendor functions the driver calls are its
registers, and the ``emu_*`` functions of the same library are the emulator's own, which no
driver calls: the pass (pass time restarts, the disturbance and scheduled faults follow the
pass index), fault injection, and what a test checks (pulse rates, SEVON levels, the drives,
the watchdog relay, the arm's state, call counts, API misuse, free-running lag).

``CardControl(library, path)`` maps the card that ``railc-hil sim-plant dmc2610`` (or an
in-process EmulatedCard) serves at ``path``; ``connect(options)`` finds it from a backend's
options, None for a real card; ``control`` is the emulator controls entry point ``dmc2610``
(railc_hil.hal.registry.emulator_control), through which `railc-hil run` finds it. Its
start_pass / end_pass / place are the session's EmulatorControl.
"""

from __future__ import annotations

import ctypes
import os
import tempfile
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from railc_hil.hal.description import EmulatorInfo
from railc_hil.hal.registry import validated_settings

ALL_AXES = 6
LIBRARY_NAME = "libdmc2610_emu.so"
ENV_PATH = "DMC2610_EMU_SHM"  # where the emulated library looks for the card (link.c)
DEFAULT_PATH = Path("/dev/shm/railc-hil-dmc2610")  # and where it looks without it
PLANT_FN = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double, ctypes.POINTER(ctypes.c_double),
                            ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double), ctypes.c_int,
                            ctypes.c_double)
_D, _I, _L = ctypes.c_double, ctypes.c_int, ctypes.c_long
_PD, _PI, _PL = ctypes.POINTER(_D), ctypes.POINTER(_I), ctypes.POINTER(_L)
FAULT_KINDS = {"alarm": 1, "glitch": 2}

# name -> (restype, argtypes) of the emulator's own exports (card.c, link.c)
EMU_SIGNATURES: dict[str, tuple[Any, tuple[Any, ...]]] = {
    "emu_host_create": (_I, (ctypes.c_char_p, _I, _D, _D)),
    "emu_host_ready": (None, ()),
    "emu_host_close": (None, ()),
    "emu_attach_plant": (_I, (PLANT_FN, _I, _PI, _PD, _PD, _PD, _PD, _PD)),
    "emu_set_watchdog": (_I, (_I, _I, _D)),
    "emu_advance": (_I, (_D,)),
    "emu_serve": (_I, (_D,)),
    "emu_follow_wall": (_L, (_D,)),
    "emu_skipped_periods": (_L, ()),
    "emu_attach": (_I, (ctypes.c_char_p,)),
    "emu_detach": (None, ()),
    "emu_start_pass": (None, (_I,)),
    "emu_end_pass": (None, ()),
    "emu_mapped_path": (ctypes.c_char_p, ()),
    "emu_schedule_fault": (_I, (_I, _I, _D, _I, _I)),
    "emu_set_cards": (None, (_I,)),
    "emu_set_alarm": (None, (_I, _I)),
    "emu_glitch": (None, (_I, _I)),
    "emu_lockstep": (_I, ()),
    "emu_time": (_D, ()),
    "emu_steps": (_L, ()),
    "emu_plant_failed": (_I, ()),
    "emu_sevon": (_I, (_I,)),
    "emu_drive_on": (_I, (_I,)),
    "emu_pulse_rate": (_D, (_I,)),
    "emu_joint": (_I, (_I, _PD, _PD)),
    "emu_relay": (_I, (_PD, _PD, _PL, _PD)),
    "emu_lag": (None, (_PL, _PL, _PD, _PD, _PD)),
    "emu_calls": (_L, (ctypes.c_char_p,)),
    "emu_last_args": (_I, (ctypes.c_char_p, _PD, _I)),
    "emu_errors": (_I, ()),
    "emu_last_error": (ctypes.c_char_p, ()),
}


class EmulatorError(RuntimeError):
    pass


def scratch_card_path() -> Path:
    """A fresh card path for a test or a bench, on tmpfs (/dev/shm) where there is one, as the
    default path is: the card is memory, and a mapping of a file on disk is also written back."""
    folder = DEFAULT_PATH.parent if DEFAULT_PATH.parent.is_dir() else Path(tempfile.gettempdir())
    return folder / f"railc-hil-dmc2610-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def load(library: Path) -> ctypes.CDLL:
    """The emulator library with its emu_* functions declared (ctypes loads a path once per
    process, so every handle of one path shares the one card this process maps)."""
    lib = ctypes.CDLL(str(library))
    for name, (restype, argtypes) in EMU_SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    return lib


class CardSettings(BaseModel):
    """``[emulator]`` of the emulated card: nothing yet (the card is found by its library and
    the shared memory's path); a key there is refused, not ignored."""

    model_config = ConfigDict(extra="forbid")


def connect(options: Mapping[str, object]) -> CardControl | None:
    """The side channel of the emulated card the dmc2610 backend with these options drives: None
    when the library is not the emulator's (the vendor's DLL) or nothing serves a card. The card is
    the one this process already maps (an in-process EmulatedCard), else the one at the path the
    library looks at ($DMC2610_EMU_SHM, else the default)."""
    library = Path(str(options.get("library", "")))
    if library.name != LIBRARY_NAME or not library.is_file():
        return None
    mapped = (load(library).emu_mapped_path() or b"").decode()
    path = Path(mapped) if mapped else Path(os.environ.get(ENV_PATH) or DEFAULT_PATH)
    try:
        return CardControl(library, path)
    except EmulatorError:
        return None


def control(info: EmulatorInfo[object]) -> CardControl | None:
    """The emulated card's side channel, or None (the vendor's card)."""
    validated_settings(CardSettings, info)
    return connect(info.hardware.options)


class CardFault(BaseModel):
    """A fault the emulated card raises ``time`` s into pass ``iteration``: the drive's alarm
    (ALM input), or an encoder glitch of ``counts`` counts on card axis ``axis``."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["alarm", "glitch"]
    iteration: int = Field(ge=0)
    time: float = Field(ge=0)
    axis: int = Field(ge=0, lt=ALL_AXES)
    counts: int = 0


@dataclass(frozen=True)
class Relay:
    """The watchdog relay as the card saw it: times are card time (s)."""

    closed: bool
    last_edge: float  # the last edge on its feed output
    opened_at: float  # its last drop-out
    trips: int  # drop-outs that cut a servo-on (not those after the servos were switched off)
    longest_gap: float  # the longest time between two edges since d2610_board_init: the relay time's margin


@dataclass(frozen=True)
class Lag:
    """Free running: encoder reads, reads that found the stepped state over two drive periods
    behind the wall clock, the mean and largest lag (s), and the emulator's latest wake-up (s
    after the end of a drive period)."""

    reads: int
    late: int
    mean: float
    max: float
    wake_max: float


class CardControl:
    """Control and inspection of the card served at ``path`` (see the module)."""

    def __init__(self, library: Path, path: Path) -> None:
        self.lib = load(library)
        self.path = Path(path)
        if self.lib.emu_attach(str(self.path).encode()) != 0:
            raise EmulatorError(f"no emulated DMC2610 served at {self.path} (see stderr)")
        self.attached = True

    def close(self) -> None:
        if self.attached:
            self.attached = False
            self.lib.emu_detach()

    def __enter__(self) -> CardControl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, name: str, *args: Any) -> Any:
        if not self.attached:
            raise EmulatorError(f"card control of {self.path} is closed")
        return getattr(self.lib, name)(*args)

    # -- EmulatorControl: the pass and faults ------------------------------------------------------
    def start_pass(self, iteration: int) -> None:
        """Pass ``iteration`` starts now: pass time restarts at 0 and that pass's faults are armed.
        The disturbance belongs to the task: from its start iteration on it acts from here to
        ``end_pass``, not during the reset moves between passes."""
        self._call("emu_start_pass", iteration)

    def end_pass(self) -> None:
        """The pass has ended: no disturbance until the next start, its unfired faults never fire."""
        self._call("emu_end_pass")

    def place(self, q: tuple[float, ...], qdot: tuple[float, ...]) -> bool:
        """No ideal reset: a card-driven arm is moved to the start by its servos, as on the robot."""
        return False


    def schedule(self, fault: CardFault) -> None:
        if self._call("emu_schedule_fault", FAULT_KINDS[fault.kind], fault.iteration, fault.time, fault.axis,
                      fault.counts) != 0:
            raise EmulatorError(f"cannot schedule {fault} (at most 8 faults)")

    def set_cards(self, n: int) -> None:
        self._call("emu_set_cards", n)

    def set_alarm(self, axis: int, on: bool) -> None:
        self._call("emu_set_alarm", axis, int(on))

    def glitch(self, axis: int, counts: int) -> None:
        self._call("emu_glitch", axis, counts)

    # -- inspection --------------------------------------------------------------------------------
    def lockstep(self) -> bool:
        return bool(self._call("emu_lockstep"))

    def time(self) -> float:
        return self._call("emu_time")

    def plant_failed(self) -> bool:
        return bool(self._call("emu_plant_failed"))

    def pulse_rate(self, axis: int) -> float:
        return self._call("emu_pulse_rate", axis)

    def servo_level(self, axis: int) -> int:
        """The SEVON output level of a card axis (kept while the card is closed)."""
        return self._call("emu_sevon", axis)

    def drive_on(self, axis: int) -> bool:
        """Whether the drive behind a card axis is powered (SEVON, relay and alarm allowing it)."""
        return bool(self._call("emu_drive_on", axis))

    def joint(self, j: int) -> tuple[float, float]:
        q, v = ctypes.c_double(), ctypes.c_double()
        if self._call("emu_joint", j, ctypes.byref(q), ctypes.byref(v)) != 0:
            raise EmulatorError(f"the emulated arm has no joint {j}")
        return q.value, v.value

    def relay(self) -> Relay:
        edge, opened, trips, gap = ctypes.c_double(), ctypes.c_double(), ctypes.c_long(), ctypes.c_double()
        closed = self._call("emu_relay", ctypes.byref(edge), ctypes.byref(opened), ctypes.byref(trips),
                            ctypes.byref(gap))
        return Relay(bool(closed), edge.value, opened.value, trips.value, gap.value)

    def lag(self) -> Lag:
        reads, late = ctypes.c_long(), ctypes.c_long()
        mean, worst, wake = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
        self._call("emu_lag", *(ctypes.byref(x) for x in (reads, late, mean, worst, wake)))
        return Lag(reads.value, late.value, mean.value, worst.value, wake.value)

    def calls(self, function: str) -> int:
        count = self._call("emu_calls", function.encode())
        if count < 0:
            raise EmulatorError(f"the emulated library has no function {function}")
        return count

    def last_args(self, function: str, n: int) -> list[float]:
        out = (ctypes.c_double * n)()
        if self._call("emu_last_args", function.encode(), out, n) != 0:
            raise EmulatorError(f"the emulated library has no function {function}")
        return list(out)

    def api_errors(self) -> int:
        return self._call("emu_errors")

    def last_error(self) -> str:
        return (self._call("emu_last_error") or b"").decode()
