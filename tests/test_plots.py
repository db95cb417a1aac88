"""A run's plots: units on every axis, the disturbance onset, e(t) on a log scale, the learned H,
an overlay for compare; redrawn from the store by `railc-hil plot`, one folder per store."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

from railc_hil.app.cli import main
from railc_hil.app.config import Config, load_config, parse_config
from railc_hil.app.plotting import backend_emulated, plot_spec
from railc_hil.data.store import Store, StoreError
from railc_hil.report import plots, run_plots, table1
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
    """The figures as they are saved: path name -> (figure, its joint axes), after being written
    (laid out and drawn as the PNG was)."""
    figures = {}
    save = plots._save

    def keep(fig, axes, path):
        figures[path.name] = (fig, axes)
        return save(fig, axes, path)

    monkeypatch.setattr(plots, "_save", keep)
    yield figures
    for fig, _ in figures.values():
        plots.plt.close(fig)


def outside(fig) -> list[str]:
    """Every text the figure drew (titles, axis and tick labels, legend entries) whose window
    extent, as its renderer measured it, leaves the figure: a clipped label. Tick labels of ticks
    outside an axis's view are not drawn and not counted. Drawn again as it was saved (at its DPI:
    `_save` closed it, which took its canvas)."""
    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    undrawn = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            undrawn |= {id(label) for tick in axis.get_major_ticks() + axis.get_minor_ticks()
                        if not lo <= tick.get_loc() <= hi for label in (tick.label1, tick.label2)}
    width, height = fig.bbox.width, fig.bbox.height
    found = []
    for text in fig.findobj(Text):
        if text.get_visible() and text.get_text() and id(text) not in undrawn:
            box = text.get_window_extent(renderer)
            if box.x0 < -0.5 or box.y0 < -0.5 or box.x1 > width + 0.5 or box.y1 > height + 0.5:
                found.append(f"{text.get_text()!r} at {box.bounds}")
    return found


def test_units_onset_log_scales_and_h(stored, drawn, tmp_path) -> None:
    cfg, store = stored
    spec = plot_spec(parse_config(cfg.read_text()), emulated=True)
    assert spec.onset == 5 and spec.command_limit == (100.0, 100.0, 100.0)
    assert run_plots.PlotSpec.from_json(json.loads(json.dumps(asdict(spec)))) == spec  # the background job's way
    with store:
        made = run_plots.plot_run(store, 1, tmp_path / "plots", spec)
    assert [p.name for p in made] == ["max-error.png", "tracking.png", "error.png", "command.png", "feedforward.png"]
    units = ["[rad]", "[rad]", "[m]"]
    for name, (_fig, axes) in drawn.items():
        for ax, joint, unit in zip(axes, ("q1", "q2", "d3"),
                                   ["[N·m]", "[N·m]", "[N]"] if name in ("command.png", "feedforward.png") else units):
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
    assert [line.get_label() for line in axes[0].get_lines() if "paper" not in line.get_label()][:2] == [
        "run 1, railc", "run 2, railc"]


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
    assert [p.parent for p in paths] == [folder] * 5 and all(p.read_bytes()[:8] == PNG for p in paths)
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


LIMITS = (30.0, 20.0, 38.0)  # N·m, N·m, N: q1 saturates from pass 1, d3 from pass 5, q2 never (0.5 s passes)


def test_the_command_is_drawn_against_its_limit_with_exactly_the_saturated_samples_marked(tmp_path, short_config_text,
                                                                                           drawn) -> None:
    """The command figure of `run` (and of `plot`, from the run's own stored config): the limit as
    lines at +-limits.command in the joint's unit, and as many samples marked on a joint as the loop
    counted saturated in the passes drawn, each at the limit."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text.replace("command = [100.0, 100.0, 100.0]", f"command = {list(LIMITS)}"))
    assert main(["run", "--config", str(cfg), "--iterations", "7", "--wait-for-plots", "-q"]) == 0
    with Store(tmp_path / "var" / "railc-hil.sqlite", read_only=True) as store:
        summaries = store.summaries(1)
        tau = {i: store.signals(1, i)["tau"] for i in (0, 5, 6)}  # the default passes: first, first disturbed, last
    counted = [sum(summaries[i].saturated_samples[j] for i in tau) for j in range(3)]
    assert counted[0] > 0 and counted[1] == 0 and counted[2] > 0  # the case is what it claims to be
    first = drawn.pop("command.png")
    other = tmp_path / "other.toml"  # another config on the same store, with other limits: the run's are drawn
    other.write_text(cfg.read_text().replace(f"command = {list(LIMITS)}", "command = [99.0, 99.0, 99.0]"))
    assert main(["plot", "1", "--config", str(other)]) == 0
    for fig, axes in (first, drawn["command.png"]):
        assert "torque u(t) against its limit" in fig._suptitle.get_text()
        for j, (ax, limit, unit) in enumerate(zip(axes, LIMITS, ("N·m", "N·m", "N"))):
            assert ax.get_ylabel() == f"u_{('q1', 'q2', 'd3')[j]} [{unit}]"
            lines = sorted(line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--")
            assert lines == [-limit, limit]
            marks = [line for line in ax.get_lines() if line.get_label() == "at the limit (saturated)"]
            t = np.concatenate([line.get_xdata() for line in marks]) if marks else np.array([])
            u = np.concatenate([line.get_ydata() for line in marks]) if marks else np.array([])
            assert len(t) == counted[j] and (np.abs(u) == limit).all()
            expected = np.concatenate([np.flatnonzero(np.abs(x[:, j]) >= limit) for x in tau.values()]) * 1e-3
            assert np.allclose(t, expected)
            assert ax.get_title() == f"limit ±{limit:g} {unit}: {counted[j]} samples at it"


PRINTED = {  # the paper's Table I as printed, some of its cells: (q1, q2, d3) by pass
    "asl-pd": {0: (0.0316, 0.0437, 0.1661), 15: (0.0007, 0.0006, 0.0023)},
    "railc": {5: (0.0001, 0.0002, 0.0003), 10: (5.4e-5, 2.5e-5, 0.0001)},
}


def test_compare_draws_the_papers_table_i_beside_our_lines(tmp_path, short_config_text, drawn) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    assert main(["compare", "--config", str(cfg), "--iterations", "16", "--laws", "asl-pd,railc,pd", "-q"]) == 0
    fig, axes = drawn["max-error.png"]
    assert fig._suptitle.get_text().startswith("run 1 (asl-pd) vs run 2 (railc) vs run 3 (pd), Ts 1 ms, Kp 30/30/30")
    with Store(tmp_path / "var" / "railc-hil.sqlite", read_only=True) as store:
        ours = [s.max_abs_error for s in store.summaries(2)]
    for j, ax in enumerate(axes):
        lines = {line.get_label(): line for line in ax.get_lines()}
        assert sorted(label for label in lines if "paper" in label) == ["asl-pd, the paper's Table I",
                                                                         "railc, the paper's Table I"]  # pd: none
        for law, cells in PRINTED.items():
            paper = lines[f"{law}, the paper's Table I"]
            assert list(paper.get_xdata()) == [0, 5, 10, 15] and paper.get_linestyle() == "None"
            for i, values in cells.items():
                assert paper.get_ydata()[[0, 5, 10, 15].index(i)] == values[j]
            assert paper.get_color() == lines[f"run {1 + list(PRINTED).index(law)}, {law}"].get_color()
        assert list(lines["run 2, railc"].get_ydata()) == [e[j] for e in ours]  # ours as measured, beside them
    assert table1.printed("railc", descriptor(), 16)[15] == (3.4e-5, 1.3e-5, 5.6e-5)
    other_arm = replace(descriptor(), model=replace(descriptor().model, name="scara-4joint"))
    assert table1.printed("railc", other_arm, 16) == {} and table1.printed("railc", descriptor(), 7).keys() == {0, 5}


def test_no_figure_clips_a_label_an_aborted_runs_included(tmp_path, short_config_text, drawn) -> None:
    """configs/guard-demo.toml without its guard aborts in pass 1: its trend's log axes then span
    less than a decade with wide minor labels (4.31x10^-1), which cut the y label off before.
    Every figure of that run, of completed ones, and compare's overlay keep every text inside."""
    aborting = tmp_path / "aborting.toml"
    aborting.write_text(f'extends = "{CONFIGS / "guard-demo.toml"}"\n[learning.guard]\nenabled = false\n'
                        '[store]\npath = "var/railc-hil.sqlite"\n')
    assert main(["run", "--config", str(aborting), "--iterations", "3", "--wait-for-plots", "-q"]) == 3
    with Store(tmp_path / "var" / "railc-hil.sqlite", read_only=True) as store:
        assert [s.status for s in store.summaries(1)] == ["completed", "aborted"]
    assert set(drawn) == {"max-error.png", "tracking.png", "error.png", "command.png", "feedforward.png"}
    for name, (fig, _axes) in drawn.items():
        assert outside(fig) == [], name
    assert [line.get_label() for line in drawn["command.png"][1][0].get_lines()][:2] == ["pass 0", "pass 1 (aborted)"]
    drawn.clear()
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    assert main(["compare", "--config", str(cfg), "--iterations", "6", "-q"]) == 0
    assert main(["plot", "3", "--config", str(cfg)]) == 0
    assert len(drawn) == 5
    for name, (fig, _axes) in drawn.items():
        assert outside(fig) == [], name
