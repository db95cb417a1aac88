"""Export one stored run for analysis outside railc-hil, as CSV (a folder) or NPZ (one file).

Everything is read inside one read snapshot of the store, so an export taken while a session
is still committing passes is consistent, and nothing in the store is written. Files are
written atomically (temporary file + rename) so an interrupted export leaves no half file.
Floats are written with Python's shortest round-trip repr, so CSV values parse back bit-exact.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from railc_hil.data.metrics import IterationSummary
from railc_hil.data.profile_file import atomic_write
from railc_hil.data.store import Store, StoredProfile

FORMATS = ("csv", "npz")
EXPORT_FORMAT = "railc-hil-export/1"
PER_AXIS = ("max_abs_error", "rms_error", "peak_torque", "saturated_samples", "kp", "kd")


class ExportError(ValueError):
    """An export that cannot be made as asked (unknown format, unusable output path)."""


def export_run(store: Store, run_id: int, fmt: Literal["csv", "npz"], out: Path) -> list[Path]:
    """Write run ``run_id`` to ``out`` and return the files written.

    npz: ``out`` is the file (or an existing folder, which gets ``run-{id}.npz``).
    csv: ``out`` is a folder (created) with iterations.csv, it{i}_signals.csv, profile_{i}.csv.
    An unknown run is the store's StoreError ("no run N"); a bad format is an ExportError.
    """
    if fmt not in FORMATS:
        raise ExportError(f"export format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out = Path(out)
    try:
        return _export(store, run_id, fmt, out)
    except OSError as exc:  # a path under a file, a read-only folder, a full disk
        where = exc.filename or out
        raise ExportError(f"{out}: cannot write the export: {where}: {exc.strerror or exc}") from exc


def _export(store: Store, run_id: int, fmt: Literal["csv", "npz"], out: Path) -> list[Path]:
    with store.snapshot():
        info = store.run_info(run_id)
        summaries = store.summaries(run_id)
        profiles = {p.iteration: p for p in store.profiles(run_id)}
        if fmt == "npz":
            target = out / f"run-{run_id}.npz" if out.is_dir() else out
            signals = {s.iteration: store.signals(run_id, s.iteration) for s in summaries}
            arrays = _npz_arrays(run_id, info.n_axes, info.sample_time, summaries, profiles, signals)
            atomic_write(target, lambda f: np.savez_compressed(f, **arrays))
            return [target]
        if out.exists() and not out.is_dir():
            raise ExportError(f"{out}: csv export needs a folder, this is a file")
        out.mkdir(parents=True, exist_ok=True)
        written = [out / "iterations.csv"]
        _write_csv(written[0], *_iteration_table(info.n_axes, summaries, profiles))
        for s in summaries:
            signals = store.signals(run_id, s.iteration)
            if signals:
                path = out / f"it{s.iteration}_signals.csv"
                _write_csv(path, *_signal_table(info.sample_time, signals))
                written.append(path)
            if s.iteration in profiles:
                path = out / f"profile_{s.iteration}.csv"
                _write_csv(path, *_signal_table(info.sample_time, {"H": profiles[s.iteration].feedforward}))
                written.append(path)
        return written


def _matrix(rows: Iterable[Sequence[float | None] | None], n: int, dtype: type, fill: float) -> np.ndarray:
    """(I, n) array of per-axis values; a missing value (None: a pass aborted before its first
    sample has no metrics), or a row of the wrong length, becomes ``fill``."""
    rows = list(rows)
    m = np.full((len(rows), n), fill, dtype=dtype)
    for k, r in enumerate(rows):
        if r is not None and len(r) == n:
            for j, v in enumerate(r):
                if v is not None:
                    m[k, j] = v
    return m


def _timing_keys(summaries: Sequence[IterationSummary]) -> list[str]:
    return sorted({k for s in summaries if s.timing for k in s.timing})


def _npz_arrays(
    run_id: int,
    n: int,
    sample_time: float,
    summaries: Sequence[IterationSummary],
    profiles: dict[int, StoredProfile],
    signals: dict[int, dict[str, np.ndarray]],
) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {
        "format": np.array(EXPORT_FORMAT),
        "run_id": np.array(run_id, dtype=np.int64),
        "sample_time": np.array(float(sample_time)),
        "iteration": np.array([s.iteration for s in summaries], dtype=np.int64),
        "status": np.array([s.status for s in summaries], dtype=str),
        "reason": np.array([s.reason or "" for s in summaries], dtype=str),
    }
    for name in PER_AXIS:
        ints = name == "saturated_samples"
        arrays[name] = _matrix(
            (getattr(s, name) for s in summaries), n, np.int64 if ints else np.float64, -1 if ints else np.nan
        )
    arrays["reset_error"] = _matrix((s.reset_error for s in summaries), n, np.float64, np.nan)
    for key in _timing_keys(summaries):
        arrays[f"timing_{key}"] = np.array(
            [float((s.timing or {}).get(key, np.nan)) for s in summaries], dtype=np.float64
        )
    for i, sig in signals.items():
        for name, array in sig.items():
            arrays[f"it{i}_{name}"] = array
    for i, p in profiles.items():
        arrays[f"profile_{i}"] = p.feedforward
        arrays[f"profile_{i}_kp"] = np.asarray(p.kp, dtype=np.float64)
        arrays[f"profile_{i}_kd"] = np.asarray(p.kd, dtype=np.float64)
    return arrays


def _cols(name: str, n: int, sep: str = "_") -> list[str]:
    return [f"{name}{sep}{j + 1}" for j in range(n)]


def _cells(values: Sequence[float | None] | None, n: int) -> list[object]:
    """Per-axis CSV cells; missing values (None) are empty cells."""
    if values is None or len(values) != n:
        return [""] * n
    return ["" if v is None else float(v) if isinstance(v, float) else v for v in values]


def _iteration_table(
    n: int, summaries: Sequence[IterationSummary], profiles: dict[int, StoredProfile]
) -> tuple[list[str], list[list[object]]]:
    """One row per pass; next_kp/next_kd are the gains learned for the pass after it."""
    timing = _timing_keys(summaries)
    header = ["iteration", "law", "status", "reason"]
    for name in (*PER_AXIS, "reset_error", "next_kp", "next_kd"):
        header += _cols(name, n)
    header += [f"timing_{k}" for k in timing]
    rows = []
    for s in summaries:
        row: list[object] = [s.iteration, s.law, s.status, s.reason or ""]
        for name in (*PER_AXIS, "reset_error"):
            row += _cells(getattr(s, name), n)
        p = profiles.get(s.iteration)
        row += _cells(None if p is None else p.kp, n) + _cells(None if p is None else p.kd, n)
        row += [(s.timing or {}).get(k, "") for k in timing]
        rows.append(row)
    return header, rows


def _signal_table(sample_time: float, signals: dict[str, np.ndarray]) -> tuple[list[str], list[list[object]]]:
    """Columns t, then name1..name_n per signal (q1, q2, ..., qdot1, ...), one row per sample."""
    n_rows = next(iter(signals.values())).shape[0]
    header = ["t"]
    for name, array in signals.items():
        header += _cols(name, array.shape[1], sep="")
    t = (np.arange(n_rows) * sample_time).tolist()
    columns = [a.tolist() for a in signals.values()]
    rows = [[t[k], *(v for c in columns for v in c[k])] for k in range(n_rows)]
    return header, rows


def _write_csv(path: Path, header: list[str], rows: list[list[object]]) -> None:
    def write(f: io.BufferedIOBase) -> None:
        text = io.TextIOWrapper(f, encoding="utf-8", newline="")
        w = csv.writer(text)
        w.writerow(header)
        w.writerows(rows)
        text.flush()
        text.detach()

    atomic_write(path, write)
