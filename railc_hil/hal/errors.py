"""The error contract between the backends and the session.

``BackendError``: a backend cannot be made as configured (unknown name, bad options, a library
or map that does not load); raised by a backend's ``create(config)``, before any run is recorded.

``AxisError``: the axes failed while in use, from ``open()`` on. Drivers raise nothing else
after creation (a library's own exceptions are wrapped where they are caught), so the session
can tell a fault of the plant or its wiring (an AxisError: disable, store the pass as aborted
with the message as its reason) from a bug (anything else: disable just the same, then log it
with its traceback). AxisError is a BackendError, so a failure at open or enable, before the
first pass, still ends the command line with one line naming it.
"""

from __future__ import annotations


class BackendError(RuntimeError):
    """A backend cannot be made as configured; the message names the config key."""


class AxisError(BackendError):
    """The axes failed while in use; the message is the reason stored with the aborted pass."""


class CommunicationLost(AxisError):
    """No answer, or no way to send: a port or bus that is gone, replies that do not come or
    do not check, a heartbeat lost (also a plant emulator's side channel that does not answer)."""


class DriveFault(AxisError):
    """The drive answers and reports a fault, or refuses to be enabled."""


class DriveMismatch(AxisError):
    """The device answers but is not the drive the configuration describes: another profile, a
    mode it lacks, a setting it does not accept or does not read back, conversion factors that
    cannot be used."""
