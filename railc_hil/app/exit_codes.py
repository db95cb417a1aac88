"""Every exit status of ``railc-hil``, in one table, and which error gets which.

A supervisor (systemd, a script, CI) acts on the status alone, so each cause that calls for a
different reaction has its own: bad input is fixed by editing the command or the config and
retrying is pointless (2); a drive that tripped needs a person (3, which the unit file keeps
systemd from restarting); drives, a bus or a robot that cannot be reached may come back, so
systemd or a script may retry (4); an operator's Ctrl-C before the run started is not a failure of the run (130).
README.md lists this table; tests/test_exit_codes.py keeps the two the same.
"""

from __future__ import annotations

from enum import IntEnum

from railc_hil.runtime.session import EXIT_ABORTED


class ExitCode(IntEnum):
    OK = 0
    BUG = 1  # an uncaught exception: Python's own status, with its traceback
    USAGE = 2
    ABORTED = EXIT_ABORTED
    UNREACHABLE = 4
    INTERRUPTED = 130  # 128 + SIGINT, the shell's convention


MEANING: dict[ExitCode, str] = {
    ExitCode.OK: "done: every requested pass completed, or stopped by SIGTERM / SIGINT after the run started "
                 "(the pass in flight is stored as interrupted)",
    ExitCode.BUG: "an internal error (a traceback was printed): please report it",
    ExitCode.USAGE: "bad input: a command-line argument, the config, the reference, a profile, the store file or "
                    "an output path; one line per problem names it; nothing was stored or moved",
    ExitCode.ABORTED: "a pass was aborted by a fault (safety trip, lost feedback, failed reset, drive error); "
                      "the run and its completed passes are stored, `run --resume RUN` continues",
    ExitCode.UNREACHABLE: "what the command connects to could not be reached: the backend (serial port, CAN "
                          "channel, drives that do not answer or are not ready; the run is stored as aborted), or "
                          "for fetch-profile the robot",
    ExitCode.INTERRUPTED: "Ctrl-C (SIGINT) during start-up, before the run's signal handling began; no drive "
                          "was enabled",
}


def readme_table() -> str:
    """The Markdown table README.md carries."""
    rows = ["| status | meaning |", "|---|---|"]
    rows += [f"| {int(code)} | {MEANING[code]} |" for code in ExitCode]
    return "\n".join(rows)
