"""Learning beyond the paper: Q-filter, phase lead, adaptive gain, divergence guard, scenarios."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_reference, make_session, with_overrides
from railc_hil.app.config import Config, ConfigError, parse_config
from railc_hil.control.enhanced import EnhancedRailc, advanced, gaussian_kernel, zero_phase
from railc_hil.control.guard import DivergenceGuard
from railc_hil.control.laws import LawState, PassRecord, Railc
from railc_hil.control.schedule import GainSchedule
from tests.conftest import CONFIGS, shipped

TS = 1e-3


def response(kernel: np.ndarray, f: float) -> complex:
    """Frequency response of a centred kernel at f Hz (sample time TS)."""
    r = len(kernel) // 2
    n = np.arange(-r, r + 1)
    return complex(np.sum(kernel * np.exp(-2j * math.pi * f * n * TS)))


def test_gaussian_kernel_is_unit_gain_zero_phase_with_its_cutoff() -> None:
    k = gaussian_kernel(80.0, TS)
    assert k.sum() == pytest.approx(1.0)
    assert np.allclose(k, k[::-1])
    assert abs(response(k, 80.0)) == pytest.approx(1 / math.sqrt(2), rel=1e-3)
    assert abs(response(k, 5.0)) > 0.995
    assert abs(response(k, 300.0)) < 1e-2  # exp(-ln2 (300/80)^2 / 2) = 0.0076
    assert abs(response(k, 40.0).imag) < 1e-12  # zero phase


def test_zero_phase_filter_keeps_slow_signals_in_place() -> None:
    t = np.arange(2000) * TS
    slow = np.column_stack([np.sin(2 * t), np.cos(2 * t) + 0.3 * t])
    out = zero_phase(slow, gaussian_kernel(80.0, TS))
    assert np.max(np.abs(out - slow)) < 1e-4  # no lag, no droop at the ends
    ramp = np.column_stack([1.0 + 2.0 * t])
    assert np.allclose(zero_phase(ramp, gaussian_kernel(20.0, TS)), ramp)  # odd extension is exact for lines


def test_zero_phase_filter_removes_noise() -> None:
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(5000, 1))
    assert np.std(zero_phase(noise, gaussian_kernel(50.0, TS))) < 0.35 * np.std(noise)


def test_advanced_shifts_and_holds_the_end() -> None:
    x = np.arange(10.0)[:, None]
    assert advanced(x, 0) is x
    assert advanced(x, 3)[:, 0].tolist() == [3, 4, 5, 6, 7, 8, 9, 9, 9, 9]


def record(n: int, rng: np.random.Generator) -> PassRecord:
    e, edot = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    return PassRecord(e, edot, np.zeros((n, 3)), np.zeros((n, 3)))


def test_lead_update_by_hand() -> None:
    rng = np.random.default_rng(1)
    law = EnhancedRailc("railc-lead", 50, (2.0, 3.0, 4.0), (0.5, 0.5, 1.0), GainSchedule(), 0.7, TS, lead=2)
    rec = record(50, rng)
    law.end_pass(rec)
    fb = rec.e * [2.0, 3.0, 4.0] + rec.edot * [0.5, 0.5, 1.0]
    expected = 0.7 * np.vstack([fb[2:], fb[-1:], fb[-1:]])
    np.testing.assert_allclose(law.feedforward, expected, rtol=0, atol=1e-14)


def test_lead_zero_without_filter_is_railc() -> None:
    rng = np.random.default_rng(2)
    mine = EnhancedRailc("railc-lead", 40, (30.0,) * 3, (30.0,) * 3, GainSchedule(), 0.8, TS, lead=0)
    ref = Railc(40, (30.0,) * 3, (30.0,) * 3, GainSchedule(), 0.8)
    for _ in range(2):
        rec = record(40, rng)
        mine.end_pass(rec)
        ref.end_pass(rec)
    np.testing.assert_array_equal(mine.feedforward, ref.feedforward)


def test_q_filter_applies_to_the_whole_profile() -> None:
    rng = np.random.default_rng(3)
    law = EnhancedRailc("railc-q", 400, (1.0,) * 3, (0.0,) * 3, GainSchedule(), 1.0, TS, lead=0, q_cutoff=30.0)
    rec = record(400, rng)
    law.end_pass(rec)
    np.testing.assert_allclose(law.feedforward, zero_phase(rec.e, gaussian_kernel(30.0, TS)), atol=1e-14)


def test_adaptive_alpha_grows_while_improving_and_shrinks_when_not() -> None:
    law = EnhancedRailc("railc-adaptive", 20, (1.0,) * 3, (0.0,) * 3, GainSchedule(), 1.0, TS,
                        adaptive=(0.2, 1.3, 1.1, 0.5))
    zeros = np.zeros((20, 3))

    def pass_with(err: float) -> float:
        law.end_pass(PassRecord(np.full((20, 3), err), zeros, zeros, zeros))
        return law.alpha

    assert pass_with(1.0) == 1.0  # first pass: no trend yet
    assert pass_with(0.5) == pytest.approx(1.1)
    assert pass_with(0.25) == pytest.approx(1.21)
    assert pass_with(0.2) == pytest.approx(1.3)  # capped at alpha_max
    assert pass_with(0.4) == pytest.approx(0.65)
    assert pass_with(0.8) == pytest.approx(0.325)
    assert pass_with(1.6) == pytest.approx(0.2)  # floored at alpha_min


def test_q_cutoff_above_nyquist_is_a_config_error() -> None:
    config = parse_config("[timing]\nsample_time = 0.01\n[learning]\nlaw = 'railc-q'\ninitial = 'zero'\n"
                          "q_cutoff = 80.0\n")
    with pytest.raises(ConfigError, match="q_cutoff"):
        make_law(config, 10)


def test_guard_rolls_back_after_growth_and_halves_alpha() -> None:
    law = Railc(5, (1.0,) * 3, (1.0,) * 3, GainSchedule(), 2.0)
    guard = DivergenceGuard(grow_passes=2, shrink=0.5, recover_aborts=True)
    profiles = []
    # joint 2 grows 2x over pass 1 (beyond the default growth threshold of 1.5x) while the others fall
    for i, rms in enumerate([[1.0, 1, 1], [0.5, 0.5, 0.5], [0.4, 0.8, 0.4], [0.3, 1.0, 0.3]]):
        start = law.state
        profiles.append(start.feedforward.copy())
        law.load_state(LawState(i + 1, law.kp, law.kd, np.full((5, 3), float(i + 1))))  # "learned"
        note = guard.after_pass(i, rms, law, start)
    # pass 1 was best (0.5 everywhere); joint 2 grew in passes 2 and 3 although the others fell
    assert note is not None and "pass 1 ran with" in note and "alpha 2 -> 1" in note
    np.testing.assert_array_equal(law.feedforward, profiles[1])
    assert law.iteration == 4 and law.alpha == 1.0


def test_guard_recovers_learning_trips_only() -> None:
    law = Railc(5, (1.0,) * 3, (1.0,) * 3, GainSchedule(), 1.0)
    law.load_state(LawState(0, law.kp, law.kd, np.ones((5, 3))))
    guard = DivergenceGuard(2, 0.5, recover_aborts=True)
    assert guard.after_abort("drive fault (q1: DRIVE)", law, law.state) is None
    recovery = guard.after_abort("following error on q2: 2.1 outside +-2", law, law.state)
    assert recovery is not None and recovery.goes_on and law.iteration == 1  # the aborted pass used up its index
    off = DivergenceGuard(2, 0.5, recover_aborts=False)
    assert off.after_abort("following error on q2", law, law.state) is None


def short(text: str, passes: int) -> str:
    return text.replace("duration = 6.283185307179586", "duration = 1.0").replace(
        "iterations = 30", f"iterations = {passes}"
    )


def test_guard_demo_recovers_where_plain_railc_aborts(tmp_path) -> None:
    """alpha = 3: without the guard the run ends with an aborted pass; with it, it goes on and
    ends far below the first pass."""
    text = short(shipped("guard-demo.toml"), 8).replace('"var/', f'"{tmp_path}/')
    guarded = parse_config(text)
    plain = with_overrides(
        parse_config(text.replace("[learning.guard]\nenabled = true", "[learning.guard]\nenabled = false"))
    )
    assert guarded.learning.guard.enabled and not plain.learning.guard.enabled
    runs = {}
    for name, config in (("plain", plain), ("guarded", guarded)):
        ref = make_reference(config)
        runs[name] = make_session(config, ref, make_law(config, ref.n_samples)).run(config.run.iterations)
    assert runs["plain"][-1].status == "aborted" and len(runs["plain"]) < 8
    g = runs["guarded"]
    assert len(g) == 8 and any(s.guard for s in g)
    assert g[-1].status == "completed"
    assert max(g[-1].max_abs_error) < 0.2 * max(g[0].max_abs_error)


def scenario_config(tmp_path, **scenario: object) -> object:
    lines = "\n".join(f"{k} = {v!r}".replace("True", "true").replace("False", "false") for k, v in scenario.items())
    text = (CONFIGS / "sim.toml").read_text().replace("duration = 6.283185307179586", "duration = 0.3")
    text = text.replace("[plant.disturbance]", f"[plant.scenario]\n{lines}\n\n[plant.disturbance]")
    return parse_config(text.replace("../var/", f"{tmp_path}/"))


def first_samples(config, passes: int = 2) -> list[np.ndarray]:
    ref = make_reference(config)
    seen: list[np.ndarray] = []
    make_session(config, ref, make_law(config, ref.n_samples), on_pass=lambda s, sig: seen.append(sig.q)).run(passes)
    return seen


def test_reset_error_lands_within_its_bound_and_is_seeded(tmp_path) -> None:
    config = scenario_config(tmp_path, seed=7, reset_error=[1e-3, 2e-3, 3e-3])
    a, b = first_samples(config), first_samples(config)
    ref = make_reference(config)
    offsets = np.array([q[0] - ref.q[0] for q in a])
    assert np.all(np.abs(offsets) <= [1e-3, 2e-3, 3e-3]) and np.any(np.abs(offsets) > 1e-5)
    assert not np.array_equal(offsets[0], offsets[1])  # a new error every pass
    np.testing.assert_array_equal(a[0], b[0])  # same seed, same run


def test_measurement_noise_reaches_q_and_differentiated_qdot(tmp_path) -> None:
    config = scenario_config(tmp_path, seed=1, position_noise=1e-4, velocity_from_position=True)
    ref = make_reference(config)
    got: list = []
    make_session(config, ref, make_law(config, ref.n_samples), on_pass=lambda s, sig: got.append(sig)).run(1)
    sig = got[0]
    clean = first_samples(scenario_config(tmp_path, seed=1))[0]
    noise = sig.q - clean[: len(sig.q)]
    assert 0.3e-4 < np.std(noise[:50]) < 3e-4  # before feedback on the noise moves the state much
    v_from_q = np.diff(sig.q, axis=0) / config.timing.sample_time
    np.testing.assert_allclose(sig.qdot[1:], v_from_q, atol=1e-9)


def test_random_disturbance_phase_changes_each_pass(tmp_path) -> None:
    config = scenario_config(tmp_path, seed=3, random_disturbance_phase=True)
    config = config.model_copy(update={"plant": config.plant.model_copy(
        update={"disturbance": config.plant.disturbance.model_copy(update={"start_iteration": 0})})})
    ref = make_reference(config)
    law = make_law(config, ref.n_samples)
    fixed = make_law(config, ref.n_samples)
    a = first_samples(config, 2)
    plain = config.model_copy(update={"plant": config.plant.model_copy(
        update={"scenario": replace(config.plant.scenario, random_disturbance_phase=False)})})
    b = first_samples(plain, 1)
    assert law.iteration == fixed.iteration == 0
    assert not np.allclose(a[0], b[0])  # pass 0 already has a random phase


def test_mass_scale_changes_the_plant_only(tmp_path) -> None:
    nominal = first_samples(scenario_config(tmp_path), 1)[0]
    heavier = first_samples(scenario_config(tmp_path, mass_scale=[1.2, 0.8, 1.2]), 1)[0]
    assert np.max(np.abs(heavier - nominal)) > 1e-3


def test_guard_does_not_recover_a_trip_during_the_reset(tmp_path) -> None:
    """Rolling back the profile cannot help a reset move that trips (a jammed axis): the run
    must end aborted after the first such pass instead of re-enabling the drives again and again."""
    text = short(shipped("guard-demo.toml"), 6).replace('"var/', f'"{tmp_path}/')
    data = parse_config(text).model_dump()
    data["reset"]["mode"] = "move"
    data["safety"]["following_error_max"] = [1e-4] * 3
    config = Config.model_validate(data)
    ref = make_reference(config)
    session = make_session(config, ref, make_law(config, ref.n_samples))
    summaries = session.run(config.run.iterations)
    assert [s.status for s in summaries] == ["aborted"]
    assert summaries[0].reason.startswith("during reset") and summaries[0].guard is None
    assert session.outcome()[0] == "aborted"
