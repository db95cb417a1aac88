"""The Leadshine DMC2610 vendor library (DMC2610.dll) through ctypes.

Every function the driver calls is declared here with the vendor header's types, so ctypes
converts arguments and results exactly (an undeclared function would take and return C ints,
and a double passed as an int is silently garbage). Only declared functions are reachable:
``Dmc2610Library`` exposes nothing else.

Types of the vendor header: WORD = unsigned 16 bits, ``long`` = 32 bits (the DLL is Windows
code, where long is 32 bits even on 64-bit Windows), double, int. The calling convention is
__stdcall for the vendor's DLL (ctypes.WinDLL) and cdecl for a library built with gcc on
Linux, such as the emulator in sim_backend (ctypes.CDLL).
"""

from __future__ import annotations

import ctypes
import os
from typing import Any, Literal

from railc_hil.hal.registry import BackendError

WORD = ctypes.c_uint16
LONG = ctypes.c_int32  # the header's long
AXES_PER_CARD = 6
ALM_BIT = 1 << 11  # d2610_axis_io_status: the servo alarm input (ALM)
MOVING = 0  # d2610_check_done: 0 while pulses are output, 1 when the axis is done

CallingConvention = Literal["cdecl", "stdcall"]

# name -> (restype, argtypes), in the vendor header's order
SIGNATURES: dict[str, tuple[Any, tuple[Any, ...]]] = {
    "d2610_board_init": (WORD, ()),  # number of cards found, 0 = none
    "d2610_board_close": (None, ()),
    "d2610_write_SEVON_PIN": (None, (WORD, WORD)),  # (axis, level)
    "d2610_read_SEVON_PIN": (ctypes.c_int, (WORD,)),
    "d2610_read_inbit": (ctypes.c_int, (WORD, WORD)),  # (card, input bit 1..): 1 = signal present
    "d2610_write_outbit": (None, (WORD, WORD, WORD)),  # (card, output bit 1.., level)
    "d2610_decel_stop": (None, (WORD, ctypes.c_double)),  # (axis, Tdec s)
    "d2610_imd_stop": (None, (WORD,)),
    "d2610_emg_stop": (None, ()),  # every axis of every card, at once
    "d2610_get_position": (LONG, (WORD,)),  # command pulse counter
    "d2610_check_done": (WORD, (WORD,)),
    "d2610_axis_io_status": (WORD, (WORD,)),
    "d2610_variety_speed_range": (None, (WORD, WORD, ctypes.c_double)),  # (axis, enable, Max_Vel pps)
    "d2610_change_speed": (None, (WORD, ctypes.c_double)),  # (axis, pps >= 0)
    "d2610_set_profile": (None, (WORD, ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double)),
    "d2610_t_vmove": (None, (WORD, WORD)),  # (axis, dir: 0 negative, 1 positive)
    "d2610_get_encoder": (LONG, (WORD,)),
}


class Dmc2610Library:
    """The declared functions of one loaded library, as attributes (``lib.d2610_get_encoder``)."""

    def __init__(self, path: str, convention: CallingConvention) -> None:
        loader = ctypes.CDLL if convention == "cdecl" else getattr(ctypes, "WinDLL", None)
        if loader is None:
            raise BackendError(
                "backend.options.calling_convention: 'stdcall' loads the vendor's DMC2610.dll through "
                f"ctypes.WinDLL, which exists only on Windows (this is {os.name}); use 'cdecl' for a gcc-built library"
            )
        try:
            handle = loader(path)
        except OSError as exc:
            raise BackendError(f"backend.options.library: cannot load {path!r}: {exc}") from exc
        for name, (restype, argtypes) in SIGNATURES.items():
            try:
                function = getattr(handle, name)
            except AttributeError:
                raise BackendError(
                    f"backend.options.library: {path!r} has no function {name}: not a DMC2610 library"
                ) from None
            function.restype = restype
            function.argtypes = argtypes
            setattr(self, name, function)
        self.path = path
