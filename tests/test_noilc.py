"""Norm-optimal ILC (railc_hil/control/noilc.py): the Riccati solution is the lifted least-squares
one, the linearisation predicts the model, the law reaches the paper's row through the real loop,
the model-based start, the cache, and the learning gain the guard reached, resumed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_model_loop, make_reference, make_session
from railc_hil.app.config import ConfigError, parse_config
from railc_hil.app.start_checks import starting_state
from railc_hil.control import noilc
from railc_hil.control.noilc import NoilcSettings, NoilcSolution
from railc_hil.data.store import Store
from railc_hil.report.table1 import PAPER
from tests.conftest import CONFIGS, shipped
from tests.descriptors import descriptor

PAPER_ROW = np.array(PAPER["railc"][15])  # the paper's RAILC errors at iteration 15


def config_text(tmp_path, learning: str = 'law = "noilc"\ninitial = "inverse-dynamics"', name: str = "sim.toml") -> str:
    """An overlay of configs/<name> (16 passes of 2 pi s, both spelled out for the tests to
    replace) with its own store and plots and the given [learning] keys."""
    return (f'extends = "{CONFIGS / name}"\n\n[run]\niterations = 16\n\n[timing]\nduration = 6.283185307179586\n\n'
            f'[store]\npath = "{tmp_path}/railc-hil.sqlite"\n\n[output]\nplots_dir = "{tmp_path}/plots"\n\n'
            f"[learning]\n{learning}\n")


def random_ltv(rng: np.random.Generator, n_samples: int, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(nx) + 0.1 * rng.normal(size=(n_samples, nx, nx))
    return a, rng.normal(size=(n_samples, nx, nu))


def lifted_solution(a, b, weight, r, y) -> np.ndarray:
    """dH by the lifted least-squares problem: x = G u stacked over the pass, minimise
    sum_k |y_k - C x_k|_W^2 + sum_{k < N-1} |u_k|_R^2 (u_{N-1} acts after the pass)."""
    n_samples, nx, nu = b.shape
    c = np.eye(weight.shape[0], nx)
    g = np.zeros((n_samples * nx, (n_samples - 1) * nu))  # x_k, k = 0..N-1, from u_0..u_{N-2}
    for k in range(1, n_samples):
        for j in range(k):
            m = b[j]
            for i in range(j + 1, k):
                m = a[i] @ m
            g[k * nx : (k + 1) * nx, j * nu : (j + 1) * nu] = m
    cg = np.kron(np.eye(n_samples), c) @ g
    wl = np.kron(np.eye(n_samples), weight)
    rl = np.kron(np.eye(n_samples - 1), np.diag(r))
    u = np.linalg.solve(cg.T @ wl @ cg + rl, cg.T @ wl @ y.reshape(-1))
    return np.vstack([u.reshape(n_samples - 1, nu), np.zeros((1, nu))])


@pytest.mark.parametrize(("z_lambda", "mu", "r"), [(0.03, 0.0, 1e-3), (0.0, 0.01, 1e-1), (0.02, 0.005, 1e-6)])
def test_riccati_solution_is_the_lifted_least_squares_solution(z_lambda: float, mu: float, r: float) -> None:
    rng = np.random.default_rng(3)
    n_samples, nx, nu = 20, 5, 2  # a state longer than (q, qdot), as velocity mode has
    a, b = random_ltv(rng, n_samples, nx, nu)
    settings = NoilcSettings((1.0, 3.0), (r, 2 * r), z_lambda, mu)
    solution = noilc.riccati(a, b, np.zeros_like(b), settings)
    y = rng.normal(size=(n_samples, 2 * nu))
    expected = lifted_solution(a, b, settings.weight(), settings.r, y)
    got = noilc.optimal_change(solution, y)
    np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-9 * np.abs(expected).max())


def test_solution_bytes_round_trip_bit_exact() -> None:
    rng = np.random.default_rng(4)
    a, b = random_ltv(rng, 12, 4, 2)
    solution = noilc.riccati(a, b, -b, NoilcSettings((1.0, 1.0), (1e-4, 1e-4), 0.03))
    back = NoilcSolution.from_bytes(solution.to_bytes())
    for name in NoilcSolution.ARRAYS:
        assert getattr(back, name).tobytes() == getattr(solution, name).tobytes()


def test_linearisation_predicts_the_models_closed_loop(tmp_path) -> None:
    """A small change of H run through the nonlinear model with its PD moves (q, qdot) as the
    linear closed loop (A_k, B_k) says, to second order."""
    config = parse_config(config_text(tmp_path).replace("duration = 6.283185307179586", "duration = 0.5"))
    ref = make_reference(config)
    loop = make_model_loop(config, ref)
    kp, kd = np.asarray(config.gains.kp), np.asarray(config.gains.kd)
    x_op, w_op = loop.operating_point(ref.q, ref.qdot, ref.qddot)
    a, b, _ = noilc.linearise(loop, x_op, w_op)
    a_cl = noilc.closed_loop(a, b, kp, kd)

    def run(h: np.ndarray) -> np.ndarray:
        x, out = x_op[:1], [x_op[0]]
        for k in range(ref.n_samples - 1):
            e, edot = ref.q[k] - x[0, :3], ref.qdot[k] - x[0, 3:]
            x = loop.step(x, (kp * e + kd * edot + h[k])[None])
            out.append(x[0])
        return np.array(out)

    dh = 0.05 * np.sin(np.arange(ref.n_samples) * 0.02)[:, None] * np.array([1.0, -2.0, 1.5])
    moved = run(w_op + dh) - run(w_op)
    predicted = noilc.response(a_cl, b, dh)
    assert np.max(np.abs(moved - predicted)) < 1e-3 * np.max(np.abs(moved))


def run_passes(config, passes: int, store: Store | None = None) -> list:
    ref = make_reference(config)
    law = make_law(config, ref.n_samples, cache=store, reference=ref)
    return make_session(config, ref, law).run(passes)


def test_noilc_reaches_the_papers_row_by_pass_12_through_the_loop(tmp_path) -> None:
    """configs/sim.toml (1 kHz, disturbance from pass 5), noilc from the model's inverse
    dynamics: every joint at or below the paper's RAILC iteration-15 errors at pass 12, with no
    saturation and far from the torque limit."""
    summaries = run_passes(parse_config(config_text(tmp_path)), 13)
    assert [s.status for s in summaries] == ["completed"] * 13
    last = summaries[12]
    assert np.all(np.array(last.max_abs_error) <= PAPER_ROW), last.max_abs_error
    assert all(s.saturated_samples == [0, 0, 0] for s in summaries) and max(last.peak_torque) < 60


def test_noilc_reaches_the_papers_row_by_pass_20_at_10ms_and_holds_it(tmp_path) -> None:
    """configs/paper-10ms.toml's own noilc settings: at the row from pass 20 on. With the
    default r (1e-10) d3 stuck a 10 ms sample longer at its reversal near t = pi/4 from pass 24
    on, two passes up to 1.8e-4 m every 10-12 (docs/learning.md section 4); its r = 1e-8 holds
    the torque there out of the stick band for some 860 passes."""
    summaries = run_passes(parse_config(config_text(tmp_path, name="paper-10ms.toml")), 40)
    errors = np.array([s.max_abs_error for s in summaries])
    assert np.all(errors[20:] <= PAPER_ROW), errors[18:]
    assert all(s.saturated_samples == [0, 0, 0] for s in summaries)


def test_a_plant_lighter_than_the_model_converges_to_the_nominal_error(tmp_path) -> None:
    """mass_scale 0.7 (the plant 1.43x as responsive as the model, the corner that a full
    learning step overcorrects into a two-pass cycle at the joint leaving rest): within 2x of
    the nominal plant's final error (the mean max |e_j| of passes 35-39; measured 1.3x at 60)."""
    nominal = run_passes(parse_config(config_text(tmp_path / "nominal")), 40)
    text = config_text(tmp_path / "light") + "\n[plant.scenario]\nmass_scale = [0.7, 0.7, 0.7]\n"
    light = run_passes(parse_config(text), 40)

    def final(summaries: list) -> np.ndarray:
        return np.mean([s.max_abs_error for s in summaries[-5:]], axis=0)

    assert np.all(final(light) <= 2 * final(nominal)), (final(light), final(nominal))


def test_inverse_dynamics_start_lowers_pass_0_error(tmp_path) -> None:
    """Pass 0 of any law with H^0 from the model's inverse dynamics against H^0 = 0 (the paper):
    gravity and friction are known, so the first pass is already close."""
    zero = run_passes(parse_config(config_text(tmp_path, 'law = "railc"')), 1)[0]
    model = run_passes(parse_config(config_text(tmp_path, 'law = "railc"\ninitial = "inverse-dynamics"')), 1)[0]
    assert max(zero.max_abs_error) > 0.4  # d3 sags under its weight
    assert np.all(np.array(model.max_abs_error) < 1e-3 * np.array(zero.max_abs_error))


def test_second_construction_loads_the_gains_from_the_store(tmp_path, monkeypatch) -> None:
    config = parse_config(config_text(tmp_path).replace("duration = 6.283185307179586", "duration = 0.5"))
    ref = make_reference(config)
    solved: list[NoilcSolution] = []
    real = noilc.riccati

    def counting(*args, **kwargs) -> NoilcSolution:
        solved.append(real(*args, **kwargs))
        return solved[-1]

    monkeypatch.setattr(noilc, "riccati", counting)
    with Store(config.store.path) as store:
        first = make_law(config, ref.n_samples, cache=store, reference=ref)
        second = make_law(config, ref.n_samples, cache=store, reference=ref)
        assert len(solved) == 1  # the second came from the store
        for name in NoilcSolution.ARRAYS:
            assert np.array_equal(getattr(second.solution, name), getattr(first.solution, name))
        other = config.model_copy(update={"gains": config.gains.model_copy(update={"kp": [29.0, 30.0, 30.0]})})
        make_law(other, ref.n_samples, cache=store, reference=ref)
        assert len(solved) == 2  # another gain is another key
        (count,) = store.db.execute("SELECT COUNT(*) FROM cache WHERE kind = 'noilc'").fetchone()
        assert count == 2


def test_guard_gain_is_stored_and_resumed(tmp_path) -> None:
    """alpha = 3 aborts pass 1; the guard rolls back with alpha 1.5, which the store keeps with
    the profile and a resume installs (before: the config's 3 again)."""
    text = shipped("guard-demo.toml").replace('"var/', f'"{tmp_path}/')
    config = parse_config(text.replace("duration = 6.283185307179586", "duration = 1.0"))
    ref = make_reference(config)
    law = make_law(config, ref.n_samples)
    with Store(config.store.path) as store:
        run_id = store.create_run(descriptor(law.name, "sim", 3, ref.sample_time, ref.n_samples), text)
        summaries = make_session(config, ref, law, store, run_id).run(4)
        assert any("alpha 3 -> 1.5" in (s.guard or "") for s in summaries)
        assert store.last_completed(run_id).learning_gain == law.alpha == 1.5
        resumed = make_law(config, ref.n_samples)
        resumed.load_state(starting_state(config, ref, store.last_completed(run_id), f"run {run_id}", None))
    assert resumed.alpha == 1.5 and config.learning.alpha == 3


def test_command_mode_must_match_the_backend(tmp_path) -> None:
    config = parse_config(config_text(tmp_path, 'law = "noilc"\ncommand_mode = "velocity"')
                          .replace("duration = 6.283185307179586", "duration = 0.2"))
    ref = make_reference(config)
    with pytest.raises(ConfigError, match="command_mode: 'velocity', but backend 'sim' commands torque"):
        make_session(config, ref, make_law(config, ref.n_samples))


def test_gains_that_overflow_the_riccati_recursion_are_a_config_error_and_not_cached(tmp_path) -> None:
    """Kp = 1e300 (a hostile config): the recursion overflows; one line naming learning.noilc,
    and nothing of NaNs put in the store's cache for a later run to load."""
    text = config_text(tmp_path).replace("duration = 6.283185307179586", "duration = 0.5")
    config = parse_config(text + "\n[gains]\nkp = [1e300, 1e300, 1e300]\nkd = [1.0, 1.0, 1.0]\n")
    ref = make_reference(config)
    store = Store(tmp_path / "cache.sqlite")
    with pytest.raises(ConfigError, match="learning.noilc: the Riccati recursion overflowed"):
        make_law(config, ref.n_samples, cache=store, reference=ref)
    assert store.db.execute("SELECT COUNT(*) FROM cache").fetchone()[0] == 0


def test_bad_noilc_settings_are_config_errors(tmp_path) -> None:
    text = config_text(tmp_path) + "\n[learning.noilc]\nvelocity_cutoff = 700.0\n"
    config = parse_config(text.replace("duration = 6.283185307179586", "duration = 0.2"))
    with pytest.raises(ConfigError, match="learning.noilc: noilc: velocity_cutoff must be in"):
        make_law(config, make_reference(config).n_samples)
    with pytest.raises(ConfigError, match="learning.noilc.q: expected 3 values"):
        parse_config(config_text(tmp_path) + "\n[learning.noilc]\nq = [1.0]\n")


def test_friction_correction_vanishes_on_the_reference() -> None:
    """The Coulomb correction takes out only what the pass met beyond the operating point's
    friction: at the reference's own velocity it is zero, and a reversal a sample late is a
    2c step for that sample."""
    vd = np.array([[-0.002], [0.002], [0.006]])
    c = noilc.CoulombCorrection((2.0,), vd, 1e-4)
    assert np.all(c.change(vd) == 0)
    late = c.change(np.array([[-0.002], [-0.001], [0.006]]))
    assert late[1, 0] == pytest.approx(-4.0) and late[0, 0] == late[2, 0] == 0
    assert math.isclose(noilc.CoulombCorrection((2.0,), vd, 1e-2).change(vd + 1e-4)[0, 0], 2 * 1e-4 / 1e-2, rel_tol=0.1)


@pytest.mark.parametrize("n_samples", [2, 3, 17, 101, 6283])
def test_blocked_recurrence_is_the_plain_loop(n_samples: int) -> None:
    rng = np.random.default_rng(n_samples)
    m = rng.normal(size=(n_samples - 1, 4, 4))
    m /= 1.05 * np.abs(np.linalg.eigvals(m)).max(axis=1)[:, None, None]  # each step contracts, as F_k does
    g, x0 = rng.normal(size=(n_samples - 1, 4)), rng.normal(size=4)
    expected = [x0]
    for k in range(n_samples - 1):
        expected.append(m[k] @ expected[-1] + g[k])
    np.testing.assert_allclose(noilc.linear_recurrence(m, g, x0), expected, rtol=1e-9, atol=1e-9)


def test_velocity_mode_on_the_emulated_dmc2610(tmp_path) -> None:
    """The same law on the velocity-mode loop (the card's pulse trains into position-mode
    drives, the loop adding qdot_d): from the servo model's inverse dynamics pass 0 is within a
    few encoder counts on q1 and d3 where railc's pass 0 is 20-60 counts off. q2's 16 counts are
    its first 30 ms: after the reset its drive holds it anywhere in the Coulomb band (c / kp of the
    drive, 31 counts) while the model starts the drive at the gravity hold, so q2 stays stuck for
    about 5 ms; learning takes that down pass by pass (measured 15.8, 9.2, 6.2 counts)."""
    from sim_backend.dmc2610.host import build_library
    from tests.dmc2610_lockstep import run

    library = build_library(tmp_path / "build")
    learning = 'law = "noilc"\ninitial = "inverse-dynamics"\ncommand_mode = "velocity"'
    text = config_text(tmp_path, learning, "dmc2610.toml") + "\n[learning.noilc]\nvelocity_cutoff = 100.0\n"
    config = parse_config(text.replace("iterations = 16", "iterations = 3"))
    summaries, card, _ = run(config, library)
    counts = np.array([[e * c for e, c in zip(s.max_abs_error, (47746.5, 47746.5, 60000.0))] for s in summaries])
    assert [s.status for s in summaries] == ["completed"] * 3 and card.api_errors() == 0
    assert np.all(counts[:, [0, 2]] < 3.5) and counts[0, 1] < 17.0, counts
    assert counts[1:, 1].max() < 0.7 * counts[0, 1], counts  # learning takes the start down
