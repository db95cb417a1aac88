"""PNG plots of a run: the paper's Figs. 5 and 7 (max |e_j| per iteration, log axis) and
Figs. 3, 4, 6 (q against q_d for the first and the last pass)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; the daemon and CI have no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from railc_hil.control.trajectory import Reference  # noqa: E402
from railc_hil.data.metrics import IterationSummary  # noqa: E402

JOINTS = ("q1 [rad]", "q2 [rad]", "d3 [m]")


def error_trend(summaries: list[IterationSummary], path: Path, title: str) -> Path:
    its = [s.iteration for s in summaries]
    errs = np.array([s.max_abs_error for s in summaries])
    fig, axes = plt.subplots(1, errs.shape[1], figsize=(11, 3.2), constrained_layout=True)
    for j, ax in enumerate(axes):
        ax.semilogy(its, errs[:, j], "o-", ms=3)
        ax.set_xlabel("iteration")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel(f"max |e{j + 1}|")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def error_overlay(results: dict[str, list[IterationSummary]], path: Path, title: str) -> Path:
    """Several laws' max |e_j| per iteration on one log axis per joint (``compare --laws``)."""
    n = len(next(iter(results.values()))[0].max_abs_error)
    fig, axes = plt.subplots(1, n, figsize=(11, 3.2), constrained_layout=True)
    for law, summaries in results.items():
        its = [s.iteration for s in summaries]
        errs = np.array([s.max_abs_error for s in summaries], dtype=float)
        for j, ax in enumerate(axes):
            ax.semilogy(its, errs[:, j], "o-", ms=3, label=law)
    for j, ax in enumerate(axes):
        ax.set_xlabel("iteration")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel(f"max |e{j + 1}|")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def tracking(reference: Reference, passes: dict[str, np.ndarray], path: Path, title: str) -> Path:
    """``passes`` maps a label ("iteration 0") to that pass's q, (N, n)."""
    t = reference.times
    fig, axes = plt.subplots(1, reference.n_axes, figsize=(11, 3.2), constrained_layout=True)
    for j, ax in enumerate(axes):
        ax.plot(t, reference.q[:, j], "k-", lw=1.2, label="q_d")
        for label, q in passes.items():
            ax.plot(t, q[:, j], "--", lw=1.0, label=label)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(JOINTS[j] if j < len(JOINTS) else f"q{j + 1}")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
