"""PNG figures of a run, one subplot per joint, each named and in its units as the run's
descriptor has them (railc_hil/data/descriptor.py).

- ``error_trend``: max |e_j| per pass on a log axis (the paper's Figs. 5 and 7), the
  disturbance onset marked, aborted passes as crosses;
- ``error_overlay``: the same for several runs on one figure (``compare``);
- ``tracking``: q_j(t) of chosen passes against q_d(t) (Figs. 3, 4, 6);
- ``error_in_time``: |e_j(t)| of chosen passes on a log axis, where the last pass is visible
  (beside q_d it is a line on a line);
- ``command``: the command u_j(t) written to the axes in chosen passes against its limit
  +-u_max_j, the samples at the limit (saturated) marked;
- ``feedforward``: the learned profile H_j(t) after chosen passes.

Every figure is laid out by matplotlib's constrained layout, at the DPI it is saved at, so no
label, tick label, title or legend is cut at the figure's edge whatever widths its tick labels
take (an aborted run's few passes on a log axis get labels such as 3.8x10^-1).

matplotlib is imported here only, with the Agg backend: files, no display (the daemon, CI).
"""

from __future__ import annotations

import itertools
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


def _figure(run: RunDescriptor, title: str):
    """A row of one subplot per joint under ``title``, laid out when drawn (constrained layout:
    it measures every label first, about 0.1 s more per figure than fixed margins, which cut the
    y label of a log axis whose tick labels came out wide)."""
    width, height = SUBPLOT
    fig, axes = plt.subplots(1, run.n_joints, figsize=(width * max(3, run.n_joints), height), squeeze=False,
                             layout="constrained", dpi=DPI)
    fig.suptitle(title)
    return fig, axes[0]


def _save(fig, axes, path: Path) -> Path:
    """One legend for the row, under it, where it hides no curve: each label once, from whichever
    joint has it (only a joint that saturated has the saturation marker). Written beside the
    target and renamed onto it, so a reader (the figures are drawn in the background after `run`)
    sees the old figure or the new one, never half a file."""
    legend = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, handle)
    if legend:
        fig.legend(legend.values(), legend.keys(), loc="outside lower center", ncol=min(len(legend), 6), fontsize=8,
                   frameon=False)
    partial = path.with_name(f".{path.name}.part")
    fig.savefig(partial, dpi=DPI, format="png")
    plt.close(fig)
    os.replace(partial, path)
    return path


# Okabe-Ito's palette, told apart with every colour vision. Vermillion marks trouble (an aborted
# pass, a saturated sample): apart from viridis's blues and greens and from the runs' own colours.
ABORTED = "#D55E00"
SATURATED = ABORTED
RUN_COLOURS = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#000000")  # compare's laws, in order
PRINTED_MARKERS = ("D", "s", "^", "v")  # the paper's values beside compare's laws, hollow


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


def _iteration_axes(ax, run: RunDescriptor, j: int, onset: int | None,
                    runs: Sequence[Sequence[IterationSummary]]) -> None:
    """Passes on x, max |e_j| on y; the disturbance's onset marked only where some pass drawn
    ran under it (a run of four passes never met one from pass 5)."""
    if onset is not None and any(s.iteration >= onset for summaries in runs for s in summaries):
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
        _trend(ax, summaries, j, None, color=RUN_COLOURS[0])
        _iteration_axes(ax, run, j, onset, [summaries])
    return _save(fig, axes, path)


def error_overlay(results: Mapping[str, Sequence[IterationSummary]], path: Path, title: str, run: RunDescriptor,
                  onset: int | None = None,
                  printed: Mapping[str, tuple[str, Mapping[int, Sequence[float]]]] | None = None) -> Path:
    """Several runs' max |e_j| per pass, one line each, on one figure (``compare``). ``printed``:
    per run (its label in ``results``), a legend label and the values printed in the paper by
    pass (Table I), drawn as hollow markers in the run's colour beside its line, to be read
    against it, never fitted; a marker of its own per run, so that two printed values that agree
    (both laws' pass 0) are both seen."""
    fig, axes = _figure(run, title)
    printed = printed or {}
    for j, ax in enumerate(axes):
        for colour, marker, (label, summaries) in zip(itertools.cycle(RUN_COLOURS), itertools.cycle(PRINTED_MARKERS),
                                                      results.items()):
            _trend(ax, summaries, j, label, color=colour)
            if label in printed:
                name, values = printed[label]
                passes = sorted(values)
                ax.semilogy(passes, [values[i][j] for i in passes], ls="none", marker=marker, ms=7, mfc="none",
                            mew=1.4, color=colour, label=name)
        _iteration_axes(ax, run, j, onset, list(results.values()))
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


def command(t: np.ndarray, passes: Mapping[str, np.ndarray], limit: Sequence[float] | None, path: Path,
            title: str, run: RunDescriptor) -> Path:
    """The command u_j(t) written to the axes in each pass of ``passes`` (label -> (N, n)), in the
    command's units, against its limit +-``limit[j]`` (None: not known, no line). A sample at the
    limit is one the actuator limit decided (the loop clamps to exactly +-limit and counts it as
    saturated): each is marked, and their number in these passes stands over the joint."""
    fig, axes = _figure(run, title)
    colours = _colours(len(passes))
    for j, ax in enumerate(axes):
        unit = run.command_units[j]
        for colour, (label, u) in zip(colours, passes.items()):
            ax.plot(t[: len(u)], u[:, j], lw=1.0, color=colour, label=label)
        if limit is not None:
            ax.axhline(limit[j], color="k", ls="--", lw=1.0, label="limit")
            ax.axhline(-limit[j], color="k", ls="--", lw=1.0)
            count = 0
            for u in passes.values():
                at = np.flatnonzero(np.abs(u[:, j]) >= limit[j])
                count += len(at)
                if len(at):
                    ax.plot(t[at], u[at, j], ls="none", marker="o", ms=3, mfc="none", mew=0.8, color=SATURATED,
                            label="at the limit (saturated)")
            ax.set_title(f"limit ±{limit[j]:g} {unit}: {count} sample{'' if count == 1 else 's'} at it", fontsize=9)
        _time_axes(ax, f"u_{run.joint_names[j]} [{unit}]")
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
