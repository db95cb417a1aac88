"""`railc-hil sweep`: the scenarios it makes, its errors, its store, and results that do not depend
on the executor (one local process, two, or a Dask cluster started here on loopback)."""

from __future__ import annotations

import csv
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from railc_hil.app import cli
from railc_hil.app.sweep import sweep
from railc_hil.app.sweep_spec import parse_assignment, scenarios
from railc_hil.data.store import SCHEMA_VERSION, Store
from tests.conftest import ROOT, shipped
from tests.descriptors import descriptor
from tests.test_store import make_v1_file

GRID = ["learning.alpha=0.4,1.2", "plant.scenario.mass_scale=[0.8,0.8,0.8],[1.2,1.2,1.2]"]


def sweep_config(folder: Path, short_config_text: str, plots: bool = True) -> Path:
    """The short default experiment with its store and plots in ``folder``, disturbance from pass 1."""
    text = short_config_text.replace('path = "var/railc-hil.sqlite"', f'path = "{folder / "store.sqlite"}"')
    text = text.replace('plots_dir = "var/plots"', f'plots_dir = "{folder / "plots"}"\nplots = {str(plots).lower()}')
    path = folder / "sweep.toml"
    path.write_text(text.replace("start_iteration = 5", "start_iteration = 1"))
    return path


@pytest.fixture
def config(tmp_path, short_config_text) -> Path:
    return sweep_config(tmp_path, short_config_text)


def test_the_grid_is_the_cartesian_product_first_key_slowest():
    found = scenarios([parse_assignment(a) for a in (*GRID, "learning.law=railc,railc-q")], None, 0)
    assert len(found) == 8
    assert found[0] == {"learning.alpha": 0.4, "plant.scenario.mass_scale": [0.8] * 3, "learning.law": "railc"}
    assert found[1]["learning.law"] == "railc-q" and found[2]["plant.scenario.mass_scale"] == [1.2] * 3
    assert [s["learning.alpha"] for s in found] == [0.4] * 4 + [1.2] * 4


@given(low=st.floats(-5, 5), span=st.floats(0, 5), seed=st.integers(0, 2**32 - 1), lead=st.integers(0, 9))
def test_samples_fall_in_their_ranges_and_repeat_with_the_seed(low, span, seed, lead):
    high = low + span
    assignments = [parse_assignment(f"learning.alpha={low!r}..{high!r}"),
                   parse_assignment(f"plant.scenario.mass_scale=[{low!r},1.0,2.0]..[{high!r},1.5,2.0]"),
                   parse_assignment(f"learning.lead={lead}..{lead + 3}"),
                   parse_assignment("learning.law=railc,railc-q")]
    drawn = scenarios(assignments, 20, seed)
    assert drawn == scenarios(assignments, 20, seed)
    for s in drawn:
        assert low <= s["learning.alpha"] <= high
        (a, b, c) = s["plant.scenario.mass_scale"]
        assert low <= a <= high and 1.0 <= b <= 1.5 and c == 2.0
        assert isinstance(s["learning.lead"], int) and lead <= s["learning.lead"] <= lead + 3
        assert s["learning.law"] in ("railc", "railc-q")


@pytest.mark.parametrize(("assignment", "message"), [
    ("learning.alpah=0.4,0.8", "error: --set learning.alpah: the configuration has no key 'alpah' there"),
    ("learning.alpha=0.4,-1", "error: --set learning.alpha=-1: learning.alpha: Input should be greater than 0"),
    ("learning.alpha=0.4..1.2", "error: --set learning.alpha: a range LOW..HIGH needs --samples M"),
    ("plant.scenario.mass_scale=[1,1]", "error: --set plant.scenario.mass_scale=[1,1]: plant.scenario.mass_scale: "
                                        "expected 3 values (one per joint), got 2"),
    ("learning.alpha", "error: --set learning.alpha: expected KEY=VALUES, e.g. learning.alpha=0.4,0.8"),
    ("learning.law=railc-q learning.q_cutoff=60,900", "error: --set learning.law=railc-q, learning.q_cutoff=900: "
                                                      "learning: railc-q: q_cutoff must be in [0, Nyquist 500 Hz), "
                                                      "got 900.0"),
])
def test_a_bad_set_is_one_line_naming_the_key_and_exit_2(config, capsys, assignment, message):
    sets = [arg for a in assignment.split() for arg in ("--set", a)]
    assert cli.main(["sweep", "--config", str(config), *sets, "--iterations", "1"]) == 2
    out, err = capsys.readouterr()
    assert err.splitlines() == [message] and out == ""
    assert not (config.parent / "store.sqlite").exists()  # refused before anything is recorded


def test_a_sweep_is_stored_tabled_and_drawn(config, capsys):
    assert cli.main(["sweep", "--config", str(config), *(f"--set={a}" for a in GRID), "--iterations", "3",
                     "--workers", "2", "--wait-for-plots"]) == 0
    out = capsys.readouterr().out
    with Store(config.parent / "store.sqlite") as store:
        info_and_values = store.sweep_runs(1)
        assert [values for _, values in info_and_values] == scenarios([parse_assignment(a) for a in GRID], None, 0)
        assert all(info.status == "completed" and info.iterations == 3 for info, _ in info_and_values)
        finals = [store.summaries(info.id)[-1].max_abs_error for info, _ in info_and_values]
        assert store.config_toml(info_and_values[0][0].id) == config.read_text()
    assert len({tuple(f) for f in finals}) == 4  # every scenario ran its own values
    folder = config.parent / "plots" / "sweep-1"
    with (folder / "sweep.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [float(r["final max|e| q1 [rad]"]) for r in table] == pytest.approx([f[0] for f in finals], rel=1e-3)
    assert all(f"{float(r['final max|e| d3 [m]']):.3e}" in out for r in table)
    assert plt.imread(folder / "final-error.png").shape[:2] == (418, 1430)


def drawn_map(folder: Path) -> np.ndarray:
    """The heat map in ``folder`` once the process drawing it is done (it removes its empty log)."""
    deadline = time.monotonic() + 120
    while (folder / "plots.log").exists():
        assert time.monotonic() < deadline, (folder / "plots.log").read_text()
        time.sleep(0.05)
    assert not list(folder.glob(".*.partial"))
    return plt.imread(folder / "final-error.png")


def test_the_heat_map_is_drawn_after_the_table_by_a_process_of_its_own(config, capsys):
    """Without --wait-for-plots the sweep returns once its table is written; the map it names
    appears when the drawing process is done, the same figure as drawn in the sweep itself."""
    assert cli.main(["sweep", "--config", str(config), *(f"--set={a}" for a in GRID), "--iterations", "1"]) == 0
    (line,) = [x for x in capsys.readouterr().out.splitlines() if x.startswith("table and heat map:")]
    assert "drawn in the background by process" in line
    folder = config.parent / "plots" / "sweep-1"
    assert (folder / "sweep.csv").is_file()
    assert drawn_map(folder).shape[:2] == (418, 1430)


@pytest.mark.parametrize(("name", "values", "joints"), [
    ("planar-2link.toml", "gains.kp=20,30", {"shoulder": "rad", "elbow": "rad"}),
    ("scara-4joint.toml", "learning.alpha=0.5,0.8", {"shoulder": "rad", "elbow": "rad", "quill": "m", "wrist": "rad"}),
])
def test_a_sweep_of_an_arm_of_other_joints_tables_and_draws_its_own(tmp_path, name, values, joints):
    """`railc-hil sweep --config configs/planar-2link.toml --set gains.kp=20,30 --iterations 1
    --workers 1` as typed (it printed a third joint's column and died on an IndexError drawing
    three panels), and a four-joint arm's: each joint's column and panel, by name and unit, exit 0
    (the panels drawn by the background process, which is handed the joints)."""
    config = tmp_path / name
    config.write_text(shipped(name))
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "sweep", "--config", str(config), "--set",
                           values, "--iterations", "1", "--workers", "1"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    columns = [f"final max|e| {joint} [{unit}]" for joint, unit in joints.items()]
    with (tmp_path / "var/plots/sweep-1/sweep.csv").open() as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert reader.fieldnames == ["run", values.split("=")[0], "status", "passes", *columns]
    assert [r["status"] for r in rows] == ["completed"] * 2
    assert all(np.isfinite(float(r[c])) for r in rows for c in columns)
    assert all(c in done.stdout for c in columns) and "e3" not in done.stdout
    image = drawn_map(tmp_path / "var/plots/sweep-1")
    assert abs(image.shape[1] - 1430 * max(3, len(joints)) / 3) <= 1  # a panel's width per joint, three at least


def test_schema_3_migrates_an_old_store_and_records_sweeps(tmp_path):
    path = tmp_path / "old.sqlite"
    make_v1_file(path, np.zeros((10, 3)))
    with Store(path) as store:
        assert store.schema_version() == SCHEMA_VERSION and store.integrity_check() == ["ok"]
        assert store.run_info(1).id == 1 and store.db.execute("SELECT sweep_id FROM runs").fetchall() == [(None,)]
        sweep_id = store.create_sweep("[run]\n", {"set": ["learning.alpha=1,2"]})
        run = store.create_run(descriptor("railc", "sim", 3, 1e-3, 10), "[run]\n", sweep_id=sweep_id,
                               overrides={"a": [1.0]})
        ((info, values),) = store.sweep_runs(sweep_id)
        assert (info.id, values) == (run, {"a": [1.0]})
    with pytest.raises(sqlite3.IntegrityError), sqlite3.connect(path) as raw:
        raw.execute("PRAGMA foreign_keys=ON")
        raw.execute("UPDATE runs SET sweep_id = 99 WHERE id = ?", (run,))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_cluster():
    """A Dask scheduler and two single-threaded workers on 127.0.0.1, stopped by PID afterwards."""
    from distributed import Client

    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    bin_dir = Path(sys.executable).parent
    procs = [subprocess.Popen([str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen(
                [str(bin_dir / "dask"), "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny",
                 "--no-dashboard"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(address, timeout="2s") as client:
                    client.wait_for_workers(2, timeout=60)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        yield address
    finally:  # the workers first: a worker whose scheduler went away first waits to reconnect
        for proc in reversed(procs):
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def stored_sweep(store_path: Path) -> list:
    """Everything a sweep stored that does not depend on when it ran: per run its values, status,
    summaries and profiles."""
    out = []
    with Store(store_path) as store:
        for info, values in store.sweep_runs(1):
            profiles = [(p.iteration, p.kp, p.kd, p.feedforward.tobytes()) for p in store.profiles(info.id)]
            out.append((values, info.status, info.reason, store.summaries(info.id), profiles))
    return out


def test_results_are_identical_on_one_two_and_dask_workers(tmp_path, short_config_text, dask_cluster):
    results = []
    for name, where in (("one", {"workers": 1}), ("two", {"workers": 2}), ("dask", {"scheduler": dask_cluster})):
        folder = tmp_path / name
        folder.mkdir()
        path = sweep_config(folder, short_config_text, plots=False)
        sweep(path, [*GRID, "learning.law=railc,railc-q"], 3, None, 0, where.get("workers"), where.get("scheduler"),
              out=sys.stderr)
        results.append(stored_sweep(folder / "store.sqlite"))
    assert len(results[0]) == 8 and all(status == "completed" for _, status, *_ in results[0])
    assert results[1] == results[0]
    assert results[2] == results[0]
