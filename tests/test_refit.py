"""`[learning] model = "identified"` (railc_hil/app/refit.py): the law's model re-fitted between
passes, the start from the fit's inverse dynamics, the gain check at the fit, and end to end on a
plant lighter than the model."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_model_loop, make_reference, make_session
from railc_hil.app.config import ConfigError, load_config, parse_config
from railc_hil.app.refit import ModelRefit, learning_hook, model_refit
from railc_hil.control.laws import PassRecord
from railc_hil.report.table1 import PAPER
from tests.conftest import CONFIGS
from tests.test_cli import railc
from tests.test_identification import MODEL, MODEL_FRICTION, run_pass

ROW = np.array(PAPER["railc"][15])  # the paper's RAILC row, 3.4e-5 / 1.3e-5 / 5.6e-5


def overlay(tmp_path: Path, text: str, base: str = "sim.toml", name: str = "c.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'extends = "{CONFIGS / base}"\n[store]\npath = "var/s.sqlite"\n[output]\nplots = false\n{text}')
    return path


def identified(model: str = "identified") -> str:
    return f'[learning]\nlaw = "noilc"\ninitial = "inverse-dynamics"\nmodel = "{model}"\n'


def run(config_path: Path, passes: int) -> tuple[np.ndarray, ModelRefit | None]:
    config = load_config(config_path)
    reference = make_reference(config)
    refit = model_refit(config, reference)
    law = make_law(config, reference.n_samples, reference=reference)
    session = make_session(config, reference, law, on_learned=learning_hook(refit, law, None))
    errors = np.array([s.max_abs_error for s in session.run(passes)], float)
    return errors, refit


def test_identified_converges_at_least_as_well_on_a_lighter_arm(tmp_path) -> None:
    """The paper's sinusoid at 1 ms, the plant's masses at 0.7 of the model's: the fit after pass 0
    restarts from the fitted model's inverse dynamics and is at the paper's row from pass 1 on,
    where the nominal model needs until after pass 4; the disturbance from pass 5 on costs both
    the same."""
    plant = "[plant.scenario]\nmass_scale = [0.7, 0.7, 0.7]\n"
    nominal, _ = run(overlay(tmp_path, identified("nominal") + plant, name="n.toml"), 6)
    fitted, refit = run(overlay(tmp_path, identified() + plant, name="i.toml"), 6)
    assert refit is not None and refit.fit is not None
    for name, value in (("m1", 2.1), ("m2", 1.4), ("m3", 1.75)):
        assert refit.fit.value(name) == pytest.approx(value, rel=1e-3)
    np.testing.assert_array_equal(fitted[0], nominal[0])  # pass 0 ran the nominal start in both
    assert np.all(fitted[1:5] <= ROW) and not np.all(nominal[1] <= ROW)
    assert np.all(fitted[1:5] < nominal[1:5] / 10)
    assert np.all(fitted[5] <= 1.1 * nominal[5])


def identified_noilc(base: str = "sim.toml", gains: str = "") -> tuple:
    """(config, reference, law, refit, hook) of an identified noilc run of a shipped config."""
    config = parse_config(f'extends = "{CONFIGS / base}"\n{gains}[learning]\nlaw = "noilc"\n'
                          'initial = "inverse-dynamics"\nmodel = "identified"\n', "c.toml", Path("/"))
    reference = make_reference(config)
    law = make_law(config, reference.n_samples, reference=reference)
    refit = model_refit(config, reference)
    return config, reference, law, refit, learning_hook(refit, law, None)


def simulated_record(reference, mass_scale, kp=(200.0, 200.0, 200.0), kd=(30.0, 30.0, 30.0)) -> PassRecord:
    """One pass of the emulator's plant (the de-icing arm, masses scaled, eq. (29)'s friction) as
    the law would get it (what the re-fit reads: q and the torque)."""
    measured = run_pass(MODEL.with_masses_scaled(mass_scale), MODEL_FRICTION, reference.q, reference.qdot, kp, kd,
                        ts=reference.sample_time)
    e = reference.q - measured.q
    return PassRecord(e, np.gradient(e, reference.sample_time, axis=0), measured.tau, measured.tau, measured.q)


def test_a_fit_that_does_not_move_leaves_the_law_alone() -> None:
    config, reference, law, refit, hook = identified_noilc()
    solution = law.solution
    assert hook(simulated_record(reference, (1.0, 1.0, 1.0))) is None  # the nominal arm fitted: nothing moved
    assert law.solution is solution and refit.config is config


def test_a_moved_fit_relinearises_and_restarts_from_its_inverse_dynamics() -> None:
    config, reference, law, refit, hook = identified_noilc()
    before = law.solution
    note = hook(simulated_record(reference, (0.8, 1.3, 1.1)))
    assert note is not None and "noilc re-linearised" in note and "the next pass from its inverse dynamics" in note
    assert law.solution is not before and not np.allclose(law.solution.k, before.k)
    assert refit.config.model.m2 == pytest.approx(2.6, rel=1e-3)
    start = make_model_loop(refit.config, reference).feedforward(reference.q, reference.qdot, reference.qddot)
    np.testing.assert_array_equal(law.feedforward, start)
    again = hook(simulated_record(reference, (0.8, 1.3, 1.1)))
    assert again is None  # the same arm again: the fit stays where it is


def test_the_arm_as_fitted_is_checked_against_the_gains(caplog) -> None:
    """Gains stable over the model's box [0.7, 1.4] but not for an arm at half its masses: when the
    fit finds such an arm, the gain check at the fit says so."""
    _, reference, _, _, hook = identified_noilc("paper-10ms.toml", "[gains]\nkp = [15.0, 6.0, 9.0]\n"
                                                                   "kd = [15.0, 6.0, 9.0]\n")
    with caplog.at_level(logging.WARNING, logger="railc_hil.app.refit"):
        hook(simulated_record(reference, (0.5, 0.5, 0.5), kp=(10.0, 4.0, 6.0), kd=(10.0, 4.0, 6.0)))
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith("the arm as fitted: gains Kp = [15.0, 6.0, 9.0], Kd = [15.0, 6.0, 9.0] make the sampled "
                           "loop unstable")


def test_velocity_mode_cannot_be_identified() -> None:
    with pytest.raises(ConfigError, match="learning.model: 'identified' fits the arm to its torques"):
        parse_config(f'extends = "{CONFIGS / "dmc2610.toml"}"\n[learning]\nmodel = "identified"\n', "c.toml",
                     Path("/"))


def test_resuming_an_identified_run_checks_the_gains_at_the_fit(tmp_path) -> None:
    """Gains twice paper-10ms.toml's are unstable for the lightest arm of the model's box, so run
    refuses them; on a plant 1.4x the model's an identified run (started with --allow-unstable on
    the emulator) has fitted that arm, and resuming it checks the gains there and goes on."""
    text = ("[gains]\nkp = [20.0, 8.0, 12.0]\nkd = [20.0, 8.0, 12.0]\n[plant.scenario]\nmass_scale = [1.4, 1.4, 1.4]\n"
            + identified())
    cfg = overlay(tmp_path, text, "paper-10ms.toml")
    refused = railc("run", "--config", str(cfg), "--iterations", "2", "-q", cwd=tmp_path)
    assert refused.returncode == 2 and "make the sampled loop unstable" in refused.stderr
    first = railc("run", "--config", str(cfg), "--iterations", "2", "-q", "--allow-unstable", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    resumed = railc("run", "--config", str(cfg), "--iterations", "4", "-q", "--resume", "1", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert "unstable" not in resumed.stderr
    nominal = overlay(tmp_path, text.replace('model = "identified"', 'model = "nominal"'), "paper-10ms.toml", "n.toml")
    again = railc("run", "--config", str(nominal), "--iterations", "6", "-q", "--resume", "2", cwd=tmp_path)
    assert again.returncode == 2 and "make the sampled loop unstable" in again.stderr


def test_a_model_update_that_fails_leaves_the_run_going(caplog) -> None:
    """An on_learned hook (the re-fit) that raises is logged and the model in use stays; the
    passes that ran are the run's as ever."""
    config = parse_config(f'extends = "{CONFIGS / "sim.toml"}"\n[timing]\nduration = 0.5\n', "c.toml", Path("/"))
    reference = make_reference(config)
    law = make_law(config, reference.n_samples, reference=reference)

    def failing(record: PassRecord) -> str | None:
        raise ValueError("arm parameter m1 must be a positive finite number, got -0.069")

    with caplog.at_level(logging.INFO, logger="railc_hil.runtime.session"):
        summaries = make_session(config, reference, law, on_learned=failing).run(3)
    assert [s.status for s in summaries] == ["completed"] * 3
    assert sum("model update failed (ValueError: arm parameter m1" in r.getMessage() for r in caplog.records) == 3
