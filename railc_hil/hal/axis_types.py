"""The axis interface's flags and lifecycle errors, re-exported by railc_hil.hal.axes.

Kept apart from axes.py because mypyc compiles axes.py (railc_hil/compiled.py) and compiles
neither IntFlag nor RuntimeError subclasses; here they stay ordinary Python classes, the same
objects in the compiled and the interpreted build.
"""

from __future__ import annotations

from enum import IntFlag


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


class BackendUnavailable(RuntimeError):
    """open() failed: the port, bus or drives cannot be reached or brought up. Its own exit
    status (railc_hil/app/exit_codes.py), because unlike bad input it may clear by itself."""


class LifecycleError(RuntimeError):
    """A call out of lifecycle order (e.g. write before enable)."""
