"""MCAP and HDF5 exports read back with their own readers, value by value against the store; every
format carries the run's config, files are readable by others, long exports report progress."""

from __future__ import annotations

import csv
import json
import os
import stat

import h5py
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from railc_hil.data.export import FORMATS, export_run
from tests.test_cli import railc
from tests.test_export import NAX, TS, stored  # noqa: F401  (the fixture)

CONFIG = "[run]\n"  # what the fixture's run 1 was started with


class Seen:
    def __init__(self) -> None:
        self.total, self.done = None, []

    def start(self, last: int, first: int = 0, n_samples: int = 0) -> None:
        self.total = last

    def pass_done(self, index: int) -> None:
        self.done.append(index)


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_mcap_reads_back_with_the_mcap_reader(stored, tmp_path) -> None:  # noqa: F811
    store, run = stored
    seen = Seen()
    (path,) = export_run(store, run, "mcap", tmp_path / "r.mcap", seen)
    assert seen.total == 4 and seen.done == [0, 1, 2, 3]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        assert schemas == {"foxglove.JointStates", "foxglove.Log"}
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {"/railc/q", "/railc/qdot", "/railc/q_d", "/railc/e", "/railc/tau", "/railc/H", "/railc/log"}
        passes = [m.metadata for m in reader.iter_metadata() if m.name == "railc-hil.pass"]
        (meta,) = [m.metadata for m in reader.iter_metadata() if m.name == "railc-hil.run"]
        attachments = {a.name: a for a in reader.iter_attachments()}
        messages = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
    assert meta["run_id"] == str(run) and float(meta["sample_time"]) == TS
    assert attachments["config.toml"].data.decode() == CONFIG
    descriptor = json.loads(attachments["descriptor.json"].data)
    assert [j["name"] for j in descriptor["joints"]] == ["q1", "q2", "d3"] == json.loads(meta["joints"])
    assert json.loads(meta["position_units"]) == ["rad", "rad", "m"] and meta["command_mode"] == "torque"
    assert [p["iteration"] for p in passes] == ["0", "1", "2", "3"]
    assert [p["status"] for p in passes] == ["completed", "aborted", "completed", "completed"]
    assert passes[1]["reason"] == "overrun" and passes[1]["samples"] == "12" and passes[0]["samples"] == "0"
    starts = [int(p["start_ns"]) for p in passes]
    assert int(passes[2]["end_ns"]) - starts[2] == 30 * round(TS * 1e9) == starts[3] - starts[2]
    logs = [d for _, d in messages["/railc/log"]]
    assert [d.level for d in logs] == [2, 4, 2, 2]  # INFO, ERROR (foxglove.Log.Level)
    assert logs[1].message.startswith("pass 1 aborted: overrun")
    # each record when it happened: at its pass's end (pass 1 aborted after 12 samples; pass 0's pruned: 0)
    assert [t for t, _ in messages["/railc/log"]] == [int(p["end_ns"]) for p in passes]
    assert [d.timestamp.ToNanoseconds() for d in logs] == [int(p["end_ns"]) for p in passes]
    for name, field in (("q", "position"), ("qdot", "velocity"), ("e", "position"), ("tau", "effort"),
                        ("H", "effort")):
        got = messages[f"/railc/{name}"]
        assert len(got) == 12 + 30 + 30  # pass 0's signals were pruned by retention
        for offset, iteration in ((0, 1), (12, 2), (42, 3)):
            expected = store.signals(run, iteration)[name]
            rows = got[offset: offset + len(expected)]
            values = np.array([[getattr(j, field) for j in d.joints] for _, d in rows])
            assert values.tobytes() == expected.tobytes(), (name, iteration)  # bit for bit
            assert [j.name for j in rows[0][1].joints] == ["q1", "q2", "d3"]  # the run's joints, by name
            times = [t for t, _ in rows]
            assert times[0] == starts[iteration] and np.all(np.diff(times) == round(TS * 1e9))
            assert rows[0][1].timestamp.ToNanoseconds() == times[0]


def test_hdf5_reads_back_with_h5py(stored, tmp_path) -> None:  # noqa: F811
    store, run = stored
    (path,) = export_run(store, run, "hdf5", tmp_path / "r.h5")
    with h5py.File(path, "r") as h5:
        assert h5.attrs["run_id"] == run and h5.attrs["sample_time"] == TS and h5.attrs["status"] == "running"
        assert h5["config_toml"][()].decode() == CONFIG
        assert h5["t"].shape == (30,) and h5["t"][1] == TS
        table = h5["iterations"]
        assert table["iteration"][()].tolist() == [0, 1, 2, 3]
        assert [s.decode() for s in table["status"][()]] == ["completed", "aborted", "completed", "completed"]
        assert table["max_abs_error"].shape == (4, NAX)
        assert table["max_abs_error"][1].tolist() == store.summaries(run)[1].max_abs_error
        for iteration in (1, 2, 3):
            for name, array in store.signals(run, iteration).items():
                assert h5[f"passes/it{iteration}/{name}"][()].tobytes() == array.tobytes()
        assert list(h5["passes/it0"]) == []  # pruned
        assert sorted(h5["profiles"]) == ["it0", "it2", "it3"]  # nothing learned from the aborted pass
        assert h5["profiles/it2/feedforward"][()].tobytes() == store.profile(run, 2).feedforward.tobytes()
        assert h5["profiles/it2/kp"][()].tolist() == list(store.profile(run, 2).kp)
        assert list(h5.attrs["joint_names"]) == ["q1", "q2", "d3"] and h5.attrs["command_mode"] == "torque"
        assert list(h5["passes/it1/q"].attrs["columns"]) == ["q1", "q2", "d3"]
        assert list(h5["passes/it1/q"].attrs["units"]) == ["rad", "rad", "m"]
        assert list(h5["passes/it1/tau"].attrs["units"]) == ["N·m", "N·m", "N"]
        assert json.loads(h5["descriptor_json"][()])["joints"][2]["kind"] == "prismatic"


def test_every_format_has_the_config_and_mode_0644(stored, tmp_path, umask_022) -> None:  # noqa: F811
    store, run = stored
    for fmt in FORMATS:
        written = export_run(store, run, fmt, tmp_path / fmt)
        assert all(stat.S_IMODE(p.stat().st_mode) == 0o644 for p in written), fmt
    assert (tmp_path / "csv" / "config.toml").read_text() == CONFIG
    with np.load(tmp_path / "npz", allow_pickle=False) as npz:
        assert str(npz["config_toml"]) == CONFIG
    with open(tmp_path / "csv" / "iterations.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == 4


def test_cli_exports_here_by_default(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace('plots_dir = "var/plots"', 'plots_dir = "var/plots"\nplots = false'))
    assert railc("run", "--config", str(cfg), "--iterations", "2", cwd=tmp_path).returncode == 0
    out = tmp_path / "out"
    out.mkdir()
    for fmt, name in (("mcap", "run-1.mcap"), ("hdf5", "run-1.h5"), ("npz", "run-1.npz"), ("csv", "run-1")):
        done = railc("export", "1", "--config", str(cfg), "--format", fmt, cwd=out)
        assert done.returncode == 0, done.stderr
        assert (out / name).exists() and done.stdout.splitlines()[0].startswith(name)
        assert done.stderr == ""  # no bar: stderr is not a terminal
