"""PNG figures of a run, one subplot per joint, each named and in its units as the run's
descriptor has them (railc_hil/data/descriptor.py).

- ``error_trend``: max |e_j| per pass on a log axis (the paper's Figs. 5 and 7), the
  disturbance onset marked, aborted passes as crosses;
- ``error_overlay``: the same for several runs on one figure (``compare``);
- ``tracking``: q_j(t) of chosen passes against q_d(t) (Figs. 3, 4, 6);
- ``error_in_time``: |e_j(t)| of chosen passes on a log axis, where the last pass is visible
  (beside q_d it is a line on a line);
- ``feedforward``: the learned profile H_j(t) after chosen passes.

matplotlib is imported here only, with the Agg backend: files, no display (the daemon, CI).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from railc_hil.data.descriptor import RunDescriptor  # noqa: E402
from railc_hil.data.metrics import IterationSummary  # noqa: E402
from railc_hil.data.states import PassStatus  # noqa: E402

SUBPLOT = (3.83, 3.4)  # inches of one joint's subplot; a row has three at least
DPI = 110
# Fixed margins (figure fractions) for a row of three subplots with a log axis's labels and a
# legend under them: matplotlib's constrained layout finds the same by drawing every figure
# twice, 60 % of the drawing time here. A wider row (more joints) keeps them.
MARGINS = {"left": 0.065, "right": 0.99, "top": 0.87, "bottom": 0.22, "wspace": 0.3}


def _figure(run: RunDescriptor, title: str):
    width, height = SUBPLOT
    fig, axes = plt.subplots(1, run.n_joints, figsize=(width * max(3, run.n_joints), height), squeeze=False)
    fig.subplots_adjust(**MARGINS)
    fig.suptitle(title)
    return fig, axes[0]


def _save(fig, axes, path: Path) -> Path:
    """One legend for the row, under it, where it hides no curve. Written beside the target and
    renamed onto it, so a reader (the figures are drawn in the background after `run`) sees the
    old figure or the new one, never half a file."""
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(handles), 6), fontsize=8, frameon=False)
    partial = path.with_name(f".{path.name}.part")
    fig.savefig(partial, dpi=DPI, format="png")
    plt.close(fig)
    os.replace(partial, path)
    return path


ABORTED = "#D55E00"  # Okabe-Ito vermillion: apart from viridis's blues and greens for every colour vision


def _colours(n: int) -> list:
    """Ordered passes get ordered colours: early dark, late lighter, viridis (perceptually even,
    readable with every colour vision) stopped before its pale yellows, which vanish on white."""
    return [plt.cm.viridis(x) for x in np.linspace(0.0, 0.7, max(n, 1))]


def _trend(ax, summaries: Sequence[IterationSummary], j: int, label: str | None, **style) -> None:
    done = [s for s in summaries if s.status == PassStatus.COMPLETED]
    ax.semilogy([s.iteration for s in done], [s.max_abs_error[j] for s in done], "o-", ms=3, label=label, **style)
    aborted = [s for s in summaries if s.status != PassStatus.COMPLETED and s.max_abs_error[j] is not None]
    if aborted:
        ax.semilogy([s.iteration for s in aborted], [s.max_abs_error[j] for s in aborted], "x", color=ABORTED, ms=7,
                    label="aborted" if label is None else f"{label}: aborted")


def _iteration_axes(ax, run: RunDescriptor, j: int, onset: int | None) -> None:
    if onset is not None:
        ax.axvline(onset, color="grey", ls=":", lw=1.2, label=f"disturbance from pass {onset}")
    ax.set_xlabel("pass")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(f"max |e_{run.joint_names[j]}| [{run.position_units[j]}]")
    ax.grid(True, which="both", alpha=0.3)


def error_trend(summaries: Sequence[IterationSummary], path: Path, title: str, run: RunDescriptor,
                onset: int | None = None) -> Path:
    """Max |e_j| per pass; ``onset``: the pass the plant's disturbance switches on at."""
    fig, axes = _figure(run, title)
    for j, ax in enumerate(axes):
        _trend(ax, summaries, j, None)
        _iteration_axes(ax, run, j, onset)
    return _save(fig, axes, path)


def error_overlay(results: Mapping[str, Sequence[IterationSummary]], path: Path, title: str, run: RunDescriptor,
                  onset: int | None = None) -> Path:
    """Several runs' max |e_j| per pass, one line each, on one figure (``compare``)."""
    fig, axes = _figure(run, title)
    for j, ax in enumerate(axes):
        for label, summaries in results.items():
            _trend(ax, summaries, j, label)
        _iteration_axes(ax, run, j, onset)
    return _save(fig, axes, path)


def _time_axes(ax, ylabel: str) -> None:
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)


def tracking(t: np.ndarray, q_d: np.ndarray, passes: Mapping[str, np.ndarray], path: Path, title: str,
             run: RunDescriptor) -> Path:
    """q_j(t) of each pass in ``passes`` (label -> (N, n)) against q_d(t)."""
    fig, axes = _figure(run, title)
    colours = _colours(len(passes))
    for j, ax in enumerate(axes):
        ax.plot(t, q_d[:, j], "k-", lw=1.6, label="q_d")
        for colour, (label, q) in zip(colours, passes.items()):
            ax.plot(t[: len(q)], q[:, j], "--", lw=1.0, color=colour, label=label)
        _time_axes(ax, f"{run.joint_names[j]} [{run.position_units[j]}]")
    return _save(fig, axes, path)


def error_in_time(t: np.ndarray, passes: Mapping[str, np.ndarray], path: Path, title: str,
                  run: RunDescriptor) -> Path:
    """|e_j(t)| of each pass in ``passes`` (label -> (N, n)) on a log axis."""
    fig, axes = _figure(run, title)
    colours = _colours(len(passes))
    for j, ax in enumerate(axes):
        for colour, (label, e) in zip(colours, passes.items()):
            ax.plot(t[: len(e)], np.abs(e[:, j]), lw=0.9, color=colour, label=label)
        ax.set_yscale("log", nonpositive="mask")  # an ideal reset starts at e = 0 exactly
        _time_axes(ax, f"|e_{run.joint_names[j]}| [{run.position_units[j]}]")
    return _save(fig, axes, path)


def feedforward(t: np.ndarray, profiles: Mapping[str, np.ndarray], path: Path, title: str,
                run: RunDescriptor) -> Path:
    """The learned H_j(t) (label -> (N, n)), in the command's units (the run's command mode)."""
    fig, axes = _figure(run, title)
    colours = _colours(len(profiles))
    for j, ax in enumerate(axes):
        for colour, (label, h) in zip(colours, profiles.items()):
            ax.plot(t[: len(h)], h[:, j], lw=1.0, color=colour, label=label)
        ax.axhline(0.0, color="k", lw=0.5)
        _time_axes(ax, f"H_{run.joint_names[j]} [{run.command_units[j]}]")
    return _save(fig, axes, path)
