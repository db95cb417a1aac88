"""The heat map of a sweep: each joint's final error (max |e_j| of the last pass) against the
swept values, one panel per joint, on a log colour scale (errors span decades).

A grid sweep is drawn as cells: the first swept key along x, the others (combined) along y,
every cell labelled with its value. A sampled sweep is drawn as points coloured by the error,
placed by the first two swept coordinates that vary (a vector key gives one per component);
with a single coordinate, the error itself is the y axis. A scenario whose last pass did not
complete has no final error: a grey cell, or a grey cross.

`railc-hil sweep` has it drawn by a process of its own once the table is written
(``python -m railc_hil.app.sweep_plot JOB``, started by ``start``), as `run` has its plots drawn:
matplotlib's import and the figure cost more than a short sweep's scenarios.
"""

from __future__ import annotations

import itertools
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from railc_hil.app import background_plots  # noqa: E402

# Each joint of the swept arm as (name, position unit): the scenarios of a sweep share their joints.
Joints = Sequence[tuple[str, str]]


def _titles(joints: Joints) -> list[str]:
    """A panel title per joint, by name and unit."""
    return [f"max |e_{n}| [{u}]" for n, u in joints]


class Scenario(Protocol):
    """What the map needs of a scenario (a sweep's Row, or a Point of the background job)."""

    overrides: dict[str, Any]

    @property
    def final_error(self) -> list[float] | None: ...


@dataclass(frozen=True)
class Point:
    """A scenario as the background job carries it: its swept values and its final error."""

    overrides: dict[str, Any]
    final_error: list[float] | None


def _label(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_label(v) for v in value) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _errors(rows: Sequence[Scenario], n_joints: int) -> np.ndarray:
    """(scenarios, joints) final errors, NaN where the last pass did not complete."""
    return np.array([r.final_error or [np.nan] * n_joints for r in rows], dtype=float)


def _norm(errors: np.ndarray) -> LogNorm:
    finite = errors[np.isfinite(errors) & (errors > 0)]
    lo, hi = (finite.min(), finite.max()) if finite.size else (1e-6, 1.0)
    return LogNorm(lo, hi if hi > lo else lo * 10)


def _grid(fig, axes, rows: Sequence[Scenario], keys: list[str], grid: dict[str, list], joints: Joints) -> None:
    x_key, y_keys = keys[0], keys[1:]
    xs = grid[x_key]
    ys = list(itertools.product(*(grid[k] for k in y_keys)))  # [()] with one key
    errors, titles = _errors(rows, len(joints)), _titles(joints)
    cells = errors.T.reshape(errors.shape[1], len(xs), len(ys)).transpose(0, 2, 1)  # joint, y, x
    norm = _norm(errors)
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.8")
    for j, ax in enumerate(axes):
        image = ax.imshow(np.ma.masked_invalid(cells[j]), norm=norm, cmap=cmap, origin="lower", aspect="auto")
        for (y, x), value in np.ndenumerate(cells[j]):
            text = "aborted" if np.isnan(value) else f"{value:.2g}"
            shade = "white" if np.isfinite(value) and norm(value) < 0.6 else "black"
            ax.text(x, y, text, ha="center", va="center", fontsize=7, color=shade)
        ax.set_xticks(range(len(xs)), [_label(v) for v in xs], fontsize=7)
        ax.set_xlabel(x_key)
        ax.set_yticks(range(len(ys)), [", ".join(_label(v) for v in combo) for combo in ys], fontsize=7)
        ax.set_ylabel(", ".join(y_keys))
        ax.set_title(titles[j], fontsize=9)
    fig.colorbar(image, ax=list(axes), shrink=0.9, label="final max |e_j|")


def _coordinates(rows: Sequence[Scenario], keys: list[str]) -> list[tuple[str, np.ndarray]]:
    """The numeric coordinates of the samples that vary: a scalar key is one, a vector key one
    per component, a word key the index of its value among those drawn."""
    out = []
    for key in keys:
        values = [r.overrides[key] for r in rows]
        if all(isinstance(v, list) for v in values):
            parts = [(f"{key}[{c}]", np.array([v[c] for v in values], float)) for c in range(len(values[0]))]
        elif all(isinstance(v, int | float) for v in values):
            parts = [(key, np.array(values, float))]
        else:
            names = sorted({str(v) for v in values})
            parts = [(f"{key} ({', '.join(names)})", np.array([names.index(str(v)) for v in values], float))]
        out += [(name, x) for name, x in parts if np.ptp(x) > 0]
    return out


def _samples(fig, axes, rows: Sequence[Scenario], keys: list[str], joints: Joints) -> None:
    errors, titles = _errors(rows, len(joints)), _titles(joints)
    coords = _coordinates(rows, keys)
    if not coords:
        coords = [("scenario", np.arange(len(rows), dtype=float))]
    norm = _norm(errors)
    for j, ax in enumerate(axes):
        ok = np.isfinite(errors[:, j])
        (x_name, x), *rest = coords
        y_name, y = rest[0] if rest else (f"final {titles[j]}", errors[:, j])
        points = ax.scatter(x[ok], y[ok], c=errors[ok, j], norm=norm, cmap="viridis", s=36, edgecolors="k",
                            linewidths=0.3)
        if not rest:
            ax.set_yscale("log")
        ax.scatter(x[~ok], (y if rest else np.full(len(rows), norm.vmax))[~ok], marker="x", c="0.5",
                   label="aborted")
        ax.set_xlabel(x_name)
        ax.set_ylabel(y_name)
        ax.set_title(titles[j], fontsize=9)
        ax.grid(True, alpha=0.3)
    fig.colorbar(points, ax=list(axes), shrink=0.9, label="final max |e_j|")


def final_error_map(rows: Sequence[Scenario], keys: list[str], grid: dict[str, list] | None, path: Path,
                    title: str, joints: Joints) -> Path:
    """The heat map PNG at ``path``, a panel per joint; ``grid`` holds the value lists of a grid
    sweep (None: sampled)."""
    n = len(joints)
    fig, axes = plt.subplots(1, n, figsize=(13 * max(3, n) / 3, 3.8), constrained_layout=True, squeeze=False)
    axes = axes[0]
    if grid is not None:
        _grid(fig, axes, rows, keys, grid, joints)
    else:
        _samples(fig, axes, rows, keys, joints)
    fig.suptitle(title)
    partial = path.with_name(f".{path.name}.partial")  # a reader finds the old map or the new one
    fig.savefig(partial, dpi=110, format="png")
    plt.close(fig)
    partial.replace(path)
    return path


def main(argv: list[str]) -> int:
    """The background job: the map of the scenarios ``start`` handed over."""
    job = background_plots.begin(argv)
    points = [Point(p["overrides"], p["final_error"]) for p in job["points"]]
    joints = [(name, unit) for name, unit in job["joints"]]
    final_error_map(points, job["keys"], job["grid"], Path(job["path"]), job["title"], joints)
    return background_plots.done(job)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
