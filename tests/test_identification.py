"""Identification of the arm's masses and friction (railc_hil/model/identification.py) against the
emulator's plant (sim_backend/plant.py, which integrates friction with its stick phases), and
`railc-hil identify` end to end."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from railc_hil.app.config import effective_toml, parse_config
from railc_hil.data.metrics import summarize
from railc_hil.data.signals import PassSignals
from railc_hil.data.store import Store, StoredProfile
from railc_hil.model import ArmParameters, DeicingArm, ViscousCoulombFriction
from railc_hil.model.identification import (
    IdentificationError,
    MeasuredPass,
    fitted,
    identify,
    velocity_noise,
)
from railc_hil.model.planar_arm import PlanarTwoLinkArm
from sim_backend.plant import Plant
from tests.conftest import CONFIGS
from tests.descriptors import descriptor
from tests.test_cli import railc

TS = 1e-3
MODEL = DeicingArm()
MODEL_FRICTION = ViscousCoulombFriction()  # eq. (29)
# the plant: masses 0.8-1.3x and friction 1.5-2x the model's (issue 22's target)
PLANT = MODEL.with_masses_scaled((0.8, 1.3, 1.1))
PLANT_FRICTION = ViscousCoulombFriction((30.0, 8.0, 7.0), (1.6, 3.0, 4.0))
TRUTH = {"m1": 2.4, "m2": 2.6, "m3": 2.75, "viscous": (30.0, 8.0, 7.0), "coulomb": (1.6, 3.0, 4.0)}


def sinusoid(duration: float, amplitude=(1.0, 1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(int(round(duration / TS)) + 1) * TS
    a = np.asarray(amplitude)
    return a * np.column_stack([np.sin(2 * t), np.cos(2 * t), np.sin(2 * t)]), \
        a * np.column_stack([2 * np.cos(2 * t), -2 * np.sin(2 * t), 2 * np.cos(2 * t)])


def run_pass(arm, friction, q_d: np.ndarray, v_d: np.ndarray, kp=(200.0, 200.0, 200.0), kd=(30.0, 30.0, 30.0),
             noise: float = 0.0, seed: int = 0, ts: float = TS) -> MeasuredPass:
    """One pass of the emulator's plant under a PD on the reference plus the model's gravity,
    the torque held over each sample (integrated in 1 ms RK4 steps); measured q with white noise,
    the PD's velocity then the backward difference of the noisy q (as [plant.scenario]
    velocity_from_position does)."""
    plant = Plant(arm, friction, None)
    plant.set_state(tuple(q_d[0]), tuple(v_d[0]))
    rng = np.random.default_rng(seed)
    q, v, tau = (np.empty_like(q_d) for _ in range(3))
    previous = None
    for k in range(len(q_d)):
        q_true, v_true = np.array(plant.q), np.array(plant.qdot)
        q[k] = q_true + (rng.normal(0.0, noise, q_true.shape) if noise else 0.0)
        v[k] = (q[k] - previous) / ts if noise and previous is not None else v_true
        previous = q[k]
        tau[k] = np.asarray(kp) * (q_d[k] - q[k]) + np.asarray(kd) * (v_d[k] - v[k]) + MODEL.gravity(q_d[k])
        plant.step(tuple(tau[k]), ts, max(1, round(ts / TS)))
    return MeasuredPass(q, tau, ts)


PAPER = sinusoid(2 * math.pi)
CLEAN = [run_pass(PLANT, PLANT_FRICTION, *PAPER)]


def relative_errors(fit) -> dict[str, float]:
    out = {name: fit.value(name) / TRUTH[name] - 1 for name in ("m1", "m2", "m3")}
    for what in ("viscous", "coulomb"):
        for j in range(3):
            out[f"{what}[{j}]"] = fit.value(f"{what}[{j}]") / TRUTH[what][j] - 1
    return out


def test_recovers_the_plants_masses_and_friction() -> None:
    """Noise-free, one pass: every parameter within 0.05 %, where a wrong regressor column (a
    term of D, C or G, the window's weights or the held torque's integral) is off by percents."""
    fit = identify(MODEL, MODEL_FRICTION, CLEAN)
    errors = relative_errors(fit)
    assert max(abs(e) for e in errors.values()) < 5e-4, errors
    arm, friction = fitted(MODEL, MODEL_FRICTION, fit)
    assert arm.params.m2 == pytest.approx(2.6, rel=1e-4) and friction.coulomb[2] == pytest.approx(4.0, rel=1e-4)


def test_zoh_torque_integral_matters() -> None:
    """The same data with the torque taken at the sample instants (trapezoid, as if it were not
    held) biases the fit: the half-sample lag of the hold is what the exact integral removes."""
    shifted = [MeasuredPass(m.q, np.vstack([0.5 * (m.tau[1:] + m.tau[:-1]), m.tau[-1:]]), TS)
               for m in CLEAN]
    assert max(abs(e) for e in relative_errors(identify(MODEL, MODEL_FRICTION, shifted)).values()) > 1e-3


def test_a_planar_arm_is_fitted_through_its_own_declaration() -> None:
    model = PlanarTwoLinkArm()
    plant = model.with_masses_scaled((1.25, 0.85))
    friction = ViscousCoulombFriction((3.0, 1.5), (0.6, 0.4))
    t = np.arange(4001) * TS
    q_d = np.column_stack([0.8 * np.sin(1.5 * t), 0.6 * np.cos(2.5 * t)])
    v_d = np.column_stack([1.2 * np.cos(1.5 * t), -1.5 * np.sin(2.5 * t)])
    p = Plant(plant, friction, None)
    p.set_state(tuple(q_d[0]), tuple(v_d[0]))
    q, v, tau = (np.empty_like(q_d) for _ in range(3))
    for k in range(len(t)):
        q[k], v[k] = p.q, p.qdot
        tau[k] = 80 * (q_d[k] - q[k]) + 10 * (v_d[k] - v[k]) + model.gravity(q_d[k])
        p.step(tuple(tau[k]), TS, 1)
    fit = identify(model, ViscousCoulombFriction((2.0, 2.0), (0.0, 0.0)), [MeasuredPass(q, tau, TS)])
    assert fit.names == ("m1", "m2", "viscous[0]", "viscous[1]", "coulomb[0]", "coulomb[1]")
    np.testing.assert_allclose(fit.values, [1.25, 0.85, 3.0, 1.5, 0.6, 0.4], rtol=1e-3)


def test_standard_errors_shrink_with_more_passes() -> None:
    noisy = [run_pass(PLANT, PLANT_FRICTION, *PAPER, noise=1e-5, seed=s) for s in range(4)]
    one, four = identify(MODEL, MODEL_FRICTION, noisy[:1]), identify(MODEL, MODEL_FRICTION, noisy)
    ratio = four.std_errors / one.std_errors
    assert np.all((ratio > 0.3) & (ratio < 0.75)), ratio  # about 1/sqrt(4)
    errors = relative_errors(four)
    assert all(abs(errors[m]) < 0.03 for m in ("m1", "m2", "m3")), errors  # the masses within 3 %
    assert all(abs(e) < 0.1 for e in errors.values()), errors  # friction within 10 %
    for name in four.names:  # the errors are what the standard errors say they are
        assert abs(four.value(name) - truth_of(name)) < 4 * four.std_error(name), name


def truth_of(name: str) -> float:
    if "[" in name:
        what, j = name[:-1].split("[")
        return TRUTH[what][int(j)]
    return TRUTH[name]


def test_velocity_noise_estimate() -> None:
    rng = np.random.default_rng(2)
    smooth = np.sin(np.arange(5000) * TS)[:, None]
    noisy = smooth + rng.normal(0, 0.01, smooth.shape)
    assert velocity_noise(noisy)[0] == pytest.approx(0.01, rel=0.1)
    assert velocity_noise(smooth)[0] < 1e-6


def test_a_joint_held_still_leaves_its_friction_unknown() -> None:
    """d3 at rest all pass (held by its friction): its viscous and Coulomb coefficients are not
    fitted (not guessed), the masses still are, from the other joints' equations."""
    held = [run_pass(PLANT, PLANT_FRICTION, *sinusoid(2 * math.pi, (1.0, 1.0, 0.0)))]
    fit = identify(MODEL, MODEL_FRICTION, held)
    assert fit.per_joint[2] == 0
    assert [n for n, ok in zip(fit.names, fit.identified) if not ok] == ["viscous[2]", "coulomb[2]"]
    for name in ("m1", "m2", "m3", "viscous[0]", "viscous[1]", "coulomb[0]", "coulomb[1]"):
        assert fit.value(name) == pytest.approx(truth_of(name), rel=2e-3), name
    _, friction = fitted(MODEL, MODEL_FRICTION, fit)
    assert friction.coulomb[2] == MODEL_FRICTION.coulomb[2]  # the model's value kept


def test_rest_to_rest_motion_with_dwells() -> None:
    """Each joint moves, stops and dwells (stuck against its friction while the PD holds it), so
    a window with a stop gives that joint no equation; what is left fits."""
    t = np.arange(6001) * TS
    s = np.clip((t % 3.0) / 1.0, 0, 1)  # 1 s move, 2 s dwell, every 3 s; alternating direction
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    dblend = (30 * s**2 - 60 * s**3 + 30 * s**4) * (s < 1)
    direction = np.where((t // 3.0) % 2 == 0, 1.0, -1.0)
    start = np.where(direction > 0, 0.0, 1.0)
    amplitude = np.array([1.0, 0.5, 0.3])
    q_d = (start + direction * blend)[:, None] * amplitude
    v_d = (direction * dblend)[:, None] * amplitude
    fit = identify(MODEL, MODEL_FRICTION, [run_pass(PLANT, PLANT_FRICTION, q_d, v_d)])
    assert 0 < max(fit.per_joint) < 30  # most windows dropped: the joints dwell two thirds of the time
    errors = relative_errors(fit)
    assert max(abs(e) for e in errors.values()) < 2e-3, errors


def test_an_arm_not_linear_in_what_it_declares_is_refused() -> None:
    class Declares(DeicingArm):
        identifiable = ("m2", "l2")

        def with_parameters(self, **values: float) -> Declares:
            from dataclasses import replace
            return Declares(replace(self.params, **values))

    with pytest.raises(IdentificationError, match="not linear in m2, l2"):
        identify(Declares(ArmParameters()), MODEL_FRICTION, CLEAN)


def test_too_little_data_is_one_clear_error() -> None:
    short = [MeasuredPass(m.q[:150], m.tau[:150], TS) for m in CLEAN]
    with pytest.raises(IdentificationError, match=r"a pass of 150 samples is shorter than one window \(202 samples"):
        identify(MODEL, MODEL_FRICTION, short)
    few = [MeasuredPass(m.q[:1001], m.tau[:1001], TS) for m in CLEAN]
    with pytest.raises(IdentificationError, match=r"too few equations, [0-5] \+ [0-5] \+ [0-5] over the joints"):
        identify(MODEL, MODEL_FRICTION, few)


# -- `railc-hil identify` ------------------------------------------------------------------------

PLANT_OVERLAY = """
[learning]
initial = "inverse-dynamics"
[plant.scenario]
mass_scale = [0.8, 1.3, 1.1]
[plant.friction]
viscous = [30.0, 8.0, 7.0]
coulomb = [1.6, 3.0, 4.0]
[output]
plots = false
"""


def test_identify_prints_the_fit_and_a_snippet_and_json(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'extends = "{CONFIGS / "sim.toml"}"\n[store]\npath = "var/s.sqlite"\n{PLANT_OVERLAY}')
    assert railc("run", "--config", str(cfg), "--law", "pd", "--iterations", "2", "-q", cwd=tmp_path).returncode == 0
    done = railc("identify", "1", "--config", str(cfg), "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    (line,) = done.stdout.splitlines()
    got = json.loads(line)
    assert {"m1", "m2", "m3", "viscous", "coulomb", "std_errors", "nominal", "passes"} <= set(got)
    assert got["passes"] == [0, 1] and got["not_identified"] == []
    for name in ("m1", "m2", "m3"):
        assert got[name] == pytest.approx(TRUTH[name], rel=1e-3) and 0 < got["std_errors"][name] < 1e-2
    assert got["viscous"] == pytest.approx(list(TRUTH["viscous"]), rel=1e-3)
    assert got["coulomb"] == pytest.approx(list(TRUTH["coulomb"]), rel=1e-3)
    assert len(got["std_errors"]["coulomb"]) == 3 and got["nominal"]["m2"] == 2.0
    human = railc("identify", "1", "--config", str(cfg), "--passes", "1", cwd=tmp_path)
    assert human.returncode == 0, human.stderr
    snippet = human.stdout[human.stdout.index("[model]\n"):]
    pasted = parse_config(snippet)  # the snippet is a config of its own
    assert pasted.model.m3 == pytest.approx(2.75, rel=1e-3) and pasted.model.friction.viscous[0] == \
        pytest.approx(30.0, rel=1e-3)


@pytest.mark.parametrize(("args", "message"), [
    (("identify", "9"), "no run 9"),
    (("identify", "1", "--passes", "4"), "run 1 has no iteration 4"),
    (("identify", "1", "--window", "0"), "argument --window: '0' is not a number > 0"),
])
def test_identify_bad_input_is_one_line(tmp_path, args, message) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'extends = "{CONFIGS / "sim.toml"}"\n[store]\npath = "var/s.sqlite"\n[timing]\nduration = 0.5\n'
                   "[output]\nplots = false\n")
    assert railc("run", "--config", str(cfg), "--iterations", "1", "-q", cwd=tmp_path).returncode == 0
    done = railc(*args, "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1 and message in done.stderr, done.stderr


def test_identify_refuses_too_few_samples(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'extends = "{CONFIGS / "sim.toml"}"\n[store]\npath = "var/s.sqlite"\n[timing]\nduration = 0.5\n'
                   "[output]\nplots = false\n")
    assert railc("run", "--config", str(cfg), "--iterations", "1", "-q", cwd=tmp_path).returncode == 0
    done = railc("identify", "1", "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == 2
    (line,) = done.stderr.splitlines()
    assert re.fullmatch(r"error: identification: too few equations, [0-5] \+ [0-5] \+ [0-5] over the joints \(a "
                        r"joint's count only from 6, and twice the 9 parameters in all\): longer or more passes, or "
                        r"more motion", line), line


def test_identify_refuses_a_velocity_mode_run(tmp_path) -> None:
    """A DMC2610 run (stored as the daemon stores one): its tau is a velocity command."""
    config = parse_config((CONFIGS / "dmc2610.toml").read_text(), "dmc2610.toml", CONFIGS)
    config = config.model_copy(update={"store": config.store.model_copy(update={"path": tmp_path / "s.sqlite"})})
    n = 20
    zeros = np.zeros((n, 3))
    signals = PassSignals(zeros, zeros, zeros, zeros, zeros, zeros, zeros, zeros, (0, 0, 0))
    with Store(tmp_path / "s.sqlite") as store:
        run = store.create_run(descriptor("noilc", "dmc2610", 3, 1e-3, n, "velocity"), effective_toml(config))
        profile = StoredProfile(run, 0, (30.0,) * 3, (0.3,) * 3, 1e-3, zeros)
        store.commit_iteration(run, summarize(signals, 0, "noilc", (30.0,) * 3, (0.3,) * 3), profile,
                               signals.stored())
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[store]\npath = "{tmp_path / "s.sqlite"}"\n')
    done = railc("identify", "1", "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.splitlines() == ["error: run 1: backend 'dmc2610' commands velocity (learning.command_mode = "
                                        "'velocity'): the drives' torque is not measured, so there is nothing to fit "
                                        "it to"]


def test_the_command_line_default_window_is_the_fits() -> None:
    from railc_hil.app.cli import IDENTIFY_WINDOW
    from railc_hil.model.identification import WINDOW

    assert IDENTIFY_WINDOW == WINDOW


def test_a_fitted_mass_below_zero_never_reaches_the_model() -> None:
    """m1 barely excited (q1 at 10 ms on a rest-to-rest task fitted -0.069 kg within its standard
    error): the model keeps its own m1 and takes the rest of the fit."""
    from railc_hil.model.identification import Fit, fitted, nominal_values, usable

    values = nominal_values(MODEL, MODEL_FRICTION)
    values[0], values[1] = -0.069, 1.1 * values[1]
    fit = Fit(("m1", "m2", "m3", "b1", "b2", "b3", "c1", "c2", "c3"), values, np.full(9, 0.1), 100,
              (40, 30, 30), (0.0, 0.0, 0.0), 2)
    assert usable(MODEL, fit).tolist() == [False] + [True] * 8
    arm, _ = fitted(MODEL, MODEL_FRICTION, fit)
    assert arm.params.m1 == MODEL.params.m1 and arm.params.m2 == pytest.approx(values[1])


def test_a_fit_with_a_mass_or_friction_below_zero_is_implausible() -> None:
    """The re-fit's refusal (railc_hil/app/refit.py): a fit of a very different arm is plausible,
    a negative friction coefficient or a mass at zero (a disturbance taken up by the parameters)
    is not, and each reason names its parameter."""
    from railc_hil.model.identification import Fit, implausible, nominal_values

    names = ("m1", "m2", "m3", "b1", "b2", "b3", "c1", "c2", "c3")

    def fit_of(values: np.ndarray) -> Fit:
        return Fit(names, values, np.full(9, 0.1), 100, (40, 30, 30), (0.0, 0.0, 0.0), 2)

    heavy = nominal_values(MODEL, MODEL_FRICTION)
    heavy[:3] *= (0.5, 2.0, 1.0)
    assert implausible(MODEL, fit_of(heavy)) == []
    wrong = heavy.copy()
    wrong[1], wrong[6] = 0.0, -2.1
    assert implausible(MODEL, fit_of(wrong)) == ["m2 0 <= 0", "c1 -2.1 < 0"]
