"""A run's plots: units on every axis, the disturbance onset, e(t) on a log scale, the learned H,
an overlay for compare; redrawn from the store by `railc-hil plot`, one folder per store."""

from __future__ import annotations

from pathlib import Path

import pytest

from railc_hil.app.cli import main
from railc_hil.app.config import Config, load_config, parse_config
from railc_hil.app.plotting import backend_emulated, plot_spec
from railc_hil.data.store import Store, StoreError
from railc_hil.report import plots, run_plots
from tests.conftest import CONFIGS
from tests.descriptors import descriptor
from tests.test_cli import railc

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def stored(tmp_path, short_config_text):
    """Two short runs (7 passes: the disturbance starts at 5) in a store, no plots drawn yet."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace('plots_dir = "var/plots"', 'plots_dir = "var/plots"\nplots = false'))
    for _ in range(2):
        assert railc("run", "--config", str(cfg), "--iterations", "7", cwd=tmp_path).returncode == 0
    return cfg, Store(tmp_path / "var" / "railc-hil.sqlite", read_only=True)


@pytest.fixture
def drawn(monkeypatch):
    """The figures as they are saved: path name -> (figure, its joint axes)."""
    figures = {}

    def keep(fig, axes, path):
        figures[path.name] = (fig, axes)
        return path

    monkeypatch.setattr(plots, "_save", keep)
    yield figures
    for fig, _ in figures.values():
        plots.plt.close(fig)


def test_units_onset_log_scales_and_h(stored, drawn, tmp_path) -> None:
    cfg, store = stored
    spec = plot_spec(parse_config(cfg.read_text()), emulated=True)
    assert spec.onset == 5
    with store:
        made = run_plots.plot_run(store, 1, tmp_path / "plots", spec)
    assert [p.name for p in made] == ["max-error.png", "tracking.png", "error.png", "feedforward.png"]
    units = ["[rad]", "[rad]", "[m]"]
    for name, (_fig, axes) in drawn.items():
        for ax, joint, unit in zip(axes, ("q1", "q2", "d3"),
                                   units if name != "feedforward.png" else ["[N·m]", "[N·m]", "[N]"]):
            assert joint in ax.get_ylabel() and ax.get_ylabel().endswith(unit), (name, ax.get_ylabel())
            assert ax.get_xlabel() in ("pass", "t [s]")
    for fig, _ in drawn.values():  # the law, Ts and gains in every title
        assert ", Ts 1 ms, Kp 30/30/30, Kd 30/30/30" in fig._suptitle.get_text(), fig._suptitle.get_text()
    trend = drawn["max-error.png"][1][0]
    assert trend.get_yscale() == "log"
    assert [line.get_xdata()[0] for line in trend.get_lines() if "disturbance" in line.get_label()] == [5]
    error = drawn["error.png"][1][0]
    assert error.get_yscale() == "log"
    assert [line.get_label() for line in error.get_lines()] == ["pass 0", "pass 5 (disturbed)", "pass 6 (disturbed)"]
    h = drawn["feedforward.png"][1][2]
    with Store(store.path, read_only=True) as again:
        learned = again.profile(1, 6).feedforward[:, 2]
    (after_6,) = [line for line in h.get_lines() if line.get_label() == "after pass 6"]
    assert (after_6.get_ydata() == learned).all()  # the learned profile itself, not a copy of q



def test_the_onset_is_the_plants_a_config_without_plant_included(tmp_path, drawn) -> None:
    """A file without [plant] gets the default plant, whose disturbance starts at pass 5: the trend
    marks it (before, only a [plant] table in the file did). Real drives, and an emulator that is
    never told the pass index, switch no disturbance on: no marker."""
    cfg = tmp_path / "bare.toml"
    cfg.write_text('[timing]\nduration = 0.3\n[learning]\nlaw = "railc"\ninitial = "zero"\n'
                   '[store]\npath = "s.sqlite"\n')
    assert main(["run", "--config", str(cfg), "--iterations", "6", "--wait-for-plots", "-q"]) == 0
    trend = drawn["max-error.png"][1][0]
    assert [line.get_xdata()[0] for line in trend.get_lines() if "disturbance" in line.get_label()] == [5]
    config = parse_config(cfg.read_text())
    assert plot_spec(config, emulated=False).onset is None
    assert backend_emulated(config)  # `plot RUN` asks the configured backend: sim is its own emulator
    can = load_config(CONFIGS / "can.toml")
    assert backend_emulated(can)  # the emulated drives' control channel is named
    real = Config.model_validate({**can.model_dump(), "emulator": {}})  # real drives: no [emulator]
    assert backend_emulated(real) is False

def test_velocity_mode_and_unknown_mode_units() -> None:
    assert descriptor(command_mode="velocity").command_units == ("rad/s", "rad/s", "m/s")
    assert descriptor(command_mode="torque").command_units == ("N·m", "N·m", "N")
    assert descriptor(command_mode=None).command_units[2] == "N or m/s"  # not recorded: both, honestly


def test_overlay_has_a_line_per_run(stored, drawn, tmp_path) -> None:
    cfg, store = stored
    with store:
        path = run_plots.plot_comparison(store, [1, 2], tmp_path / "plots", plot_spec(parse_config(cfg.read_text()),
                                                                                      emulated=True))
    assert path.parent.name == "compare-1-2"
    _fig, axes = drawn["max-error.png"]
    assert [line.get_label() for line in axes[0].get_lines()][:2] == ["run 1, railc", "run 2, railc"]


def test_default_passes_follow_what_is_kept() -> None:
    assert run_plots.default_passes([], list(range(16)), 5) == [0, 5, 15]
    assert run_plots.default_passes([], [12, 13, 14, 15], 5) == [12, 15]
    assert run_plots.default_passes([], [0, 1, 2], None) == [0, 2]
    assert run_plots.default_passes([], [], 5) == []


def test_two_stores_never_share_a_plot_folder(tmp_path) -> None:
    a = run_plots.store_folder(tmp_path / "plots", tmp_path / "a" / "railc-hil.sqlite")
    b = run_plots.store_folder(tmp_path / "plots", tmp_path / "b" / "railc-hil.sqlite")
    assert a != b and a.name.startswith("railc-hil-") and a.parent == b.parent


def test_plot_command_redraws_from_the_store(stored, tmp_path) -> None:
    cfg, store = stored
    store.close()
    done = railc("plot", "1", "--config", str(cfg), "--passes", "0", "6", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    paths = [tmp_path / line for line in done.stdout.splitlines()]
    folder = run_plots.store_folder(tmp_path / "var" / "plots", tmp_path / "var" / "railc-hil.sqlite") / "run-1"
    assert [p.parent for p in paths] == [folder] * 4 and all(p.read_bytes()[:8] == PNG for p in paths)
    missing = railc("plot", "1", "--config", str(cfg), "--passes", "42", cwd=tmp_path)
    assert missing.returncode == 2
    assert missing.stderr.strip().endswith("run 1 keeps full-rate signals of passes 0..6, not of 42 "
                                           "(store.signal_retention)")


def test_a_run_with_no_kept_signals_still_plots_its_trend(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace("\n[store]\n", "\n[store]\nsignal_retention = 0\n"))
    done = railc("run", "--config", str(cfg), "--iterations", "2", "--wait-for-plots", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    (line,) = [x for x in done.stdout.splitlines() if x.startswith("plots: ")]
    assert line.endswith("run-1/max-error.png") and Path(line.removeprefix("plots: ")).read_bytes()[:8] == PNG
    with pytest.raises(StoreError, match="keeps full-rate signals of no pass"), \
            Store(tmp_path / "var" / "railc-hil.sqlite", read_only=True) as store:
        run_plots.plot_run(store, 1, tmp_path / "plots", run_plots.PlotSpec(), [0])
