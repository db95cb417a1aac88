"""The shipped task configs: what their comments say they are (a de-icing-like point-to-point task
with dwells on every joint at 1 ms and at 10 ms, the paper's sinusoid with d3 held still), and
that their passes run and learn. Their own law is noilc; these runs use RAILC from H^0 = 0 so that
they test the tasks, not that law."""

from __future__ import annotations

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_plant_spec, make_reference, make_session
from railc_hil.app.config import Config, load_config
from railc_hil.model import Disturbance, Sinusoid
from tests.conftest import CONFIGS

TASKS = {"task-dwell.toml": 1e-3, "task-hold.toml": 1e-3, "task-dwell-10ms.toml": 1e-2}
PAPERS_DISTURBANCE = Disturbance((Sinusoid(start_iteration=5),))


def rests(qdot: np.ndarray, sample_time: float, at_least: float) -> int:
    """Stretches of at least ``at_least`` s over which the velocity is exactly zero."""
    still = np.concatenate([[False], qdot == 0.0, [False]])
    edges = np.flatnonzero(np.diff(still.astype(int)))
    return int(np.sum((edges[1::2] - edges[::2]) * sample_time >= at_least))


@pytest.mark.parametrize("name", TASKS)
def test_the_law_rate_and_disturbance_are_the_ones_named(name) -> None:
    config = load_config(CONFIGS / name)
    assert config.timing.sample_time == TASKS[name]
    assert (config.learning.law, config.learning.initial, config.learning.guard.enabled) == \
        ("noilc", "inverse-dynamics", True)
    assert make_plant_spec(config).disturbance == PAPERS_DISTURBANCE


@pytest.mark.parametrize("name", ["task-dwell.toml", "task-dwell-10ms.toml"])
def test_the_dwell_task_rests_on_every_joint_and_at_both_ends(name) -> None:
    config = load_config(CONFIGS / name)
    ref = make_reference(config)
    for end in (0, -1):
        np.testing.assert_array_equal(ref.q[end], config.reference.start)
        assert not ref.qdot[end].any() and not ref.qddot[end].any()
    for j in range(ref.n_axes):
        assert rests(ref.qdot[:, j], ref.sample_time, 0.3) >= 2, j  # a dwell on the way and at home
    assert np.ptp(ref.q, axis=0).min() >= 0.4  # and every joint moves


def test_the_dwell_tasks_at_both_rates_are_one_task() -> None:
    fast, slow = (make_reference(load_config(CONFIGS / n)) for n in ("task-dwell.toml", "task-dwell-10ms.toml"))
    np.testing.assert_allclose(fast.q[::10], slow.q, atol=1e-12)


def test_the_hold_task_holds_d3_still_and_runs_the_papers_sinusoid_on_q1_q2() -> None:
    ref = make_reference(load_config(CONFIGS / "task-hold.toml"))
    paper = make_reference(load_config(CONFIGS / "sim.toml"))
    np.testing.assert_array_equal(ref.q[:, 2], 0.2)
    assert not ref.qdot[:, 2].any() and not ref.qddot[:, 2].any()
    np.testing.assert_array_equal(ref.q[:, :2], paper.q[:, :2])


@pytest.mark.parametrize("name", TASKS)
def test_railc_learns_each_task_through_the_disturbances_onset(name) -> None:
    data = load_config(CONFIGS / name).model_dump()
    data["learning"].update(law="railc", initial="zero", guard={"enabled": False})
    config = Config.model_validate(data)
    reference = make_reference(config)
    summaries = make_session(config, reference, make_law(config, reference.n_samples)).run(7)
    assert [s.status for s in summaries] == ["completed"] * 7
    errors = np.array([s.max_abs_error for s in summaries])
    assert np.all(errors[4] < errors[0] / 3), errors  # learning before the onset
    assert np.any(errors[5] > errors[4] * 3), errors  # the disturbance from pass 5 is felt
    assert np.all(errors[6] < errors[5]), errors  # and learned from
