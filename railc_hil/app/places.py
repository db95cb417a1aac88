"""Where railc-hil keeps what it writes when a config names no place: Linux's places for a
program's state, so an installed wheel works from any folder and a copied config never writes
beside itself into /etc.

    $STATE_DIRECTORY            systemd's StateDirectory= (the unit's /var/lib/railc-hil)
    $XDG_STATE_HOME/railc-hil   a user's session (the XDG base directory specification)
    ~/.local/state/railc-hil    its default

The store defaults to ``railc-hil.sqlite`` there and the plots to ``plots/`` beside the store. A
path in a config may start with ``{state}/`` to be taken from the same folder (the emulators'
sockets and pseudo-terminals in the shipped HIL configs).
"""

from __future__ import annotations

import os
from pathlib import Path

APP = "railc-hil"
STATE = "{state}"  # a config path's prefix for the state directory
STORE_NAME = "railc-hil.sqlite"
PLOTS_NAME = "plots"


class NoStateDirectory(ValueError):
    """Neither variable is set and the home folder is unknown; the message says what to set."""


def state_dir() -> Path:
    """The state directory (see the module's docstring); never created here: the store makes
    its folder when it creates itself, a read-only command refuses a store that is not there."""
    systemd = os.environ.get("STATE_DIRECTORY", "")
    if systemd:
        return Path(systemd.split(":")[0])  # StateDirectory= with several names: the first
    xdg = os.environ.get("XDG_STATE_HOME", "")
    if xdg and Path(xdg).is_absolute():  # the specification: a relative value is ignored
        return Path(xdg) / APP
    try:
        return Path.home() / ".local" / "state" / APP
    except RuntimeError as exc:  # no $HOME and no password entry
        raise NoStateDirectory(f"no state directory: set STATE_DIRECTORY or XDG_STATE_HOME ({exc})") from exc


def default_store() -> Path:
    return state_dir() / STORE_NAME


def plots_beside(store: Path) -> Path:
    """The plots' default folder: ``plots/`` beside the store, so an overlay that moves its store
    takes its plots along."""
    return Path(store).parent / PLOTS_NAME


def from_state(path: Path) -> Path | None:
    """``path`` in the state directory when it starts with ``{state}``, else None."""
    parts = path.parts
    if not parts or parts[0] != STATE:
        return None
    return state_dir().joinpath(*parts[1:])
