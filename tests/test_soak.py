"""bench/soak.py's judgement: a config with a random disturbance phase is judged over several
seeds, its means pooled; any seed's saturated sample or abort still misses. And the setting the
soak asked of configs/scenario-noisy.toml: a learning gain that does not replay each pass's
random disturbance into the profile's peaks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.soak import CONFIGS, DEFAULT_PASSES, PASSES, SEEDS, Job, Run, daemon_defaults, grouped, jobs
from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.app.config import Config, load_config

NOISY = "scenario-noisy.toml"


def run(seed: int | None, late: float, config: str = NOISY, saturated: int = 0) -> Run:
    """A run at 1.0 on passes 0..-21 and ``late`` on its last 20, two joints."""
    passes = PASSES.get(config, DEFAULT_PASSES)
    e = np.ones((passes, 2))
    e[-20:] = late
    return Run(Job(config, "default", None, seed), "noilc", "sim", e, saturated, 0, 0, 1.0)


def test_the_noisy_config_runs_one_job_per_seed_and_law() -> None:
    out = [j for j in jobs([NOISY, "sim.toml"], None) if j.config == NOISY]
    assert [(j.law, j.seed) for j in out] == [(law, s) for law in ("default", "own") for s in SEEDS[NOISY]]
    assert [j.seed for j in jobs(["sim.toml"], None)] == [None, None]


def test_one_seed_above_the_bound_misses_and_pooled_seeds_are_judged_on_their_mean() -> None:
    alone = grouped([run(1, 1.2)])
    assert not alone[0].meets
    pooled = grouped([run(1, 1.2), run(2, 0.9)])  # mean of the last 20 over both seeds: 1.05
    assert len(pooled) == 1 and pooled[0].meets
    np.testing.assert_allclose(pooled[0].ratio, 1.05)
    assert grouped([run(1, 1.3), run(2, 1.0)])[0].ratio[0] > 1.1  # pooling does not hide a mean of 1.15


def test_a_saturated_sample_in_any_seed_misses() -> None:
    assert not grouped([run(1, 1.0), run(2, 1.0, saturated=1)])[0].meets


def test_runs_of_different_configs_are_judged_apart() -> None:
    out = grouped([run(None, 1.2, "sim.toml"), run(1, 0.9)])
    assert [(r.job.config, r.meets) for r in out] == [("sim.toml", False), (NOISY, True)]


def saturated_in_noisy_passes(tmp_path: Path, gamma: float | None, passes: int = 35) -> int:
    """Saturated samples of the daemon's law on scenario-noisy.toml, seed 11 (gamma None: the config's)."""
    data = daemon_defaults(load_config(CONFIGS / NOISY)).model_dump()
    data["plant"]["scenario"]["seed"] = 11
    data["store"]["path"], data["output"]["plots"] = str(tmp_path / f"{gamma}.sqlite"), False
    if gamma is not None:
        data["learning"]["noilc"]["gamma"] = gamma
    config = Config.model_validate(data)
    reference = make_reference(config)
    summaries = make_session(config, reference, make_law(config, reference.n_samples, reference=reference)).run(passes)
    assert [s.status for s in summaries] == ["completed"] * passes
    return sum(sum(s.saturated_samples) for s in summaries)


def test_the_noisy_configs_gamma_keeps_the_random_disturbance_off_the_torque_limit(tmp_path: Path) -> None:
    """At gamma 1 what a pass learns of its random disturbance is replayed into the next pass's
    profile and on this draw a sample hits the limit (pass 18); at the config's 0.25, none."""
    assert load_config(CONFIGS / NOISY).learning.noilc.gamma < 1
    assert saturated_in_noisy_passes(tmp_path, 1.0) > 0
    assert saturated_in_noisy_passes(tmp_path, None) == 0
