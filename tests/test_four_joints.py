"""A four-joint arm (configs/scara-4joint.toml: shoulder, elbow, a prismatic quill, wrist) through
the commands as a person types them: run, compare, plot and export in every format, each naming
the joints as the run's descriptor does, in their units. (Sweep, monitor --fleet, web and
Foxglove take it in their own tests.)"""

from __future__ import annotations

import csv
import json

import h5py
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from tests.conftest import shipped
from tests.test_cli import railc

JOINTS = ["shoulder", "elbow", "quill", "wrist"]
UNITS = ["rad", "rad", "m", "rad"]


@pytest.fixture(scope="module")
def scara(tmp_path_factory):
    """Run 1 of the SCARA, two passes of 0.5 s, in a folder of its own."""
    folder = tmp_path_factory.mktemp("scara")
    config = folder / "scara.toml"
    config.write_text(shipped("scara-4joint.toml").replace("duration = 6.283185307179586", "duration = 0.5"))
    done = railc("run", "--config", str(config), "--iterations", "2", cwd=folder)
    assert done.returncode == 0, done.stderr
    return folder, config, done


def test_run_tables_every_joint_by_name_in_its_unit(scara) -> None:
    _, _, done = scara
    out = done.stdout + done.stderr
    assert "errors in shoulder rad, elbow rad, quill m, wrist rad; peak |u| in N·m, N·m, N, N·m" in out
    header = next(line for line in out.splitlines() if line.split()[:1] == ["it"]).split()
    assert header[1:5] == [f"max|e_{j}|" for j in JOINTS]
    assert header[5:9] == [f"|u_{j}|" for j in JOINTS]  # the rms errors are in --json (80 columns for three joints)


def test_compare_prints_its_own_joints_and_no_paper_rows(scara) -> None:
    folder, config, _ = scara
    done = railc("compare", "--config", str(config), "--iterations", "2", "--laws", "railc,railc-q", cwd=folder)
    assert done.returncode == 0, done.stderr
    rows = [line.split() for line in done.stdout.splitlines()]
    assert sorted({(r[1], r[2]) for r in rows if r[3:4] == ["ours"]}) == sorted(
        (j, f"[{u}]") for j, u in zip(JOINTS, UNITS))
    assert not [r for r in rows if r[3:4] == ["paper"]]


def test_plot_draws_a_panel_per_joint(scara) -> None:
    folder, config, _ = scara
    done = railc("plot", "--config", str(config), "1", cwd=folder)
    assert done.returncode == 0, done.stderr
    paths = done.stdout.split()
    assert {p.rsplit("/", 1)[1] for p in paths} == {"max-error.png", "tracking.png", "error.png", "command.png",
                                                    "feedforward.png"}
    import matplotlib.pyplot as plt

    assert all(plt.imread(p).shape[1] > 1500 for p in paths)  # four panels: wider than a row of three


def test_every_export_names_the_four_joints(scara) -> None:
    folder, config, _ = scara
    for fmt in ("csv", "npz", "hdf5", "mcap"):
        done = railc("export", "--config", str(config), "--format", fmt, "-q", "1", cwd=folder)
        assert done.returncode == 0, (fmt, done.stderr)
    with (folder / "run-1" / "it1_signals.csv").open() as f:
        header = next(csv.reader(f))
    assert header[:5] == ["t", *(f"q_{j}" for j in JOINTS)]
    descriptor = json.loads((folder / "run-1" / "descriptor.json").read_text())
    assert [(j["name"], j["units"]["position"]) for j in descriptor["joints"]] == list(zip(JOINTS, UNITS))
    with np.load(folder / "run-1.npz") as npz:
        assert list(npz["joint_names"]) == JOINTS and list(npz["position_units"]) == UNITS
        assert npz["max_abs_error"].shape == (2, 4) and npz["it1_q"].shape == (500, 4)
    with h5py.File(folder / "run-1.h5") as h5:
        assert list(h5.attrs["joint_names"]) == JOINTS
        assert list(h5["passes/it1/q"].attrs["units"]) == UNITS
    with (folder / "run-1.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        (meta,) = [m.metadata for m in reader.iter_metadata() if m.name == "railc-hil.run"]
        _, _, _, states = next(reader.iter_decoded_messages(topics=["/railc/q"]))
    assert json.loads(meta["joints"]) == JOINTS and [j.name for j in states.joints] == JOINTS
