"""A stored run's plots, drawn from the store alone: the same figures after `railc-hil run` and
from `railc-hil plot RUN` later (or on another machine with a copy of the store).

Each store gets a folder of its own under the plots folder, named after the store's file and a
hash of its absolute path, so two stores (two configs, a copy from the robot) never overwrite
each other's ``run-1``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from railc_hil.data.metrics import IterationSummary
from railc_hil.data.states import PassStatus
from railc_hil.data.store import Store, StoreError
from railc_hil.report import table1


@dataclass(frozen=True)
class PlotSpec:
    """What the figures need beyond the store (whose run descriptor names the joints, their
    units and the command mode): the pass the plant's disturbance starts at (None: none) and the
    actuator limit per joint the run's commands were clamped to, in the command's units (its
    config's ``limits.command``; None: not known, no limit drawn)."""

    onset: int | None = None
    command_limit: tuple[float, ...] | None = None

    @classmethod
    def from_json(cls, data: dict) -> PlotSpec:
        """The spec from ``dataclasses.asdict``'s JSON (the background drawing process's job)."""
        limit = data.get("command_limit")
        return cls(data.get("onset"), None if limit is None else tuple(float(x) for x in limit))


def store_folder(plots_dir: Path, store_path: Path) -> Path:
    """``plots_dir/<store name>-<8 hex digits of its absolute path's SHA-256>``."""
    path = Path(store_path).absolute()
    return Path(plots_dir) / f"{path.stem}-{hashlib.sha256(str(path).encode()).hexdigest()[:8]}"


def default_passes(summaries: Sequence[IterationSummary], kept: Sequence[int], onset: int | None) -> list[int]:
    """The first and last pass whose signals are kept, and the first disturbed one between."""
    kept = sorted(set(kept))
    if not kept:
        return []
    chosen = {kept[0], kept[-1]}
    if onset is not None and (disturbed := [i for i in kept if i >= onset]):
        chosen.add(disturbed[0])
    return sorted(chosen)


@dataclass(frozen=True)
class RunFigures:
    """Which figures a run gets, decided from its summaries alone: `run` names them before the
    process that draws them (app/background_plots.py) has read a signal."""

    folder: Path
    passes: tuple[int, ...]  # q, |e|, the command and H of these
    learned: tuple[int, ...]  # those of them that completed (an aborted pass learned nothing)
    trend: bool  # some pass completed

    @property
    def paths(self) -> list[Path]:
        names = ((["max-error.png"] if self.trend else [])
                 + (["tracking.png", "error.png", "command.png"] if self.passes else []))
        return [self.folder / name for name in names + (["feedforward.png"] if self.learned else [])]


def plan_figures(store: Store, run_id: int, plots_dir: Path, spec: PlotSpec,
                 passes: Sequence[int] | None = None) -> RunFigures:
    """Run ``run_id``'s figures: max |e| per pass, and for ``passes`` (default:
    ``default_passes``) q against q_d, |e(t)|, the command against its limit and the H learned
    from them. A pass asked for whose signals the store no longer keeps is a StoreError naming
    the kept ones."""
    with store.snapshot():
        summaries = store.summaries(run_id)
        kept = store.signal_iterations(run_id)
    chosen = list(passes) if passes else default_passes(summaries, kept, spec.onset)
    if missing := [i for i in chosen if i not in kept]:
        have = f"passes {kept[0]}..{kept[-1]}" if kept else "no pass"
        raise StoreError(f"{store.path}: run {run_id} keeps full-rate signals of {have}, not of "
                         f"{', '.join(map(str, missing))} (store.signal_retention)")
    return RunFigures(store_folder(plots_dir, store.path) / f"run-{run_id}", tuple(chosen),
                      tuple(i for i in chosen if _completed(summaries, i)),
                      any(s.status == PassStatus.COMPLETED for s in summaries))


def plot_run(store: Store, run_id: int, plots_dir: Path, spec: PlotSpec,
             passes: Sequence[int] | None = None) -> list[Path]:
    """Write run ``run_id``'s figures (``plan_figures``) into its folder and return them."""
    from railc_hil.report import plots  # matplotlib: only where a figure is drawn

    figures = plan_figures(store, run_id, plots_dir, spec, passes)
    with store.snapshot():
        info = store.run_info(run_id)
        summaries = store.summaries(run_id)
        signals = {i: store.signals(run_id, i) for i in figures.passes}
        learned = {i: store.profile(run_id, i).feedforward for i in figures.learned}
    figures.folder.mkdir(parents=True, exist_ok=True)
    title = run_title(f"run {run_id}, {info.law}", info.sample_time, summaries)
    paths = iter(figures.paths)
    run = info.descriptor
    if figures.trend:
        plots.error_trend(summaries, next(paths), f"{title}: max |e| per pass", run, spec.onset)
    if signals:
        t = np.arange(info.n_samples) * info.sample_time
        q_d = next(iter(signals.values()))["q_d"]
        label = {i: f"pass {i}" + (" (disturbed)" if spec.onset is not None and i >= spec.onset else "")
                 + ("" if i in figures.learned else " (aborted)") for i in figures.passes}
        plots.tracking(t, q_d, {label[i]: s["q"] for i, s in signals.items()}, next(paths),
                       f"{title}: q against q_d", run)
        plots.error_in_time(t, {label[i]: s["e"] for i, s in signals.items()}, next(paths),
                            f"{title}: tracking error |e(t)|", run)
        plots.command(t, {label[i]: s["tau"] for i, s in signals.items()}, spec.command_limit, next(paths),
                      f"{title}: {run.command_mode or 'command'} u(t) against its limit", run)
        if learned:
            plots.feedforward(t, {f"after pass {i}": h for i, h in learned.items()}, next(paths),
                              f"{title}: learned feed-forward H(t)", run)
    return figures.paths


def plot_comparison(store: Store, run_ids: Sequence[int], plots_dir: Path, spec: PlotSpec) -> Path:
    """One overlay of the runs' max |e| per pass (``compare``), labelled by run and law, with the
    paper's Table I beside each law it printed (on its own arm only: report/table1.py); the
    joints as the first run's descriptor names them (the runs of one compare share a config)."""
    with store.snapshot():
        infos = [store.run_info(r) for r in run_ids]
        results = {f"run {i.id}, {i.law}": store.summaries(i.id) for i in infos}
    from railc_hil.report import plots

    printed = {label: (f"{info.law}, the paper's Table I", rows) for info, (label, summaries) in
               zip(infos, results.items()) if (rows := table1.printed(info.law, info.descriptor, len(summaries)))}
    folder = store_folder(plots_dir, store.path) / f"compare-{'-'.join(map(str, run_ids))}"
    folder.mkdir(parents=True, exist_ok=True)
    head = " vs ".join(f"run {i.id} ({i.law})" for i in infos)
    title = run_title(head, infos[0].sample_time, next(iter(results.values())))
    return plots.error_overlay(results, folder / "max-error.png", f"{title}: max |e| per pass", infos[0].descriptor,
                               spec.onset, printed)


def run_title(head: str, sample_time: float, summaries: Sequence[IterationSummary]) -> str:
    """The figure's title: the run and its law, then Ts and the first pass's gains (a schedule
    moves them: "from")."""
    gains = next(((s.kp, s.kd) for s in summaries if s.kp and s.kd), None)
    if gains is None:
        return f"{head}, Ts {sample_time * 1e3:g} ms"
    moves = any(s.kp != gains[0] or s.kd != gains[1] for s in summaries if s.kp and s.kd)
    kp, kd = ("/".join(f"{g:g}" for g in v) for v in gains)
    return f"{head}, Ts {sample_time * 1e3:g} ms, Kp {kp}, Kd {kd}" + (" (from pass 0 on, scheduled)" if moves else "")


def _completed(summaries: Sequence[IterationSummary], iteration: int) -> bool:
    return any(s.iteration == iteration and s.status == PassStatus.COMPLETED for s in summaries)
