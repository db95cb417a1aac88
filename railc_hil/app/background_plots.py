"""A run's plots drawn by a process of its own, so `railc-hil run` returns once its passes are
stored: matplotlib's import and five figures cost several times the 16 passes of the main job.

The figures are drawn from the store alone (railc_hil.report.run_plots), as `railc-hil plot`
draws them, each written under a temporary name and renamed into place: a reader finds the old
figure or the new one. The drawing process is in a session of its own (a Ctrl-C at the
terminal after `run` returned does not cut it short); what it prints goes to ``plots.log`` in the
run's folder, which it removes when it has drawn everything without a word. It runs at nice 10.

    python -m railc_hil.app.background_plots '{"store": ..., "run": N, "plots_dir": ..., "spec": ...}'
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

from railc_hil.data.store import Store, StoreError
from railc_hil.report.run_plots import PlotSpec, RunFigures, plan_figures, plot_run

LOG_NAME = "plots.log"
# Figures are not urgent: a run or a daemon's loop started right after (another config, the next
# test) keeps its CPU, the figures take what is left.
NICENESS = 10


def start(store_path: Path, run_id: int, plots_dir: Path, spec: PlotSpec) -> tuple[int, RunFigures]:
    """Start drawing run ``run_id``'s figures; (the drawing process's PID, the figures it draws)."""
    with Store(store_path, read_only=True) as store:
        figures = plan_figures(store, run_id, plots_dir, spec)
    figures.folder.mkdir(parents=True, exist_ok=True)
    job = {"store": str(store_path), "run": run_id, "plots_dir": str(plots_dir), "spec": asdict(spec)}
    return spawn(__name__, job, figures.folder / LOG_NAME), figures


def spawn(module: str, job: dict, log_path: Path) -> int:
    """``python -m module JOB`` in a session of its own, its output in ``log_path`` (which the job
    removes when it stays empty: ``done``); the process's PID. The sweep's heat map is drawn so too."""
    text = json.dumps({**job, "log": str(log_path)})
    with open(log_path, "w") as log:
        child = subprocess.Popen([sys.executable, "-m", module, text], stdin=subprocess.DEVNULL, stdout=log,
                                 stderr=subprocess.STDOUT, start_new_session=True, close_fds=True)
    return child.pid


def begin(argv: list[str]) -> dict:
    """The job a drawing process was started with, at nice NICENESS."""
    os.nice(NICENESS)
    return json.loads(argv[0])


def done(job: dict) -> int:
    """Everything drawn: the log goes if nothing was said in it."""
    sys.stdout.flush()
    log = Path(job["log"])
    if log.exists() and log.stat().st_size == 0:
        log.unlink()
    return 0


def main(argv: list[str]) -> int:
    job = begin(argv)
    spec = PlotSpec.from_json(job["spec"])
    try:
        with Store(Path(job["store"]), read_only=True) as store:
            plot_run(store, job["run"], Path(job["plots_dir"]), spec)
    except (StoreError, OSError) as exc:  # a damaged store, a full disk: one line in plots.log, as the CLI says it
        print(f"error: {exc}; `railc-hil plot {job['run']}` draws them again")
        return 1
    return done(job)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
