"""Process set-up for a real-time pass: FIFO scheduling, CPU affinity, locked memory, timer slack.

Each is a config value, and failing to get one is a logged warning, not an error (as in
ros2_control): a development PC without rtprio still runs, only with worse timing, and the
stored timing statistics show it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os

log = logging.getLogger(__name__)

PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE = 1, 2


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def lower_timer_slack(nanoseconds: int = 1) -> bool:
    """The kernel's default 50 us slack would make every sleep up to 50 us late."""
    if _libc().prctl(PR_SET_TIMERSLACK, nanoseconds, 0, 0, 0) != 0:
        log.warning("could not lower the timer slack: %s", os.strerror(ctypes.get_errno()))
        return False
    return True


def set_fifo_priority(priority: int) -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        log.warning("could not get SCHED_FIFO priority %d (%s); running with normal scheduling", priority, exc)
        return False
    return True


def pin_to_cpu(cpu: int) -> bool:
    try:
        os.sched_setaffinity(0, {cpu})
    except (OSError, AttributeError) as exc:
        log.warning("could not pin to CPU %d: %s", cpu, exc)
        return False
    return True


def lock_memory() -> bool:
    """Page faults in the loop cost milliseconds; mlockall keeps every page resident."""
    if _libc().mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        log.warning("could not lock memory (mlockall): %s", os.strerror(ctypes.get_errno()))
        return False
    return True


def prepare_process(priority: int, cpu: int, lock: bool) -> dict[str, bool]:
    """Apply what the config asks for; report what was obtained (stored with the run's log)."""
    got = {"timer_slack": lower_timer_slack()}
    if priority > 0:
        got["fifo"] = set_fifo_priority(priority)
    if cpu >= 0:
        got["affinity"] = pin_to_cpu(cpu)
    if lock:
        got["mlockall"] = lock_memory()
    return got
