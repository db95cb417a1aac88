"""The `railc-hil` command end to end, in a subprocess, on a shortened experiment."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from railc_hil.data.store import Store
from railc_hil.report.run_plots import store_folder


def railc(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "railc_hil.app.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def test_run_json_store_and_plots(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    done = railc("run", "--config", str(cfg), "--iterations", "3", "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    for r in rows:
        assert r["law"] == "railc" and r["status"] == "completed"
        assert len(r["max_abs_error"]) == len(r["rms_error"]) == len(r["peak_torque"]) == 3
        assert all(isinstance(x, int) for x in r["saturated_samples"])
    assert rows[2]["max_abs_error"][0] < rows[0]["max_abs_error"][0]  # it learns
    assert "max|e_q1|" in done.stderr and "max|e_d3|" in done.stderr  # the human table went to stderr
    with Store(tmp_path / "var/railc-hil.sqlite") as store:
        (run,) = store.runs()
        assert run.iterations == 3 and run.law == "railc"
        assert [s.max_abs_error for s in store.summaries(run.id)] == [r["max_abs_error"] for r in rows]
        assert store.profile(run.id).feedforward.shape == (500, 3)
    folder = store_folder(tmp_path / "var/plots", tmp_path / "var/railc-hil.sqlite") / f"run-{run.id}"
    (line,) = [x for x in done.stderr.splitlines() if x.startswith("plots (drawn in the background by process ")]
    named = [Path(p) for p in line.split(": ", 1)[1].split(", ")]
    figures = ("max-error.png", "tracking.png", "error.png", "command.png", "feedforward.png")
    assert named == [folder / n for n in figures]
    deadline = time.monotonic() + 60
    while (folder / "plots.log").exists() and time.monotonic() < deadline:  # the drawing process removes it
        time.sleep(0.1)
    assert not (folder / "plots.log").exists(), "the background plots did not finish in 60 s"
    for path in named:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(folder.glob(".*.part"))  # drawn under a temporary name, renamed into place


def test_run_wait_for_plots_has_them_on_return(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    done = railc("run", "--config", str(cfg), "--iterations", "2", "--wait-for-plots", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    (line,) = [x for x in done.stdout.splitlines() if x.startswith("plots: ")]
    paths = [Path(p) for p in line.removeprefix("plots: ").split(", ")]
    assert len(paths) == 5 and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    assert not (paths[0].parent / "plots.log").exists()


def test_background_plots_failure_is_logged(tmp_path, short_config_text) -> None:
    """The drawing process's error lands in plots.log beside where the figures would be."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    assert railc("run", "--config", str(cfg), "--iterations", "1", "--wait-for-plots", cwd=tmp_path).returncode == 0
    from railc_hil.app import background_plots
    from railc_hil.report.run_plots import PlotSpec

    store = tmp_path / "var/railc-hil.sqlite"
    with sqlite3.connect(store) as db:  # a descriptor this railc-hil cannot read: only the drawing reads it
        db.execute("UPDATE runs SET descriptor_json = '{\"format\": \"railc-hil-run/0\"}'")
    pid, figures = background_plots.start(store, 1, tmp_path / "var/plots", PlotSpec())
    log = figures.folder / "plots.log"
    deadline = time.monotonic() + 60
    while "StoreError" not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert "run 1's descriptor cannot be read: run descriptor: format 'railc-hil-run/0'" in log.read_text()
    assert pid > 0


def test_law_override(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    done = railc("run", "--config", str(cfg), "--iterations", "2", "--law", "pd", "--json", cwd=tmp_path)
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    assert [r["law"] for r in rows] == ["pd", "pd"]
    assert rows[0]["max_abs_error"] == rows[1]["max_abs_error"]  # PD does not learn


def test_compare_prints_table_one(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    done = railc("compare", "--config", str(cfg), "--iterations", "6", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Table I" in done.stdout
    rows = [line.split() for line in done.stdout.splitlines()]
    for law in ("asl-pd", "railc"):
        for source in ("paper", "ours"):
            (cells,) = [r[4:] for r in rows if r[:4] == [law, "d3", "[m]", source]]
            assert len(cells) == 2  # iterations 0 and 5 of the six run


def test_compare_on_a_two_joint_arm_has_no_paper_rows(tmp_path) -> None:
    """Table I's paper rows belong to the paper's arm (the run's model); a planar two-link arm gets
    its own two joints only, by name (this crashed on an index before)."""
    from tests.conftest import shipped

    cfg = tmp_path / "planar.toml"
    cfg.write_text(shipped("planar-2link.toml").replace("duration = 6.283185307179586", "duration = 0.5"))
    done = railc("compare", "--config", str(cfg), "--iterations", "6", "--laws", "railc,noilc", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = [line.split() for line in done.stdout.splitlines()]
    joints = sorted({(r[0], r[1]) for r in rows if r[2:4] == ["[rad]", "ours"]})
    assert joints == [("noilc", "elbow"), ("noilc", "shoulder"), ("railc", "elbow"), ("railc", "shoulder")]
    assert not [r for r in rows if r[3:4] == ["paper"]]


def test_config_errors_exit_2_with_one_line_each(tmp_path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[gains]\nkp = [1.0]\nbogus = 1\n[timing]\nsample_time = 0\n")
    done = railc("run", "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert f"config error: {cfg}: gains.bogus: unknown key" in lines
    assert any(line.startswith(f"config error: {cfg}: timing.sample_time:") for line in lines)
    assert not (tmp_path / "var").exists()  # nothing ran, nothing stored


def test_unknown_backend_exits_2(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace('name = "sim"', 'name = "warp-drive"'))
    done = railc("run", "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == 2
    assert "no backend 'warp-drive'" in done.stderr and "sim" in done.stderr


def test_compare_any_laws_one_table_one_overlay(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    done = railc("compare", "--config", str(cfg), "--iterations", "6", "--laws", "railc,railc-q,noilc", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = [line.split() for line in done.stdout.splitlines()]
    for law in ("railc", "railc-q", "noilc"):
        (cells,) = [r[4:] for r in rows if r[:4] == [law, "d3", "[m]", "ours"]]
        assert len(cells) == 2
    assert not [r for r in rows if r[:1] == ["asl-pd"]]
    (plot,) = (tmp_path / "var/plots").glob("*/compare-1-2-3/max-error.png")  # a folder per store
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = railc("compare", "--config", str(cfg), "--laws", "railc,nope", cwd=tmp_path)
    assert bad.returncode == 2 and "argument --laws: need distinct laws from" in bad.stderr
