"""A stored run as HDF5, for MATLAB (h5read, h5readatt, h5info) and anything else with an HDF5
library. Layout (every array row k is sample k at k * Ts; per-axis columns in joint order):

    /                      attributes: format, run_id, law, backend, n_axes, sample_time [s],
                           n_samples, status, reason, created_at, joint_names, joint_kinds,
                           command_mode
    /config_toml           the TOML text the run was started with (a string)
    /descriptor_json       the run's descriptor (railc_hil/data/descriptor.py), JSON
    /t                     (N,) sample times [s]
    /iterations/           one row per pass: iteration, status, reason, max_abs_error, rms_error,
                           peak_torque, saturated_samples, kp, kd (I, n); reset_error; timing_*
                           (counts int64, -1 where missing; times float64)
    /passes/it<i>/         q, qdot, q_d, e, tau, H of pass i, (N, n) each (fewer rows if aborted);
                           i zero-padded to the last pass's width (it03 ... it12)
    /profiles/it<i>/       feedforward (N, n) learned from pass i, kp and kd of the next pass

Every per-joint dataset has the attributes ``columns`` (the joint names) and, for the signals,
``units`` (one per column: rad or m for q, q_d and e, rad/s or m/s for qdot, the command's for
tau and H). MATLAB reads an (N, n) dataset as n-by-N (it is column-major):
``h5read(f, '/passes/it3/q')'``.
Missing per-axis values (a pass aborted before its first sample) are NaN, or -1 for counts.
Needs the ``export`` extra (h5py).
"""

from __future__ import annotations

from typing import BinaryIO

import h5py
import numpy as np

from railc_hil.data.descriptor import RunDescriptor
from railc_hil.data.export import EXPORT_FORMAT, PER_AXIS, Progress, StoredRun, _matrix, _timing_keys, timing_column


def _units(d: RunDescriptor) -> dict[str, tuple[str, ...]]:
    """The unit of each column of each stored signal, from the run's joints and command mode."""
    return {"q": d.position_units, "qdot": d.velocity_units, "q_d": d.position_units, "e": d.position_units,
            "tau": d.command_units, "H": d.command_units}


def write_hdf5(f: BinaryIO, run: StoredRun, progress: Progress | None = None) -> None:
    info, summaries, d = run.info, run.summaries, run.info.descriptor
    n, names, units = info.n_axes, list(d.joint_names), _units(d)
    strings = h5py.string_dtype()
    with h5py.File(f, "w") as h5:
        h5.attrs.update({
            "format": EXPORT_FORMAT, "run_id": info.id, "law": info.law, "backend": info.backend, "n_axes": n,
            "sample_time": info.sample_time, "n_samples": info.n_samples, "status": info.status,
            "reason": info.reason or "", "created_at": info.created_at, "joint_names": names,
            "joint_kinds": [j.kind for j in d.joints], "command_mode": d.command_mode or "",
        })
        h5.create_dataset("config_toml", data=run.config_toml, dtype=strings)
        h5.create_dataset("descriptor_json", data=run.descriptor_json, dtype=strings)
        h5.create_dataset("t", data=np.arange(info.n_samples) * info.sample_time).attrs["units"] = "s"
        table = h5.create_group("iterations")
        table.create_dataset("iteration", data=np.array([s.iteration for s in summaries], dtype=np.int64))
        table.create_dataset("status", data=[str(s.status) for s in summaries], dtype=strings)
        table.create_dataset("reason", data=[s.reason or "" for s in summaries], dtype=strings)
        for name in PER_AXIS:
            ints = name == "saturated_samples"
            table.create_dataset(name, data=_matrix((getattr(s, name) for s in summaries), n,
                                                    np.int64 if ints else np.float64, -1 if ints else np.nan))
            table[name].attrs["columns"] = names
        table.create_dataset("reset_error", data=_matrix((s.reset_error for s in summaries), n, np.float64, np.nan))
        table["reset_error"].attrs["columns"] = names
        for key in _timing_keys(summaries):
            table.create_dataset(f"timing_{key}", data=timing_column(summaries, key))
        passes, profiles = h5.create_group("passes"), h5.create_group("profiles")
        pass_name = run.pass_name
        for k, s in enumerate(summaries):
            group = passes.create_group(pass_name(s.iteration))
            for name, array in run.signals(s.iteration).items():
                group.create_dataset(name, data=array, compression="gzip", shuffle=True)
                group[name].attrs["columns"] = names
                if name in units:
                    group[name].attrs["units"] = list(units[name])
            if (profile := run.profiles.get(s.iteration)) is not None:
                learned = profiles.create_group(pass_name(s.iteration))
                learned.create_dataset("feedforward", data=profile.feedforward, compression="gzip", shuffle=True)
                learned["feedforward"].attrs.update({"columns": names, "units": list(units["H"])})
                learned.create_dataset("kp", data=np.asarray(profile.kp, dtype=np.float64))
                learned.create_dataset("kd", data=np.asarray(profile.kd, dtype=np.float64))
            if progress is not None:
                progress.pass_done(k)
