"""The config's side of a run's plots (railc_hil.report.run_plots), for `run`, `compare` and
`plot`: the disturbance onset (the joints, their units and the command mode are the run
descriptor's, in the store)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from railc_hil.app.assemble import make_disturbance
from railc_hil.app.config import Config, ConfigError, parse_config
from railc_hil.data.store import Store
from railc_hil.report.run_plots import PlotSpec

log = logging.getLogger(__name__)


def plot_spec(config: Config) -> PlotSpec:
    """The first pass an emulated plant's disturbance acts in, its earliest term's (none without a
    [plant]: real drives)."""
    d = make_disturbance(config.plant.disturbance) if config.plant is not None else None
    return PlotSpec(min(term.start_iteration for term in d.terms) if d is not None else None)


def ensure_plots_dir(folder: Path) -> None:
    """Before anything runs: a plots folder that cannot be made or written is a config error
    (one line, exit 2, nothing stored), not a traceback after the passes are stored."""
    if folder.exists() and not folder.is_dir():
        raise ConfigError([f"output.plots_dir = {folder}: is a file, not a folder"])
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError([f"output.plots_dir = {folder}: cannot be made ({exc.strerror})"]) from exc
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError([f"output.plots_dir = {folder}: not writable"])


def stored_config(store: Store, run_id: int, config_file: Path, fallback: Config) -> Config:
    """The config run ``run_id`` was started with (its paths taken from ``config_file``'s folder);
    ``fallback`` if this railc-hil can no longer read it."""
    try:
        return parse_config(store.config_toml(run_id), f"run {run_id}'s config", config_file.parent)
    except ConfigError as exc:
        log.warning("plot: run %d's stored config does not parse any more (%s); using %s", run_id, exc.lines[0],
                    config_file)
        return fallback
