"""The experiment's outcome on the shipped configs: convergence and pinned converged errors."""

from __future__ import annotations

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_reference, make_session, with_overrides
from railc_hil.app.config import Config, load_config
from railc_hil.data.metrics import IterationSummary
from tests.conftest import CONFIGS, with_papers_law


def run(config: Config) -> list[IterationSummary]:
    reference = make_reference(config)
    return make_session(config, reference, make_law(config, reference.n_samples)).run(config.run.iterations)


@pytest.fixture(scope="module")
def default_runs() -> dict[str, list[IterationSummary]]:
    config = load_config(CONFIGS / "sim.toml")
    return {law: run(with_overrides(config, law=law)) for law in ("railc", "asl-pd")}


@pytest.fixture(scope="module")
def paper_10ms_runs() -> dict[str, list[IterationSummary]]:
    config = load_config(CONFIGS / "paper-10ms.toml")  # it ships noilc: the paper's laws from zero here
    return {law: run(with_papers_law(config, law)) for law in ("railc", "asl-pd")}


def reduction(summaries: list[IterationSummary]) -> np.ndarray:
    return np.array(summaries[0].max_abs_error) / np.array(summaries[15].max_abs_error)


@pytest.mark.parametrize("law", ["railc", "asl-pd"])
def test_100x_at_1khz_within_limits(default_runs, law) -> None:
    summaries = default_runs[law]
    assert np.all(reduction(summaries) >= 100), reduction(summaries)
    assert all(s.saturated_samples == [0, 0, 0] for s in summaries)


@pytest.mark.parametrize("law", ["railc", "asl-pd"])
def test_10x_at_10ms(paper_10ms_runs, law) -> None:
    assert np.all(reduction(paper_10ms_runs[law]) >= 10), reduction(paper_10ms_runs[law])


def test_iteration_zero_matches_independent_check(default_runs) -> None:
    """paper-check.md, friction and gravity on: 0.43 / 0.48 / 0.98 (2 significant figures)."""
    for law in ("railc", "asl-pd"):
        assert default_runs[law][0].max_abs_error == pytest.approx([0.43, 0.48, 0.98], rel=0.02)


# An independent implementation (paper-check.md, constant gains, ZOH at 1 ms) found these at
# iterations 10 and 15. Its figures have two significant digits, so they carry up to ~4 %
# rounding; 6 % admits that, while four RK4 substeps instead of one move them by under 1 %.
INDEPENDENT = {
    "railc": {10: [1.3e-3, 5.0e-4, 2.1e-3], 15: [2.5e-4, 2.6e-4, 1.4e-3]},
    "asl-pd": {10: [3.2e-4, 3.6e-4, 1.7e-3], 15: [2.1e-4, 2.3e-4, 1.1e-3]},
}
# Our own converged values. The run is deterministic double-precision arithmetic; 1e-4
# relative leaves room for libm differences between machines, amplified over 100 k steps
# through the Coulomb discontinuity, and still flags any change to the code path.
PINNED = {
    "railc": [2.472125e-04, 2.628516e-04, 1.358075e-03],
    "asl-pd": [2.089971e-04, 2.251134e-04, 1.119456e-03],
}


@pytest.mark.parametrize("law", ["railc", "asl-pd"])
def test_converged_errors_match_independent_check(default_runs, law) -> None:
    for it, expected in INDEPENDENT[law].items():
        assert default_runs[law][it].max_abs_error == pytest.approx(expected, rel=0.06)


@pytest.mark.parametrize("law", ["railc", "asl-pd"])
def test_converged_errors_pinned(default_runs, law) -> None:
    assert default_runs[law][15].max_abs_error == pytest.approx(PINNED[law], rel=1e-4)
