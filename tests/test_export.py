"""Exporting a stored run: CSV folder and NPZ file, checked value by value against the store."""

from __future__ import annotations

import csv
import sqlite3

import numpy as np
import pytest

from railc_hil.data.export import ExportError, export_run
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.store import SIGNAL_NAMES, Store, StoredProfile, StoreError
from tests.descriptors import descriptor

N, NAX, TS = 30, 3, 0.001
JOINTS = ("q1", "q2", "d3")  # tests.descriptors: three joints are the de-icing arm's


def summary(i: int, status: str = "completed", reason: str | None = None) -> IterationSummary:
    rng = np.random.default_rng(100 + i)
    return IterationSummary(
        i, "railc", status, rng.random(3).tolist(), rng.random(3).tolist(), (rng.random(3) * 50).tolist(),
        [i, 0, 2 * i], [30.0 + i, 30.0, 29.5], [1.0, 2.0, 3.0], reason=reason,
        timing={"ticks": N, "lateness_max": 1e-5 * (i + 1), "overruns": i},
        reset_error=None if i == 0 else [1e-7 * i, 0.0, 3e-7],
    )


@pytest.fixture
def stored(tmp_path):
    """Run 1: passes 0 and 2 completed, pass 1 aborted after 12 samples, pass 3 completed with its
    signals pruned away by retention; plus an empty run 2."""
    rng = np.random.default_rng(30)
    store = Store(tmp_path / "s.sqlite")
    run = store.create_run(descriptor("railc", "sim", NAX, TS, N), "[run]\n")
    plan = [(0, "completed", N), (1, "aborted", 12), (2, "completed", N), (3, "completed", N)]
    for i, status, rows in plan:
        sig = {name: rng.normal(size=(rows, NAX)) for name in SIGNAL_NAMES}
        prof = None
        if status == "completed":
            prof = StoredProfile(run, i, (31.0 + i, 30.0, 29.5), (1.0, 2.0, 3.0), TS, rng.normal(size=(N, NAX)))
        store.commit_iteration(run, summary(i, status, "overrun" if status == "aborted" else None), prof, sig,
                               signal_retention=None if i < 3 else 3)
    store.create_run(descriptor("pd", "sim", NAX, TS, N), "")
    yield store, run
    store.close()


def dump(store: Store) -> list[str]:
    raw = sqlite3.connect(store.path)
    try:
        return list(raw.iterdump())
    finally:
        raw.close()


def test_csv_matches_the_store(stored, tmp_path) -> None:
    store, run = stored
    before, changes = dump(store), store.db.total_changes
    out = tmp_path / "export"
    written = export_run(store, run, "csv", out)
    assert store.db.total_changes == changes and dump(store) == before  # read only
    assert store.signal_iterations(run) == [1, 2, 3]  # retention 3 dropped pass 0's signals
    expected_files = {"config.toml", "descriptor.json", "iterations.csv", "profile_0.csv", "profile_2.csv",
                      "profile_3.csv", "it1_signals.csv", "it2_signals.csv", "it3_signals.csv"}
    assert {p.name for p in written} == expected_files == {p.name for p in out.iterdir()}

    with open(out / "iterations.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    summaries = store.summaries(run)
    assert len(rows) == len(summaries) == 4
    for row, s in zip(rows, summaries):
        assert int(row["iteration"]) == s.iteration and row["status"] == s.status
        assert row["reason"] == (s.reason or "")
        for name in ("max_abs_error", "rms_error", "peak_torque", "kp", "kd"):
            assert [float(row[f"{name}_{j}"]) for j in JOINTS] == getattr(s, name)  # bit-exact, by joint name
        assert [int(row[f"saturated_samples_{j}"]) for j in JOINTS] == s.saturated_samples
        assert float(row["timing_lateness_max"]) == s.timing["lateness_max"]
        if s.reset_error is None:
            assert row["reset_error_q1"] == ""
        else:
            assert [float(row[f"reset_error_{j}"]) for j in JOINTS] == s.reset_error
        if s.status == "completed":
            assert [float(row[f"next_kp_{j}"]) for j in JOINTS] == list(store.profile(run, s.iteration).kp)
        else:
            assert row["next_kp_q1"] == "" and row["reason"] == "overrun"

    for i in (1, 2, 3):
        with open(out / f"it{i}_signals.csv", newline="") as f:
            reader = csv.reader(f)
            header = next(reader)
            table = np.array([[float(x) for x in r] for r in reader])
        assert header == ["t"] + [f"{name}_{j}" for name in SIGNAL_NAMES for j in JOINTS]
        sig = store.signals(run, i)
        assert table.shape == (12 if i == 1 else N, 1 + 3 * len(SIGNAL_NAMES))
        assert np.array_equal(table[:, 0], np.arange(table.shape[0]) * TS)
        for k, name in enumerate(SIGNAL_NAMES):
            assert np.array_equal(table[:, 1 + 3 * k: 4 + 3 * k], sig[name])

    for i in (0, 2, 3):
        with open(out / f"profile_{i}.csv", newline="") as f:
            reader = csv.reader(f)
            assert next(reader) == ["t", "H_q1", "H_q2", "H_d3"]
            table = np.array([[float(x) for x in r] for r in reader])
        assert np.array_equal(table[:, 1:], store.profile(run, i).feedforward)


def test_npz_matches_the_store(stored, tmp_path) -> None:
    store, run = stored
    before = dump(store)
    (path,) = export_run(store, run, "npz", tmp_path / "run.npz")
    assert dump(store) == before
    with np.load(path, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    summaries = store.summaries(run)
    assert data["iteration"].tolist() == [0, 1, 2, 3]
    assert data["status"].tolist() == ["completed", "aborted", "completed", "completed"]
    assert data["reason"].tolist() == ["", "overrun", "", ""]
    for name in ("max_abs_error", "rms_error", "peak_torque", "saturated_samples", "kp", "kd"):
        assert data[name].shape == (4, NAX)
        assert data[name].tolist() == [getattr(s, name) for s in summaries]
    assert np.isnan(data["reset_error"][0]).all() and data["reset_error"][2].tolist() == summaries[2].reset_error
    assert data["timing_overruns"].tolist() == [0, 1, 2, 3]
    assert float(data["sample_time"]) == TS and int(data["run_id"]) == run
    signal_keys = sorted(k for k in data if k.startswith("it") and k[2].isdigit())
    assert signal_keys == sorted(f"it{i}_{n}" for i in (1, 2, 3) for n in SIGNAL_NAMES)
    for i in (1, 2, 3):
        for name, array in store.signals(run, i).items():
            assert data[f"it{i}_{name}"].dtype == array.dtype and np.array_equal(data[f"it{i}_{name}"], array)
    assert data["it1_q"].shape == (12, NAX)
    assert sorted(k for k in data if k.startswith("profile_") and k.count("_") == 1) == [
        "profile_0", "profile_2", "profile_3"]
    for i in (0, 2, 3):
        p = store.profile(run, i)
        assert np.array_equal(data[f"profile_{i}"], p.feedforward)
        assert tuple(data[f"profile_{i}_kp"].tolist()) == p.kp


def test_npz_into_a_folder_and_empty_run(stored, tmp_path) -> None:
    store, _ = stored
    (path,) = export_run(store, 2, "npz", tmp_path)
    assert path == tmp_path / "run-2.npz"
    with np.load(path, allow_pickle=False) as npz:
        assert npz["iteration"].shape == (0,) and npz["max_abs_error"].shape == (0, NAX)
    written = export_run(store, 2, "csv", tmp_path / "empty")
    assert [p.name for p in written] == ["config.toml", "descriptor.json", "iterations.csv"]
    assert (tmp_path / "empty" / "iterations.csv").read_text().count("\n") == 1  # header only


def test_export_errors(stored, tmp_path) -> None:
    store, run = stored
    with pytest.raises(StoreError, match="no run 9"):
        export_run(store, 9, "csv", tmp_path / "x")
    with pytest.raises(ExportError, match="csv, npz"):
        export_run(store, run, "xlsx", tmp_path / "x")  # type: ignore[arg-type]
    (tmp_path / "file").write_text("")
    with pytest.raises(ExportError, match="needs a folder"):
        export_run(store, run, "csv", tmp_path / "file")
    assert not (tmp_path / "x").exists()


def test_pass_aborted_before_its_first_sample(tmp_path) -> None:
    """What the session stores when a pass aborts at once: metrics None, signals with 0 rows."""
    with Store(tmp_path / "s.sqlite") as store:
        run = store.create_run(descriptor("railc", "sim", NAX, TS, N), "")
        dead = IterationSummary(0, "railc", "aborted", [None] * 3, [None] * 3, [None] * 3, [0] * 3,
                                [30.0] * 3, [1.0] * 3, reason="reset failed")
        store.commit_iteration(run, dead, None, {name: np.zeros((0, NAX)) for name in SIGNAL_NAMES})
        assert store.signals(run, 0)["q"].shape == (0, NAX)
        (path,) = export_run(store, run, "npz", tmp_path / "r.npz")
        with np.load(path, allow_pickle=False) as npz:
            assert np.isnan(npz["max_abs_error"]).all() and npz["saturated_samples"].tolist() == [[0, 0, 0]]
            assert npz["it0_tau"].shape == (0, NAX)
        export_run(store, run, "csv", tmp_path / "c")
        with open(tmp_path / "c" / "iterations.csv", newline="") as f:
            (row,) = csv.DictReader(f)
        assert row["max_abs_error_q1"] == "" and row["reason"] == "reset failed" and row["saturated_samples_d3"] == "0"
        assert (tmp_path / "c" / "it0_signals.csv").read_text().splitlines()[0].startswith("t,q_q1,q_q2,q_d3,qdot_q1")


@pytest.mark.parametrize("fmt", ["csv", "npz", "mcap", "hdf5"])
def test_an_output_folder_that_does_not_exist_is_refused_and_nothing_is_made(stored, tmp_path, fmt) -> None:
    store, run = stored
    out = tmp_path / "nonexistent" / "dir" / "x.out"
    with pytest.raises(ExportError, match="its folder .*nonexistent/dir does not exist"):
        export_run(store, run, fmt, out)  # type: ignore[arg-type]
    assert not (tmp_path / "nonexistent").exists()


def test_pass_names_are_zero_padded_to_the_last_pass(tmp_path) -> None:
    """it03 ... it12 sort in pass order in a file listing and in an NPZ's keys; timing counts stay
    integers."""
    rng = np.random.default_rng(5)
    with Store(tmp_path / "s.sqlite") as store:
        run = store.create_run(descriptor("railc", "sim", NAX, TS, N), "")
        for i in range(12):
            sig = {name: rng.normal(size=(N, NAX)) for name in SIGNAL_NAMES}
            prof = StoredProfile(run, i, (30.0,) * 3, (1.0,) * 3, TS, rng.normal(size=(N, NAX)))
            store.commit_iteration(run, summary(i), prof, sig)
        written = export_run(store, run, "csv", tmp_path / "c")
        (npz_path,) = export_run(store, run, "npz", tmp_path / "r.npz")
    names = [p.name for p in written if p.name.endswith("_signals.csv")]
    assert names[:2] == ["it00_signals.csv", "it01_signals.csv"] and names[-1] == "it11_signals.csv"
    assert names == sorted(names)
    with np.load(npz_path, allow_pickle=False) as npz:
        assert "it03_q" in npz and "profile_11" in npz and "it3_q" not in npz
        assert npz["timing_overruns"].dtype == np.int64 and npz["timing_lateness_max"].dtype == np.float64


def test_quiet_export_prints_nothing(stored, tmp_path, capsys) -> None:
    from railc_hil.app.cli import main

    store, run = stored
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[store]\npath = "{store.path}"\n')
    assert main(["export", str(run), "--format", "csv", "-o", str(tmp_path / "q"), "-q", "--config", str(cfg)]) == 0
    assert capsys.readouterr().out == "" and (tmp_path / "q" / "iterations.csv").exists()
    assert main(["export", str(run), "--format", "npz", "-o", str(tmp_path / "no" / "x.npz"), "--config",
                 str(cfg)]) == 2
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "no").exists()
