"""Learning where joints rest: the linearisation of noilc where a joint is held by its friction
or leaves rest, the run that goes on through a failed update, and exit 2 never after motion."""

from __future__ import annotations

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_model_loop, make_reference, make_session
from railc_hil.app.cli import main
from railc_hil.app.config import parse_config
from railc_hil.control import noilc
from railc_hil.data.store import Store
from tests.conftest import CONFIGS

NOILC = 'law = "noilc"\ninitial = "inverse-dynamics"'


def overlay(tmp_path, body: str, passes: int = 8, name: str = "sim.toml") -> str:
    return (f'extends = "{CONFIGS / name}"\n[run]\niterations = {passes}\n'
            f'[store]\npath = "{tmp_path}/railc-hil.sqlite"\n[output]\nplots = false\n{body}\n')


D3_STILL = '[reference]\namplitude = [1.0, 1.0, 0.0]\n'  # the paper's sinusoid on q1, q2; d3 held at 0
STEP = '[reference]\nkind = "step"\namplitude = [1.0, 0.8, 0.5]\nperiod = 6.283185307179586\nrise_time = 1.0\n'


@pytest.mark.parametrize("reference", [D3_STILL, STEP], ids=["d3-held-still", "rest-to-rest"])
def test_the_linearised_loop_is_stable_where_joints_rest(tmp_path, reference: str) -> None:
    """The exact sign's finite difference at a joint at rest made these loops' spectral radius
    2000-5000 at every sample of a dwell; held in its friction regime, nothing exceeds 1."""
    config = parse_config(overlay(tmp_path, f"[learning]\n{NOILC}\n{reference}"))
    ref = make_reference(config)
    loop = make_model_loop(config, ref)
    x, w = loop.operating_point(ref.q, ref.qdot, ref.qddot)
    a, b, _ = noilc.linearise(loop, x, w)
    radius = np.max(np.abs(np.linalg.eigvals(noilc.closed_loop(a, b, tuple(config.gains.kp), tuple(config.gains.kd)))),
                    axis=1)
    assert radius.max() <= 1 + 1e-9
    resting = noilc.reference_at_rest(ref.qdot)
    assert resting.sum() > 500  # the reference does rest, so the test means something
    velocity = loop.velocities(x)
    held = loop.regime(x, w, np.vstack([velocity[1:], velocity[-1:]])).held
    assert held.sum() >= 0.99 * resting.sum() and not (held & ~resting).any()  # its friction holds it there
    for j in range(loop.n_axes):
        rows = held[:, j]
        if rows.any():
            assert np.abs(b[rows][:, loop.n_axes + j, :]).max() == 0  # its velocity answers no torque


@pytest.mark.parametrize("reference", [D3_STILL, STEP], ids=["d3-held-still", "rest-to-rest"])
def test_noilc_learns_a_task_with_joints_at_rest(tmp_path, reference: str) -> None:
    """Every pass completes and learning takes the error down, before the disturbance (pass 5)
    and after it: these aborted after pass 0 with a non-finite profile and exit 2."""
    config = parse_config(overlay(tmp_path, f"[learning]\n{NOILC}\n[learning.guard]\nenabled = true\n{reference}",
                                  passes=10))
    ref = make_reference(config)
    summaries = make_session(config, ref, make_law(config, ref.n_samples, reference=ref)).run(10)
    assert [s.status for s in summaries] == ["completed"] * 10
    e = np.array([s.max_abs_error for s in summaries])
    assert np.all(e[4] < np.maximum(e[0] / 10, 1e-7))  # converging before the disturbance (a held joint
    assert np.all(e[9] < e[5] / 100)  # starts within 1e-7), and learning it away after
    assert not any(s.guard for s in summaries)  # the disturbance's jump is not divergence


def test_a_joint_pushed_out_of_its_band_is_learned(tmp_path) -> None:
    """d3 is held still by the reference, and its friction (2 N) holds it until the 5 N
    disturbance pushes it: the law must see it moving there and push back (held in the model
    everywhere, its error stayed at 2e-2 with the torque at its limit)."""
    config = parse_config(overlay(tmp_path, f"[learning]\n{NOILC}\n{D3_STILL}", passes=9))
    ref = make_reference(config)
    law = make_law(config, ref.n_samples, reference=ref)
    summaries = make_session(config, ref, law).run(9)
    pushed, learned = summaries[5].max_abs_error[2], summaries[8].max_abs_error[2]
    assert pushed > 1e-2 and learned < pushed / 100
    assert law.relinearised >= 1
    assert max(summaries[8].peak_torque) < 60  # nothing driven into the limit


def test_a_failed_update_keeps_the_pass_and_ends_with_exit_3(tmp_path, monkeypatch, capsys) -> None:
    """RAILC at alpha 1e308 overflows its first update: pass 0 ran, so it is stored and reported
    as completed, pass 1 runs pass 0's profile (alpha halved), overflows again, and the run ends
    aborted (exit 3, resumable), never exit 2 ("nothing was stored or moved")."""
    path = tmp_path / "overflow.toml"
    path.write_text(overlay(tmp_path, '[learning]\nlaw = "railc"\ninitial = "zero"\nalpha = 1e308\n', passes=4)
                    .replace("[run]", "[timing]\nduration = 0.5\n[run]"))
    monkeypatch.chdir(tmp_path)
    code = main(["run", "--config", str(path), "--json", "-q"])
    out, err = capsys.readouterr()
    assert code == 3, err
    lines = [line for line in out.splitlines() if line.startswith("{")]
    assert len(lines) == 2 and all('"completed"' in line for line in lines)
    assert "learning update failed" in lines[0] and "runs this pass's profile again" in lines[0]
    with Store(tmp_path / "railc-hil.sqlite") as store:
        run = store.runs()[-1]
        assert run.status == "aborted" and "learning failed" in (run.reason or "")
        kept = [store.profile(run.id, i) for i in (0, 1)]  # what passes 1 and 2 were to run
        assert all(np.array_equal(p.feedforward, np.zeros_like(p.feedforward)) for p in kept)  # pass 0's, kept
        assert kept[0].learning_gain == 0.5e308


@pytest.mark.parametrize("name", ["can.toml", "serial.toml", "dmc2610.toml", "dmc2610-10ms.toml", "paper-10ms.toml"])
def test_configs_for_drives_ship_the_law_that_lasts(name: str) -> None:
    """A robot config that extends one of these and names no law inherits noilc from the
    model's start with the guard on, never the paper's drifting RAILC from zero."""
    learning = parse_config(f'extends = "{CONFIGS / name}"\n').learning
    assert (learning.law, learning.initial, learning.guard.enabled) == ("noilc", "inverse-dynamics", True)
