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


class ExitCode(IntEnum):
    """Standard library only: the CLI's parser imports this before anything else."""

    OK = 0
    UNSTABLE = 1  # gain-bound; also Python's own status for an uncaught exception (a bug, with a traceback)
    USAGE = 2
    ABORTED = 3  # railc_hil.runtime.session.EXIT_ABORTED, which the unit file names (tests keep them equal)
    UNREACHABLE = 4
    INTERRUPTED = 130  # 128 + SIGINT, the shell's convention
    PIPE = 141  # 128 + SIGPIPE: stdout closed early (`railc-hil runs | head`)


MEANING: dict[ExitCode, str] = {
    ExitCode.OK: "done: every requested pass completed, or stopped by SIGTERM / SIGINT after the run started "
                 "(the pass in flight is stored as interrupted)",
    ExitCode.UNSTABLE: "`gain-bound`: the configured gains make the sampled loop unstable somewhere in the box of "
                       "`[model] mass_uncertainty`; for any other command an internal error (a traceback was "
                       "printed): please report it",
    ExitCode.USAGE: "bad input: a command-line argument, the config, the reference, a profile, the store file or "
                    "an output path; one line per problem names it; nothing was stored or moved",
    ExitCode.ABORTED: "a pass was aborted by a fault (safety trip, lost feedback, failed reset, drive error), "
                      "or the law's update failed in two passes in a row (a failed update keeps the pass and the "
                      "profile it ran, halves the learning gain and says why in the pass's `guard`); the run and "
                      "its completed passes are stored, `run --resume RUN` continues. Exit 2 never follows motion",
    ExitCode.UNREACHABLE: "what the command connects to could not be reached: the backend (serial port, CAN "
                          "channel, drives that do not answer or are not ready; the run is stored as aborted), or "
                          "for fetch-profile the robot",
    ExitCode.INTERRUPTED: "Ctrl-C (SIGINT) during start-up, before the run's signal handling began; no drive "
                          "was enabled",
    ExitCode.PIPE: "stdout was closed early (`railc-hil runs | head`); nothing more is printed",
}


def readme_table() -> str:
    """The Markdown table README.md carries."""
    rows = ["| status | meaning |", "|---|---|"]
    rows += [f"| {int(code)} | {MEANING[code]} |" for code in ExitCode]
    return "\n".join(rows)
