"""The second model, a planar two-link arm: its dynamics are consistent (Property 2, C from the
Christoffel symbols, G the gradient of V, the integrator's fast path equal to the matrix form), and
it runs through the same config, loop, store and CLI as the de-icing arm, whose three joints
nothing else assumes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from railc_hil.app.config import load_config
from railc_hil.data.store import Store
from railc_hil.model.planar_arm import PlanarArmParameters, PlanarTwoLinkArm
from tests.conftest import CONFIGS, ROOT

ARM = PlanarTwoLinkArm(PlanarArmParameters(m1=1.3, m2=0.7, l1=0.5, l2=0.4, g=9.8))
RNG = np.random.default_rng(20261215)
STATES = [(RNG.uniform(-np.pi, np.pi, 2), RNG.uniform(-3, 3, 2)) for _ in range(200)]


def d_inertia(q: np.ndarray, k: int, h: float = 1e-6) -> np.ndarray:
    e = np.eye(2)[k] * h
    return (ARM.inertia(q + e) - ARM.inertia(q - e)) / (2 * h)


def test_inertia_is_symmetric_positive_definite() -> None:
    for q, _ in STATES:
        d = ARM.inertia(q)
        np.testing.assert_allclose(d, d.T)
        assert np.linalg.eigvalsh(d).min() > 0


def test_ddot_minus_2c_is_skew_symmetric() -> None:
    h = 1e-6
    for q, v in STATES:
        n = (ARM.inertia(q + h * v) - ARM.inertia(q - h * v)) / (2 * h) - 2 * ARM.coriolis(q, v)
        np.testing.assert_allclose(n + n.T, 0.0, atol=1e-7)


def test_coriolis_equals_christoffel_symbols_of_inertia() -> None:
    for q, v in STATES:
        dd = np.stack([d_inertia(q, k) for k in range(2)])
        c = np.einsum("kij,k->ij", dd, v) / 2 + np.einsum("jik,k->ij", dd, v) / 2 - np.einsum("ijk,k->ij", dd, v) / 2
        np.testing.assert_allclose(ARM.coriolis(q, v), c, atol=1e-8)


def test_gravity_is_gradient_of_potential() -> None:
    h = 1e-6
    for q, _ in STATES:
        grad = [(ARM.potential_energy(q + h * e) - ARM.potential_energy(q - h * e)) / (2 * h) for e in np.eye(2)]
        np.testing.assert_allclose(ARM.gravity(q), grad, atol=1e-7)


def test_scalar_acceleration_equals_matrix_solve() -> None:
    for q, v in STATES:
        force = RNG.uniform(-20, 20, 2)
        expected = np.linalg.solve(ARM.inertia(q), force - ARM.coriolis(q, v) @ v - ARM.gravity(q))
        np.testing.assert_allclose(ARM.acceleration(tuple(q), tuple(v), tuple(force)), expected, rtol=1e-10,
                                   atol=1e-10)


def test_masses_scale_the_plant_not_the_geometry() -> None:
    heavier = ARM.with_masses_scaled((2.0, 1.0))
    assert heavier.params.m1 == pytest.approx(2.6) and heavier.params.l1 == ARM.params.l1


@pytest.mark.parametrize("name", ["planar-2link.toml"])
def test_the_planar_arm_runs_through_the_same_cli_and_store(tmp_path, name) -> None:
    config = load_config(CONFIGS / name)
    assert [j.name for j in config.joints] == ["shoulder", "elbow"] and config.n_joints == 2
    store = tmp_path / "planar.sqlite"
    leaf = tmp_path / "robot.toml"
    leaf.write_text(f'extends = "{CONFIGS / name}"\n\n[timing]\nduration = 2.0\n\n[store]\npath = "{store}"\n\n'
                    "[output]\nplots = false\n")
    done = subprocess.run(
        [sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(leaf), "--iterations", "4", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    assert [len(r["max_abs_error"]) for r in rows] == [2] * 4
    assert rows[-1]["max_abs_error"][0] < rows[0]["max_abs_error"][0] / 5  # it learns
    header = next(line for line in done.stderr.splitlines() if line.lstrip().startswith("it"))
    assert header.split()[1:3] == ["max|e_shoulder|", "max|e_elbow|"]  # the table has the robot's two joints
    assert "max|e_d3|" not in header and "max|e_q3|" not in header
    with Store(store) as opened:
        (run,) = opened.runs()
        assert run.n_axes == 2 and run.iterations == 4
