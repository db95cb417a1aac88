"""`railc-hil sweep`: one configuration run over many scenarios, on local processes or a Dask cluster.

    railc-hil sweep --config F --set learning.alpha=0.4,0.8,1.2 \\
        --set plant.scenario.mass_scale=[0.8,0.8,0.8],[1.2,1.2,1.2] [--iterations N] [--workers K]
    railc-hil sweep --config F --set learning.alpha=0.4..1.2 --samples 20 [--seed S] [--scheduler tcp://H:P]

``--set KEY=VALUES``, the grid and the ranges: railc_hil/sweep_spec.py. Every scenario is
validated before any runs; a bad one is one line naming the key, exit 2.

Scenarios run on ``--workers`` local processes (default: one per core), or on an existing Dask
distributed cluster (``--scheduler``, the optional extra ``sweep``), whose workers need this
package and any file the config names. A scenario is a function of its config alone (stepped
clock, seeded scenario, deterministic plant), so its result does not depend on where it ran;
the results come back in scenario order and are stored in that order, each as one run of the
sweep (the sweep's base config and the run's swept values beside it, the per-pass summaries
and profiles as a normal run has them, no full-rate signals). Then a table and a heat map of
each joint's final error (max |e_j| of the last pass) against the swept values.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TextIO

from railc_hil.app import background_plots
from railc_hil.app.assemble import create_backend, make_law, make_reference, make_session
from railc_hil.app.config import DEFAULT_CONFIG, Config, ConfigError, load_config
from railc_hil.app.plotting import ensure_plots_dir
from railc_hil.app.refit import learning_hook, model_refit
from railc_hil.app.run_descriptor import describe_run
from railc_hil.app.sweep_spec import SweepError, format_value, parse_assignment, scenario_config, scenarios, shown
from railc_hil.control.trajectory import TrajectoryError
from railc_hil.data.descriptor import RunDescriptor
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.store import Store, StoredProfile
from railc_hil.hal.registry import BackendError

EXIT_USAGE = 2


def check_runnable(config: Config, overrides: dict[str, Any], checked: dict[str, int]) -> None:
    """What a worker would trip over, found before anything runs: the reference, the law's
    parameters, the backend (the in-process emulator on a stepped clock: a sweep must not drive
    hardware from K processes at once, nor wait real time). Each check runs once per distinct
    content of the config sections it reads (``checked`` remembers them): building a reference
    and a backend per scenario would otherwise be the sweep's longest serial part."""
    if config.backend.name != "sim" or config.clock.kind != "stepped":
        raise SweepError(f"sweep: needs backend.name = 'sim' and clock.kind = 'stepped', the config has "
                         f"{config.backend.name!r} and {config.clock.kind!r}")

    def once(sections: set[str], check: Callable[[], int]) -> int:
        key = config.model_dump_json(include=sections)
        if key not in checked:
            checked[key] = check()
        return checked[key]

    try:
        n_samples = once({"timing", "reference"}, lambda: make_reference(config).n_samples)
        once({"timing", "gains", "schedule", "learning"}, lambda: make_law(config, n_samples).iteration)
        once({"timing", "backend", "plant"}, lambda: create_backend(config).n_axes)
    except ConfigError as exc:
        raise SweepError(f"--set {shown(overrides)}: {exc.lines[0]}") from exc
    except (TrajectoryError, BackendError, ValueError) as exc:
        raise SweepError(f"--set {shown(overrides)}: {exc}") from exc


# -- running a scenario (in a worker) ------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    index: int
    config: Config


@dataclass(frozen=True)
class ScenarioResult:
    """What the store keeps of one scenario's run: its descriptor, each pass's summary with the
    profile learned from it (None for an aborted pass), and the run's outcome."""

    index: int
    descriptor: RunDescriptor
    passes: list[tuple[IterationSummary, StoredProfile | None]]
    status: str
    reason: str | None

    @property
    def final_error(self) -> list[float] | None:
        """max |e_j| of the last pass, if it completed."""
        last = self.passes[-1][0] if self.passes else None
        return list(last.max_abs_error) if last is not None and last.status == "completed" else None


def run_scenario(task: Task) -> ScenarioResult:
    """One scenario's passes through the session and loop of `railc-hil run`, without a store
    (the parent process stores): with each completed pass, the profile the session learned
    from it, as it would have committed it."""
    config = task.config
    reference = make_reference(config)
    law = make_law(config, reference.n_samples)
    passes: list[tuple[IterationSummary, StoredProfile | None]] = []

    def on_pass(summary: IterationSummary, signals: object) -> None:
        passes.append((summary, None))

    def on_profile(profile: StoredProfile) -> None:  # after its pass's on_pass
        passes[-1] = (passes[-1][0], profile)

    session = make_session(config, reference, law, on_pass=on_pass,
                           on_learned=learning_hook(model_refit(config, reference), law, None), on_profile=on_profile)
    descriptor = describe_run(config, reference, law, session.axes.command_mode)
    session.run(config.run.iterations)
    status, reason = session.outcome()
    return ScenarioResult(task.index, descriptor, passes, status, reason)


# -- executors ----------------------------------------------------------------------------------


def run_local(tasks: list[Task], workers: int) -> Iterator[ScenarioResult]:
    """Results in task order from ``workers`` local processes."""
    with ProcessPoolExecutor(max_workers=workers) as pool:
        yield from pool.map(run_scenario, tasks)


def run_dask(tasks: list[Task], scheduler: str) -> Iterator[ScenarioResult]:
    """Results in task order from the Dask cluster at ``scheduler``; connects at once, so an
    unreachable scheduler fails before the sweep is recorded."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise SweepError("--scheduler needs Dask: pip install 'railc-hil[sweep]'") from exc
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise SweepError(f"--scheduler {scheduler}: cannot connect ({exc})") from exc
    return _gathered(client, tasks)


def _gathered(client: Any, tasks: list[Task]) -> Iterator[ScenarioResult]:
    with client:
        futures = client.map(run_scenario, tasks, pure=False)
        for future in futures:
            yield future.result()
            future.release()


# -- storing and reporting ----------------------------------------------------------------------


def record(store: Store, sweep_id: int, base_text: str, overrides: dict[str, Any], result: ScenarioResult) -> int:
    """One scenario as a run of the sweep, committed pass by pass as `railc-hil run` commits."""
    run_id = store.create_run(result.descriptor, base_text, sweep_id=sweep_id, overrides=overrides)
    for summary, learned in result.passes:
        store.commit_iteration(run_id, summary, None if learned is None else replace(learned, run_id=run_id))
    store.set_run_status(run_id, result.status, result.reason)
    return run_id


@dataclass(frozen=True)
class Row:
    run_id: int
    overrides: dict[str, Any]
    result: ScenarioResult

    @property
    def final_error(self) -> list[float] | None:
        return self.result.final_error


def table_header(keys: list[str], descriptor: RunDescriptor) -> list[str]:
    """The columns: the run, its swept values, its outcome, then each joint's final error by name."""
    return ["run", *keys, "status", "passes",
            *(f"final max|e| {n} [{u}]" for n, u in zip(descriptor.joint_names, descriptor.position_units))]


def table_cells(row: Row) -> list[str]:
    error = row.result.final_error
    errors = [f"{e:.3e}" for e in error] if error is not None else ["-"] * row.result.descriptor.n_joints
    return [str(row.run_id), *(format_value(v) for v in row.overrides.values()), row.result.status,
            str(len(row.result.passes)), *errors]


def print_row(cells: list[str], widths: list[int], out: TextIO) -> None:
    print("  ".join(c.rjust(w) for c, w in zip(cells, widths)), file=out, flush=True)


def write_csv(path: Path, keys: list[str], rows: list[Row]) -> Path:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(table_header(keys, rows[0].result.descriptor))
        writer.writerows(table_cells(r) for r in rows)
    return path


def draw_map(rows: list[Row], keys: list[str], grid: dict[str, list] | None, path: Path, title: str,
             in_background: bool) -> str:
    """The heat map at ``path``, by a process of its own (app/sweep_plot.py) unless asked to wait;
    how the table line names it."""
    d = rows[0].result.descriptor
    joints = list(zip(d.joint_names, d.position_units))
    if not in_background:
        from railc_hil.app.sweep_plot import final_error_map

        return str(final_error_map(rows, keys, grid, path, title, joints))
    job = {"points": [{"overrides": r.overrides, "final_error": r.final_error} for r in rows], "keys": keys,
           "grid": grid, "path": str(path), "title": title, "joints": joints}
    pid = background_plots.spawn("railc_hil.app.sweep_plot", job, path.with_name(background_plots.LOG_NAME))
    return f"{path} (drawn in the background by process {pid})"


def sweep(config_path: Path, assignment_texts: list[str], iterations: int | None, samples: int | None, seed: int,
          workers: int | None, scheduler: str | None, out: TextIO | None = None,
          plots_in_background: bool = True) -> tuple[int, list[Row]]:
    """The whole sweep: scenarios, validation, execution, store, table (on ``out``, default
    stdout), heat map (drawn by a process of its own unless ``plots_in_background`` is False)."""
    out = out or sys.stdout
    if samples is not None and samples < 1:
        raise SweepError(f"--samples: must be >= 1, got {samples}")
    if workers is not None and workers < 1:
        raise SweepError(f"--workers: must be >= 1, got {workers}")
    base_text = config_path.read_text()
    base = load_config(config_path)
    if base.output.plots:
        ensure_plots_dir(base.output.plots_dir)  # before any scenario runs
    if iterations is not None:
        if iterations < 1:
            raise SweepError(f"--iterations: must be >= 1, got {iterations}")
        base = base.model_copy(update={"run": base.run.model_copy(update={"iterations": iterations})})
    assignments = [parse_assignment(t) for t in assignment_texts]
    keys = [a.key for a in assignments]
    if len(set(keys)) != len(keys):
        raise SweepError(f"--set {next(k for k in keys if keys.count(k) > 1)}: given twice")
    dump = base.model_dump()
    values = scenarios(assignments, samples, seed)
    tasks, checked = [], {}
    for index, overrides in enumerate(values):
        config = scenario_config(dump, overrides)
        check_runnable(config, overrides, checked)
        tasks.append(Task(index, config))
    executor: Iterable[ScenarioResult] = (run_dask(tasks, scheduler) if scheduler is not None
                                          else run_local(tasks, workers or os.cpu_count() or 1))
    spec = {"set": assignment_texts, "samples": samples, "seed": seed, "iterations": base.run.iterations}
    where = scheduler or f"{workers or os.cpu_count()} local processes"
    rows: list[Row] = []
    with Store(base.store.path) as store:
        sweep_id = store.create_sweep(base_text, spec)
        print(f"sweep {sweep_id}: {len(tasks)} scenario(s) of {base.run.iterations} passes on {where}; "
              f"store {base.store.path}", file=out)
        widths: list[int] = []
        for task, result in zip(tasks, executor):
            run_id = record(store, sweep_id, base_text, values[task.index], result)
            rows.append(Row(run_id, values[task.index], result))
            if not widths:  # the header once the first run says what its joints are
                header = table_header(keys, result.descriptor)
                widths = [max(len(h), 9) for h in header]
                print_row(header, widths, out)
            print_row(table_cells(rows[-1]), widths, out)
    if base.output.plots:
        folder = base.output.plots_dir / f"sweep-{sweep_id}"
        folder.mkdir(parents=True, exist_ok=True)
        grid = None if samples is not None else {a.key: list(a.values) for a in assignments}
        table = write_csv(folder / "sweep.csv", keys, rows)
        drawn = draw_map(rows, keys, grid, folder / "final-error.png", f"sweep {sweep_id}: max |e_j| of the last pass",
                         plots_in_background)
        print(f"table and heat map: {table}, {drawn}", file=out)
    return sweep_id, rows


def cmd_sweep(args: argparse.Namespace) -> int:
    try:
        sweep(args.config or DEFAULT_CONFIG, args.set, args.iterations, args.samples, args.seed, args.workers,
              args.scheduler, plots_in_background=not args.wait_for_plots)
    except SweepError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return 0
