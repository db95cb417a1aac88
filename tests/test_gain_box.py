"""The gain check over the box of model.mass_uncertainty: it finds what the nominal model misses,
its worst case is where the box's grid says, the reset's PID and the velocity-mode loop against
closed forms, and `gain-bound` reports it."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from railc_hil.app import gain_check
from railc_hil.app.assemble import make_arm, make_reference
from railc_hil.app.config import ConfigError, load_config, parse_config
from railc_hil.control.stability import SampledLoops, mass_box
from tests.conftest import CONFIGS
from tests.test_cli import railc

# Gains twice paper-10ms.toml's: inside the nominal model's bound (s < 1.17) but not the box's (s < 0.87)
TWICE_PAPER_10MS = "[gains]\nkp = [20.0, 8.0, 12.0]\nkd = [20.0, 8.0, 12.0]\n"


def overlay(tmp_path: Path, text: str, base: str = "paper-10ms.toml") -> Path:
    path = tmp_path / "c.toml"
    path.write_text(f'extends = "{CONFIGS / base}"\n[store]\npath = "var/s.sqlite"\n[output]\nplots = false\n{text}')
    return path


def test_the_box_finds_an_unstable_corner_the_nominal_model_misses(tmp_path) -> None:
    config = load_config(overlay(tmp_path, TWICE_PAPER_10MS))
    reference = make_reference(config)
    family = gain_check.loop_family(config, reference)
    (gains, _reset) = gain_check.check_config(config, reference, family)
    assert gains.nominal_radius < 1 < gains.radius
    assert gains.worst.mass_scale[1] == 0.7  # the light (q2, d3) block: m2 at the bottom of the box
    nominal_scale, _ = family.nominal.scale_bound(*gain_check.pass_gains(config))
    box_scale, worst = gain_check.bound(family, config, "gains", reference.sample_time)
    assert box_scale < 1 < nominal_scale
    assert worst is not None and worst.mass_scale == (0.7, 0.7, 0.7)
    assert abs(math.cos(family.configurations[worst.configuration][1])) > 0.99  # q2 at 0: the block is lightest


def test_gain_bound_and_run_refuse_what_only_the_box_shows(tmp_path) -> None:
    cfg = overlay(tmp_path, TWICE_PAPER_10MS)
    done = railc("gain-bound", "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    assert "(UNSTABLE)" in done.stdout and "at the nominal model 0.99" in done.stdout
    assert re.findall(r"scaled together by a factor s < ([0-9.]+)", done.stdout) == ["0.869"]
    assert "the worst case there: masses x(0.7, 0.7, 0.7) of the model's" in done.stdout
    assert "the nominal model alone would allow s < 1.173" in done.stdout
    refused = railc("run", "--config", str(cfg), "--iterations", "1", cwd=tmp_path)
    assert refused.returncode == 2 and "spectral radius 1.2 at masses x(0.7, 0.7, 0.7)" in refused.stderr


def test_the_shipped_10ms_gains_and_reset_are_stable_over_the_box() -> None:
    for name in ("paper-10ms.toml", "dmc2610-10ms.toml", "serial.toml", "sim.toml", "planar-2link.toml"):
        config = load_config(CONFIGS / name)
        assert all(v.stable for v in gain_check.check_config(config, make_reference(config))), name


def test_a_box_that_leaves_out_the_model_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"model: mass_uncertainty: \[lo, hi\] must hold the model's own masses"):
        parse_config("[model]\nmass_uncertainty = [1.1, 1.4]\n")
    assert parse_config("[model]\nmass_uncertainty = [1.0, 1.0]\n").model.mass_uncertainty == (1.0, 1.0)


def test_mass_box_has_the_corners_and_the_points_between() -> None:
    box = mass_box(3, 0.7, 1.4)
    assert box.shape == (27, 3)
    corners = {tuple(p) for p in box if set(p) <= {0.7, 1.4}}
    assert len(corners) == 8 and np.allclose(box[13], 1.05)  # the centre
    assert mass_box(2, 1.0, 1.0).tolist() == [[1.0, 1.0]]


PAPER_10MS = load_config(CONFIGS / "paper-10ms.toml")
REFERENCE = make_reference(PAPER_10MS)
ARM = make_arm(PAPER_10MS)
GRID = gain_check.loop_family(PAPER_10MS, REFERENCE)
CONFIGURATIONS = GRID.configurations


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.7, 1.4), min_size=3, max_size=3))
def test_no_point_inside_the_box_is_worse_than_its_grid(scale: list[float]) -> None:
    """docs/gain-bound.md's claim, for the shipped 10 ms gains: a point drawn anywhere in the box
    allows at least the factor the 27-point grid found (the worst case is the all-light corner)."""
    kp, kd = gain_check.pass_gains(PAPER_10MS)
    grid_scale, _ = GRID.box.scale_bound(kp, kd)
    viscous = np.asarray(PAPER_10MS.model.friction.viscous, float)
    point = SampledLoops.of_arm(ARM.with_masses_scaled(scale), CONFIGURATIONS, viscous, REFERENCE.sample_time)
    assert point.scale_bound(kp, kd)[0] >= grid_scale * (1 - 1e-6)


def test_scale_bound_matches_a_brute_force_search() -> None:
    kp, kd = gain_check.pass_gains(PAPER_10MS)
    scale, _ = GRID.box.scale_bound(kp, kd)
    assert GRID.box.worst_radius(0.999 * scale * kp, 0.999 * scale * kd) < 1 < \
        GRID.box.worst_radius(1.001 * scale * kp, 1.001 * scale * kd)


def test_pid_loop_matches_its_closed_form() -> None:
    """A frictionless unit mass under u = -(kp + ki Ts) e - kd edot - ki I_{k-1}: the integral
    state's row and the loop's characteristic polynomial, by hand."""
    m, ts, kp, kd, ki = 1.0, 0.01, 40.0, 8.0, 60.0
    phi = np.array([[[1.0, ts], [0.0, 1.0]]])
    gamma = np.array([[[ts**2 / (2 * m)], [ts / m]]])
    loops = SampledLoops(phi, gamma, np.zeros((1, 2), int), np.ones((1, 1)))
    closed = loops.closed(np.array([kp]), np.array([kd]), np.array([ki]), ts)[0]
    k = np.array([[kp + ki * ts, kd]])
    expected = np.block([[phi[0] - gamma[0] @ k, -gamma[0] * ki], [np.array([[ts, 0.0, 1.0]])]])
    np.testing.assert_allclose(closed, expected)
    assert loops.closed(np.array([kp]), np.array([kd]), np.array([0.0]), ts).shape == (1, 2, 2)  # no integral


@pytest.mark.parametrize(("kp_ts", "kd", "stable"), [(0.03, 0.3, True), (0.08, 0.1, True), (0.5, 0.3, True),
                                                     (0.1, 1.05, False), (2.5, 0.0, False)])
def test_velocity_mode_loop_is_the_ideal_drives(kp_ts: float, kd: float, stable: bool) -> None:
    """q_{k+1} = q_k + Ts w_k, w_k = -Kp q_k - Kd w_{k-1}: roots of z^2 - (1 - Kp Ts - Kd) z - Kd."""
    ts = 0.01
    loops = gain_check.ideal_drives(1, ts)
    radius = loops.worst_radius(np.array([kp_ts / ts]), np.array([kd]))
    roots = np.roots([1.0, -(1 - kp_ts - kd), -kd])
    assert radius == pytest.approx(np.max(np.abs(roots)), rel=1e-12)
    assert (radius < 1) == stable
