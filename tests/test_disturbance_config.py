"""[plant.disturbance] as a sum of terms: the shipped table keeps its meaning, terms switch on and
off by pass, every problem is one line, `config show` prints what will act, and an emulator
behind a wire (CAN over python-can's virtual bus) feels a stepped disturbance as the in-process
plant does."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from railc_hil.app.assemble import make_disturbance, make_plant_spec
from railc_hil.app.config import Config, ConfigError, load_config, parse_config
from railc_hil.app.plotting import plot_spec
from railc_hil.model import Disturbance, Sinusoid, Step
from tests.conftest import CONFIGS, ROOT
from tests.test_can_lockstep import wire_tolerance
from tests.test_can_support import can_config, emulated_drives, in_process, run

TERMS = """
[plant.disturbance]
amplitude = [5.0, 5.0, 5.0]
omega = 5.0
start_iteration = 5

[[plant.disturbance.terms]]
kind = "sinusoid"
amplitude = [1.0, 0.0, 2.0]
omega = [3.0, 3.0, 7.0]
phase = 0.5
start_iteration = 8
stop_iteration = 12

[[plant.disturbance.terms]]
kind = "step"
amplitude = [0.0, 4.0, 0.0]
time = 1.5
start_iteration = 10
"""


def problems(text: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config("[plant]\n" + text, "f.toml")
    return info.value.lines


def test_the_shipped_table_is_the_papers_sinusoid_as_before() -> None:
    d = make_plant_spec(load_config(CONFIGS / "sim.toml")).disturbance
    assert d == Disturbance((Sinusoid(start_iteration=5, amplitude=(5.0,) * 3, omega=(5.0,) * 3, phase=(0.0,) * 3),))


def test_terms_follow_the_table_in_their_order_with_scalars_for_every_joint() -> None:
    d = make_disturbance(parse_config("[plant]\n" + TERMS).plant.disturbance)
    assert d.terms == (
        Sinusoid(5, None, (5.0, 5.0, 5.0), (5.0, 5.0, 5.0), (0.0, 0.0, 0.0)),
        Sinusoid(8, 12, (1.0, 0.0, 2.0), (3.0, 3.0, 7.0), (0.5, 0.5, 0.5)),
        Step(10, None, (0.0, 4.0, 0.0), 1.5),
    )
    assert [len(a.terms) if (a := d.in_pass(i)) else 0 for i in (4, 5, 8, 10, 11, 12)] == [0, 1, 2, 3, 3, 2]


def test_a_zero_amplitude_leaves_a_term_out_and_disabled_leaves_none() -> None:
    only_step = TERMS.replace("amplitude = [5.0, 5.0, 5.0]", "amplitude = 0.0")
    d = make_disturbance(parse_config("[plant]\n" + only_step).plant.disturbance)
    assert [type(t) for t in d.terms] == [Sinusoid, Step] and d.terms[0].start_iteration == 8
    off = parse_config("[plant]\n" + TERMS.replace("start_iteration = 5", "start_iteration = 5\nenabled = false"))
    assert make_disturbance(off.plant.disturbance) is None


@pytest.mark.parametrize("change, line", [
    (("stop_iteration = 12", "stop_iteration = 8"),
     "f.toml: plant.disturbance.terms.0: stop_iteration = 8 must be after start_iteration = 8 "
     "(it is the first pass the term is off again)"),
    (("time = 1.5", "time = 7.0"),
     "f.toml: plant.disturbance.terms.1.time: 7 s is not inside the pass (timing.duration = 6.28319 s): "
     "the step would never act"),
    (("time = 1.5", "time = -1.0"),
     "f.toml: plant.disturbance.terms.1.time: Input should be greater than or equal to 0"),
    (('kind = "step"', 'kind = "ramp"'),
     "f.toml: plant.disturbance.terms.1: Input tag 'ramp' found using 'kind' does not match any of the expected "
     "tags: 'sinusoid', 'step'"),
    (("amplitude = [0.0, 4.0, 0.0]", "amplitude = [0.0, 4.0]"),
     "f.toml: plant.disturbance.terms.1.amplitude: expected 3 values (one per joint), got 2"),
    (("omega = [3.0, 3.0, 7.0]\n", ""), "f.toml: plant.disturbance.terms.0.omega: Field required"),
    (("omega = 5.0", "omega = [5.0, 5.0]"),
     "f.toml: plant.disturbance.omega: expected 3 values (one per joint), got 2"),
    (("start_iteration = 5", "start_iteration = 5\nstop_iteration = 5"),
     "f.toml: plant.disturbance: stop_iteration = 5 must be after start_iteration = 5 "
     "(it is the first pass the term is off again)"),
])
def test_each_problem_is_one_line(change, line) -> None:
    assert problems(TERMS.replace(*change)) == [line]


def test_the_plots_mark_the_first_pass_any_term_acts_in() -> None:
    assert plot_spec(parse_config("[plant]\n" + TERMS)).onset == 5
    only_terms = TERMS.replace("amplitude = [5.0, 5.0, 5.0]", "amplitude = 0.0")
    assert plot_spec(parse_config("[plant]\n" + only_terms)).onset == 8
    assert plot_spec(parse_config("")).onset is None  # real drives: no plant


def test_at_most_eight_acting_terms() -> None:
    step = '[[plant.disturbance.terms]]\nkind = "step"\namplitude = 1.0\n'
    assert problems(TERMS + step * 6) == ["f.toml: plant.disturbance.terms: 9 terms with a non-zero amplitude (this "
                                          "table's own sinusoid included), more than the 8 the plant takes"]
    parse_config("[plant]\n" + TERMS + step * 5)  # eight
    parse_config("[plant]\n" + TERMS.replace("amplitude = [5.0, 5.0, 5.0]", "amplitude = 0") + step * 6)


def test_config_show_prints_the_disturbance_as_it_will_act(tmp_path) -> None:
    path = tmp_path / "terms.toml"
    path.write_text(f'extends = "{CONFIGS / "sim.toml"}"\n' + TERMS)
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "config", "show", "--config", str(path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-4:] == [
        "# [plant.disturbance] as it acts on the emulated plant, the sum of (N·m / N, t in s into the pass):",
        "#   passes 5 on: q1: 5 sin(5 t), q2: 5 sin(5 t), d3: 5 sin(5 t)",
        "#   passes 8 to 11: q1: 1 sin(3 t + 0.5), d3: 2 sin(7 t + 0.5)",
        "#   passes 10 on: step at t = 1.5 s, q2: 4",
    ]
    reread = parse_config(done.stdout, "shown")  # still TOML, and the same config
    assert reread.plant.disturbance == load_config(path).plant.disturbance


def stepped(config: Config) -> Config:
    """``config`` with fixed PD gains (no learning) and only a step on q2 of 20 N·m from 0.25 s into
    pass 1, off again from pass 2: passes 0 and 2 then run alike, pass 1 carries the step."""
    data = config.model_dump()
    data["learning"].update(law="pd", initial="zero")
    data["plant"]["disturbance"] = {"amplitude": [0.0] * 3, "terms": [
        {"kind": "step", "amplitude": [0.0, 20.0, 0.0], "time": 0.25, "start_iteration": 1, "stop_iteration": 2}]}
    return Config.model_validate(data)


def test_the_can_emulator_feels_a_stepped_disturbance_as_the_in_process_plant_does() -> None:
    config = stepped(can_config(duration=0.5, iterations=3, feedback_deadline=1.0))
    reference = np.array([s.max_abs_error for s in in_process(config)])
    with emulated_drives(config):
        summaries, _ = run(config)
    over_can = np.array([s.max_abs_error for s in summaries])
    assert [s.status for s in summaries] == ["completed"] * 3
    np.testing.assert_array_equal(reference[0], reference[2])  # the step is off again in pass 2
    assert reference[1][1] > 10 * reference[0][1]  # and it is felt in pass 1
    assert np.all(np.abs(over_can - reference) <= wire_tolerance(config)), (over_can, reference)
    assert over_can[1][1] > 10 * over_can[0][1]
