"""Which process a run belongs to, so a run left 'running' by a killed one can be told apart from
a run that another process is still making.

A pid alone is not enough: after a reboot, or once the pid is reused, some other process has it.
So a run records the pid, the kernel's boot id (/proc/sys/kernel/random/boot_id, new at every
boot) and the process's start time in clock ticks after boot (field 22 of /proc/PID/stat). The
run's process is alive only if all three still match. Where /proc is missing (not Linux) the
owner is unknown and nothing is ever declared dead.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

BOOT_ID = Path("/proc/sys/kernel/random/boot_id")


@dataclass(frozen=True)
class Owner:
    pid: int | None
    boot_id: str | None
    started: int | None  # clock ticks after boot


def _boot_id() -> str | None:
    try:
        return BOOT_ID.read_text().strip() or None
    except OSError:
        return None


def _start_ticks(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # comm (field 2) is in parentheses and may itself hold spaces or ')': split after the last ')'
    fields = stat[stat.rindex(")") + 2:].split()
    return int(fields[19])  # field 22 overall; fields[0] here is field 3


def current() -> Owner:
    pid = os.getpid()
    return Owner(pid, _boot_id(), _start_ticks(pid))


def is_gone(owner: Owner) -> bool:
    """True only when it is certain that the owner process no longer runs."""
    boot = _boot_id()
    if owner.pid is None or owner.boot_id is None or boot is None:
        return False
    if owner.boot_id != boot:
        return True  # the machine restarted since
    if owner.started is None:
        return False
    started = _start_ticks(owner.pid)
    return started is None or started != owner.started
