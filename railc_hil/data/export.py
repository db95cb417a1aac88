"""Export one stored run for analysis outside railc-hil: CSV (a folder), NPZ (one file), MCAP
(Foxglove, PlotJuggler: railc_hil.data.export_mcap) or HDF5 (MATLAB: railc_hil.data.export_hdf5).
Every format carries the run's config (the TOML text it was started with) and its descriptor
(railc_hil/data/descriptor.py): per-joint columns and series are named by the joints' names, in
their units.

Everything is read inside one read snapshot of the store, so an export taken while a session
is still committing passes is consistent, and nothing in the store is written. Files are
written atomically (temporary file + rename) so an interrupted export leaves no half file.
Floats are written with Python's shortest round-trip repr, so CSV values parse back bit-exact.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from railc_hil.data.descriptor import RunDescriptor
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.profile_file import atomic_write
from railc_hil.data.store import RunInfo, Store, StoredProfile

FORMATS = ("csv", "npz", "mcap", "hdf5")
SUFFIXES = {"npz": ".npz", "mcap": ".mcap", "hdf5": ".h5", "csv": ""}
EXPORT_FORMAT = "railc-hil-export/2"  # 2: joints by name, the run descriptor in every format
PER_AXIS = ("max_abs_error", "rms_error", "peak_torque", "saturated_samples", "kp", "kd")
Format = Literal["csv", "npz", "mcap", "hdf5"]


class ExportError(ValueError):
    """An export that cannot be made as asked (unknown format, unusable output path)."""


class Progress(Protocol):
    """Told how many passes there are and when each is written (railc_hil.app.progress.Progress)."""

    def start(self, last: int, first: int = 0, n_samples: int = 0) -> None: ...

    def pass_done(self, index: int) -> None: ...


@dataclass(frozen=True)
class PassName:
    """``it<i>`` with i zero-padded to the run's last pass (it03 ... it12), so that files and keys
    sort in pass order wherever they are listed."""

    width: int

    @staticmethod
    def of(iterations: Iterable[int]) -> PassName:
        return PassName(len(str(max(iterations, default=0))))

    def __call__(self, iteration: int, prefix: str = "it") -> str:
        return f"{prefix}{iteration:0{self.width}d}"


@dataclass(frozen=True)
class StoredRun:
    """One run as the store holds it, read inside a snapshot; a pass's signals are read when a
    format writes that pass, so a long run is never all in memory at once."""

    store: Store
    info: RunInfo
    config_toml: str
    summaries: list[IterationSummary]
    profiles: dict[int, StoredProfile]

    def signals(self, iteration: int) -> dict[str, np.ndarray]:
        return self.store.signals(self.info.id, iteration)

    @property
    def pass_name(self) -> PassName:
        return PassName.of(s.iteration for s in self.summaries)

    @property
    def descriptor_json(self) -> str:
        return json.dumps(self.info.descriptor.to_json(), indent=1)


def default_output(run_id: int, fmt: Format) -> Path:
    """Where `railc-hil export RUN` writes without -o: here, ``run-RUN`` plus the format's suffix."""
    return Path(f"run-{run_id}{SUFFIXES[fmt]}")


def export_run(store: Store, run_id: int, fmt: Format, out: Path, progress: Progress | None = None) -> list[Path]:
    """Write run ``run_id`` to ``out`` and return the files written.

    npz, mcap, hdf5: ``out`` is the file (or an existing folder, which gets ``run-{id}.<suffix>``).
    csv: ``out`` is a folder (created) with config.toml, descriptor.json, iterations.csv,
    it{i}_signals.csv and profile_{i}.csv (i zero-padded: PassName). An unknown run is the store's
    StoreError ("no run N"); a bad format or an output folder that does not exist is an
    ExportError. ``progress`` hears of each pass written.
    """
    if fmt not in FORMATS:
        raise ExportError(f"export format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out = Path(out)
    if not (out.is_dir() or out.parent.exists()):  # nothing made: a mistyped -o is not a new tree of folders
        raise ExportError(f"{out}: its folder {out.parent} does not exist (export makes none but a csv folder)")
    try:
        return _export(store, run_id, fmt, out, progress)
    except OSError as exc:  # a path under a file, a read-only folder, a full disk
        where = exc.filename or out
        raise ExportError(f"{out}: cannot write the export: {where}: {exc.strerror or exc}") from exc


def _export(store: Store, run_id: int, fmt: Format, out: Path, progress: Progress | None) -> list[Path]:
    with store.snapshot():
        info = store.run_info(run_id)
        summaries = store.summaries(run_id)
        run = StoredRun(store, info, store.config_toml(run_id), summaries,
                        {p.iteration: p for p in store.profiles(run_id)})
        if progress is not None:
            progress.start(len(summaries))
        if fmt == "csv":
            return _write_csv_folder(run, out, progress)
        target = out / f"run-{run_id}{SUFFIXES[fmt]}" if out.is_dir() else out
        if fmt == "npz":
            signals = {}
            for k, s in enumerate(summaries):
                signals[s.iteration] = run.signals(s.iteration)
                if progress is not None:
                    progress.pass_done(k)
            arrays = _npz_arrays(run_id, info.descriptor, summaries, run.profiles, signals)
            arrays["config_toml"] = np.array(run.config_toml)
            arrays["descriptor_json"] = np.array(run.descriptor_json)
            atomic_write(target, lambda f: np.savez_compressed(f, **arrays))
        else:
            write = _writer(fmt)
            atomic_write(target, lambda f: write(f, run, progress))
        return [target]


def _writer(fmt: Format):
    """The mcap or hdf5 writer; their libraries are the ``export`` extra, imported only here."""
    try:
        if fmt == "mcap":
            from railc_hil.data.export_mcap import write_mcap

            return write_mcap
        from railc_hil.data.export_hdf5 import write_hdf5

        return write_hdf5
    except ImportError as exc:
        raise ExportError(f"--format {fmt} needs the export extra: pip install 'railc-hil[export]' ({exc})") from exc


def _write_csv_folder(run: StoredRun, out: Path, progress: Progress | None) -> list[Path]:
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: csv export needs a folder, this is a file")
    out.mkdir(exist_ok=True)
    info, summaries, profiles = run.info, run.summaries, run.profiles
    joints = info.descriptor.joint_names
    written = [out / "config.toml", out / "descriptor.json", out / "iterations.csv"]
    atomic_write(written[0], lambda f: f.write(run.config_toml.encode()))
    atomic_write(written[1], lambda f: f.write(run.descriptor_json.encode()))
    _write_csv(written[2], *_iteration_table(joints, summaries, profiles))
    name = run.pass_name
    for k, s in enumerate(summaries):
        signals = run.signals(s.iteration)
        if signals:
            path = out / f"{name(s.iteration)}_signals.csv"
            _write_csv(path, *_signal_table(info.sample_time, joints, signals))
            written.append(path)
        if s.iteration in profiles:
            path = out / f"{name(s.iteration, 'profile_')}.csv"
            _write_csv(path, *_signal_table(info.sample_time, joints, {"H": profiles[s.iteration].feedforward}))
            written.append(path)
        if progress is not None:
            progress.pass_done(k)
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


def timing_column(summaries: Sequence[IterationSummary], key: str) -> np.ndarray:
    """One timing value per pass: a count (ticks, overruns) as int64 with -1 where a pass has
    none, a time as float64 with NaN."""
    values = [(s.timing or {}).get(key) for s in summaries]
    if all(v is None or (isinstance(v, int) and not isinstance(v, bool)) for v in values):
        return np.array([-1 if v is None else v for v in values], dtype=np.int64)
    return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)


def _npz_arrays(
    run_id: int,
    descriptor: RunDescriptor,
    summaries: Sequence[IterationSummary],
    profiles: dict[int, StoredProfile],
    signals: dict[int, dict[str, np.ndarray]],
) -> dict[str, np.ndarray]:
    n = descriptor.n_joints
    arrays: dict[str, np.ndarray] = {
        "format": np.array(EXPORT_FORMAT),
        "run_id": np.array(run_id, dtype=np.int64),
        "sample_time": np.array(float(descriptor.sample_time)),
        "joint_names": np.array(descriptor.joint_names, dtype=str),  # the columns of every (., n) array
        "joint_kinds": np.array([j.kind for j in descriptor.joints], dtype=str),
        "position_units": np.array(descriptor.position_units, dtype=str),
        "command_units": np.array(descriptor.command_units, dtype=str),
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
        arrays[f"timing_{key}"] = timing_column(summaries, key)
    pass_name = PassName.of(s.iteration for s in summaries)
    for i, sig in signals.items():
        for name, array in sig.items():
            arrays[f"{pass_name(i)}_{name}"] = array
    for i, p in profiles.items():
        key = pass_name(i, "profile_")
        arrays[key] = p.feedforward
        arrays[f"{key}_kp"] = np.asarray(p.kp, dtype=np.float64)
        arrays[f"{key}_kd"] = np.asarray(p.kd, dtype=np.float64)
    return arrays


def _cols(name: str, joints: Sequence[str]) -> list[str]:
    """The per-joint columns of ``name``, by joint: q_q1, q_q2, q_d3; max_abs_error_shoulder."""
    return [f"{name}_{joint}" for joint in joints]


def _cells(values: Sequence[float | None] | None, n: int) -> list[object]:
    """Per-axis CSV cells; missing values (None) are empty cells."""
    if values is None or len(values) != n:
        return [""] * n
    return ["" if v is None else float(v) if isinstance(v, float) else v for v in values]


def _iteration_table(
    joints: Sequence[str], summaries: Sequence[IterationSummary], profiles: dict[int, StoredProfile]
) -> tuple[list[str], list[list[object]]]:
    """One row per pass; next_kp/next_kd are the gains learned for the pass after it."""
    n = len(joints)
    timing = _timing_keys(summaries)
    header = ["iteration", "law", "status", "reason"]
    for name in (*PER_AXIS, "reset_error", "next_kp", "next_kd"):
        header += _cols(name, joints)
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


def _signal_table(sample_time: float, joints: Sequence[str],
                  signals: dict[str, np.ndarray]) -> tuple[list[str], list[list[object]]]:
    """Columns t, then a column per signal and joint (q_q1, q_q2, ..., qdot_q1, ...), one row per sample."""
    n_rows = next(iter(signals.values())).shape[0]
    header = ["t"]
    for name in signals:
        header += _cols(name, joints)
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
