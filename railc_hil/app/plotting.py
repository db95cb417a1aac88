"""The config's side of a run's plots (railc_hil.report.run_plots), for `run`, `compare` and
`plot`: the disturbance onset and the command limit (the joints, their units and the command
mode are the run descriptor's, in the store)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from railc_hil.app.assemble import create_backend, emulator_control, make_disturbance
from railc_hil.app.config import Config, ConfigError, parse_config
from railc_hil.data.store import Store
from railc_hil.report.run_plots import PlotSpec

log = logging.getLogger(__name__)


def plot_spec(config: Config, emulated: bool) -> PlotSpec:
    """The first pass the plant's disturbance acted in (its earliest term's), as the plant did it:
    the config's plant (a file without [plant] has the default one, whose disturbance is on), and
    only where an emulator was told each pass's index (``emulated``: the in-process sim, or one
    behind the wire with its control channel). An emulator without that channel never switches
    its disturbance on; real drives have none. The command limit is the config's
    ``limits.command``, what the loop clamped the run's commands to (the run's own stored config
    for `plot`)."""
    d = make_disturbance(config.plant.disturbance) if emulated else None
    onset = min(term.start_iteration for term in d.terms) if d is not None else None
    return PlotSpec(onset, tuple(config.limits.command))


def ensure_plots_dir(folder: Path) -> None:
    """Before anything runs: a plots folder that could not be made or written is a config error
    (one line, exit 2, nothing stored), not a traceback after the passes are stored. Nothing is
    made here: the plots make their folder when drawn, so a run refused later (a store path that
    is a device: its plots' default is beside it, /dev/plots) leaves nothing behind."""
    if folder.exists() and not folder.is_dir():
        raise ConfigError([f"output.plots_dir = {folder}: is a file, not a folder"])
    existing = next(p for p in (folder, *folder.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise ConfigError([f"output.plots_dir = {folder}: cannot be made ({existing} is a file, not a folder)"])
    if not os.access(existing, os.W_OK | os.X_OK):
        why = "not writable" if existing == folder else f"cannot be made ({existing} is not writable)"
        raise ConfigError([f"output.plots_dir = {folder}: {why}"])


def backend_emulated(config: Config) -> bool:
    """Whether an emulator knew the passes behind the configured backend, which a stored run does
    not record: the backend object is created and dropped, never opened (no bus, no port, no
    motion), and so is the client of an emulator's control channel. False if the backend cannot
    be created."""
    try:
        axes = create_backend(config)
    except Exception as exc:  # a backend's own failure to be created: only the onset's marker is at stake
        log.warning("plot: the backend cannot be created (%s); the disturbance's onset is not marked", exc)
        return False
    return axes.emulator is not None or emulator_control(config) is not None


def stored_config(store: Store, run_id: int, config_file: Path, fallback: Config) -> Config:
    """The config run ``run_id`` was started with (its paths taken from ``config_file``'s folder);
    ``fallback`` if this railc-hil can no longer read it."""
    try:
        return parse_config(store.config_toml(run_id), f"run {run_id}'s config", config_file.parent)
    except ConfigError as exc:
        log.warning("plot: run %d's stored config does not parse any more (%s); using %s", run_id, exc.lines[0],
                    config_file)
        return fallback
