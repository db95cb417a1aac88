"""The compiled plant against the Python plant, its reference, and its build and fallback paths.

The reference is sim_backend.plant.Plant; nothing here computes expected states by hand. The
compiled plant is built once into this module's own cache folder.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.app.config import Config, load_config
from railc_hil.model import ArmParameters, DeicingArm, Disturbance, Sinusoid, Step, ViscousCoulombFriction
from railc_hil.model.disturbance import MAX_TERMS
from sim_backend import native_build
from sim_backend.native_plant import NativePlant, load_library
from sim_backend.plant import Plant
from tests.conftest import CONFIGS, ROOT

SHIPPED = ("sim.toml", "paper-10ms.toml", "learning.toml", "scenario-noisy.toml", "guard-demo.toml")
RTOL = 1e-12


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    os.environ[native_build.CACHE_ENV] = str(tmp_path_factory.mktemp("native-cache"))
    try:
        yield load_library()
    finally:
        del os.environ[native_build.CACHE_ENV]


def passes(name: str, integrator: str, iterations: int, **sections: dict) -> tuple[type, list]:
    """(plant class, [(summary, signals)]) of ``iterations`` passes of a shipped config through
    the real session and loop, with the given integrator (and config sections updated)."""
    data = load_config(CONFIGS / name).model_dump()
    for section, update in sections.items():
        data[section].update(update)
    data["plant"]["integrator"] = integrator
    config = Config.model_validate(data)
    reference = make_reference(config)
    seen: list = []
    session = make_session(config, reference, make_law(config, reference.n_samples),
                           on_pass=lambda summary, signals: seen.append((summary, signals)))
    session.run(iterations)
    return type(session.axes.plant), seen


def assert_same_passes(reference: list, native: list, name: str) -> None:
    assert [s.status for s, _ in native] == [s.status for s, _ in reference]
    for (expected, want), (got, have) in zip(reference, native):
        assert got.reason == expected.reason
        np.testing.assert_allclose(got.max_abs_error, expected.max_abs_error, rtol=RTOL, atol=0)
        if want is None:
            assert have is None
            continue
        for signal in ("q", "qdot", "command", "applied", "feedforward"):
            np.testing.assert_allclose(getattr(have, signal), getattr(want, signal), rtol=RTOL, atol=0,
                                       err_msg=f"{name} pass {expected.iteration} {signal}")


@pytest.mark.parametrize("name", SHIPPED)
def test_passes_match_the_python_plant_on_the_shipped_configs(lib, name):
    # 7 passes: the disturbance starts at the fifth; guard-demo aborts and rolls back in between
    python_plant, reference = passes(name, "python", 7)
    native_plant, native = passes(name, "native", 7)
    assert (python_plant, native_plant) == (Plant, NativePlant)
    assert len(reference) >= 7
    assert_same_passes(reference, native, name)


TERMS = {"amplitude": [5.0, 0.0, 2.0], "omega": [5.0, 5.0, 9.0], "phase": [0.0, 0.0, 1.0], "start_iteration": 0,
         "terms": [
             {"kind": "sinusoid", "amplitude": [1.0, 3.0, 0.5], "omega": [2.0, 11.0, 0.5], "phase": [0.3, 0.0, 2.0],
              "start_iteration": 1, "stop_iteration": 3},
             {"kind": "step", "amplitude": [4.0, -6.0, 8.0], "time": 0.3337, "start_iteration": 1},
             {"kind": "step", "amplitude": [0.0, 6.0, 0.0], "time": 0.6, "start_iteration": 2, "stop_iteration": 3},
         ]}


@pytest.mark.parametrize("name", ["sim.toml", "scenario-noisy.toml"])
def test_passes_match_with_several_sinusoids_and_steps_switching(lib, name):
    """Terms switching on and off over four 1 s passes, steps between samples, the scenario's
    random phase shifting two sinusoids per pass: the two plants still agree."""
    sections = {"plant": {"disturbance": TERMS}, "timing": {"duration": 1.0},
                "learning": {"law": "railc", "initial": "zero"}}
    _, reference = passes(name, "python", 4, **sections)
    _, native = passes(name, "native", 4, **sections)
    assert len(reference) == 4
    assert_same_passes(reference, native, name)


@pytest.mark.parametrize("name", ["task-dwell.toml", "task-hold.toml", "task-dwell-10ms.toml"])
def test_passes_match_on_the_task_configs(lib, name):
    """Joints at rest for whole dwells, held by their friction in the plant, through the
    disturbance's onset (RAILC from zero: the configs' own noilc is not what is tested here)."""
    sections = {"learning": {"law": "railc", "initial": "zero", "guard": {"enabled": False}}}
    _, reference = passes(name, "python", 6, **sections)
    _, native = passes(name, "native", 6, **sections)
    assert len(reference) == 6
    assert_same_passes(reference, native, name)


finite = st.floats(-10.0, 10.0, allow_nan=False)
# exactly 0: the Coulomb sign's third case (a joint at rest); small: a reversal inside the step
velocity = st.one_of(st.just(0.0), st.just(-0.0), st.floats(-1e-3, 1e-3), finite)
three = st.tuples(finite, finite, finite)
coefficients = st.tuples(*(st.floats(0.0, 30.0),) * 3)
per_joint = st.tuples(*(st.floats(0.0, 20.0),) * 3)
phases = st.tuples(*(st.floats(0.0, 2 * math.pi),) * 3)
# sums of sinusoids (per-joint omega and phase) and steps, some switching on inside the step
terms = st.one_of(st.builds(Sinusoid, amplitude=three, omega=per_joint, phase=phases),
                  st.builds(Step, amplitude=three, time=st.one_of(st.floats(0.0, 10.0), st.just(0.0))))
disturbances = st.one_of(st.none(), st.builds(Disturbance, st.lists(terms, min_size=1, max_size=MAX_TERMS).map(tuple)))


@settings(max_examples=300, deadline=None)
@given(
    masses=st.tuples(*(st.floats(0.1, 10.0),) * 3),
    lengths=st.tuples(st.floats(0.05, 1.0), st.floats(0.05, 1.0)),
    friction=st.one_of(st.none(), st.tuples(coefficients, coefficients)),
    disturbance=disturbances,
    q=three,
    qdot=st.tuples(velocity, velocity, velocity),
    tau=st.tuples(*(st.floats(-100.0, 100.0),) * 3),
    t=st.floats(0.0, 10.0),
    dt=st.sampled_from([1e-3, 1e-2, 2.5e-3]),
    substeps=st.integers(1, 4),
)
def test_one_step_equals_the_python_step(lib, masses, lengths, friction, disturbance, q, qdot, tau, t, dt, substeps):
    arm = DeicingArm(ArmParameters(*masses, *lengths))
    f = ViscousCoulombFriction(*friction) if friction is not None else None
    expected, got = Plant(arm, f, disturbance), NativePlant(lib, arm, f, disturbance)
    raised = []
    for plant in (expected, got):
        plant.set_state(q, qdot, t)
        plant.act_in_pass(0)
        try:  # a stiff draw (light links, strong friction, long dt) blows up: then both must
            plant.step(tau, dt, substeps)
            plant.step(tau, dt, substeps)  # a second step from the first one's state
            raised.append(None)
        except (ArithmeticError, ValueError) as exc:
            raised.append(type(exc))
    assert raised[1] is raised[0]
    for have, want in ((got.q, expected.q), (got.qdot, expected.qdot), ((got.t,), (expected.t,))):
        np.testing.assert_allclose(have, want, rtol=RTOL, atol=0)


def test_disturbance_switches_and_phase_changes_are_followed(lib):
    arm = DeicingArm()
    sine, step = Sinusoid(start_iteration=1, phase=(0.3,) * 3), Step(amplitude=(3.0, -2.0, 1.0), time=0.005,
                                                                     start_iteration=2, stop_iteration=4)
    expected, got = Plant(arm, None, None), NativePlant(lib, arm, None, None)
    for iteration, phase in ((0, 0.3), (1, 0.3), (2, 2.0), (3, 2.0), (4, 5.0), (None, 5.0), (2, 1.0)):
        for plant in (expected, got):
            plant.disturbance = Disturbance((sine, step)).shifted([phase])
            plant.act_in_pass(iteration)
            plant.t = 0.0
            for _ in range(3):
                plant.step((1.0, 2.0, 3.0), 0.002, 2)  # the step switches on in the third
        assert got.q == expected.q and got.qdot == expected.qdot
    assert expected.acting is not None and len(expected.acting.terms) == 2  # the last pass had both


def test_a_blown_up_state_raises_what_the_python_plant_raises(lib):
    arm = DeicingArm()
    for plant in (Plant(arm, ViscousCoulombFriction(), None), NativePlant(lib, arm, ViscousCoulombFriction(), None)):
        plant.set_state((0.0, math.inf, 0.0), (0.0, 0.0, 0.0))
        with pytest.raises(ValueError, match="math domain error"):
            plant.step((0.0, 0.0, 0.0), 1e-3, 1)
        assert plant.q == (0.0, math.inf, 0.0)  # untouched by the failed step


def test_the_build_cache_is_keyed_by_the_source(tmp_path, monkeypatch):
    monkeypatch.setenv(native_build.CACHE_ENV, str(tmp_path))
    source = b"int answer(void) { return 42; }\n"
    first = native_build.build("probe", source, flags=("-O2", "-fPIC"), libraries=())
    stamp = first.stat().st_mtime_ns
    assert native_build.build("probe", source, flags=("-O2", "-fPIC"), libraries=()) == first
    assert first.stat().st_mtime_ns == stamp  # not rebuilt
    changed = native_build.build("probe", source.replace(b"42", b"43"), flags=("-O2", "-fPIC"), libraries=())
    assert changed != first and changed.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.name, changed.name])  # no temp left
    with pytest.raises(native_build.NativeBuildError, match="could not build broken"):
        native_build.build("broken", b"int f(void) { return }\n", libraries=())


def without_gcc_env(tmp_path: Path) -> dict[str, str]:
    """The environment of a process on a machine with no compiler: an empty PATH, no CC."""
    env = {k: v for k, v in os.environ.items() if k not in ("CC", "PATH")}
    env.update(PATH=str(tmp_path / "empty-bin"), **{native_build.CACHE_ENV: str(tmp_path / "cache")})
    (tmp_path / "empty-bin").mkdir()
    return env


FALLBACK_PROBE = """
import sys
from pathlib import Path
from railc_hil.app.assemble import create_backend
from railc_hil.app.config import load_config
config = load_config(Path(sys.argv[1]))
print(" ".join(type(create_backend(config).plant).__name__ for _ in range(3)))
"""


def test_without_a_compiler_auto_falls_back_to_python_with_one_warning(tmp_path):
    done = subprocess.run([sys.executable, "-c", FALLBACK_PROBE, str(CONFIGS / "sim.toml")], cwd=ROOT,
                          env=without_gcc_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["Plant", "Plant", "Plant"]
    assert done.stderr.splitlines() == [
        "compiled plant unavailable (no C compiler: 'gcc' is not on PATH); using the Python plant, about 10x slower"
    ]


def test_without_a_compiler_native_is_a_usage_error(tmp_path, short_config_text):
    config = tmp_path / "native.toml"
    config.write_text(short_config_text.replace("substeps = 1", 'substeps = 1\nintegrator = "native"'))
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(config)], cwd=tmp_path,
                          env=without_gcc_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.splitlines() == ["error: plant.integrator = 'native': no C compiler: 'gcc' is not on PATH"]


WHEEL_PROBE = """
import sim_backend
from sim_backend.native_plant import load_library
print(sim_backend.__file__)
print(load_library()._name)
"""


def test_a_wheel_install_builds_the_plant_from_its_packaged_source(tmp_path):
    tree = tmp_path / "tree"  # a copy, so the build's own files stay out of the checkout
    for part in ("railc_hil", "drivers", "sim_backend"):
        shutil.copytree(ROOT / part, tree / part, ignore=shutil.ignore_patterns("__pycache__"))
    for part in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / part, tree / part)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(tmp_path), str(tree)], check=True, capture_output=True, timeout=300)
    (wheel,) = tmp_path.glob("railc_hil-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as archive:
        assert "sim_backend/native/arm_plant.c" in archive.namelist()
        archive.extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), native_build.CACHE_ENV: str(tmp_path / "cache")}
    done = subprocess.run([sys.executable, "-c", WHEEL_PROBE], cwd=elsewhere, env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    package, library = done.stdout.split()
    assert Path(package).is_relative_to(site)
    assert Path(library).parent == tmp_path / "cache" and Path(library).exists()


def test_the_emulators_behind_a_wire_integrate_with_the_compiled_plant(lib, tmp_path):
    """The CAN, Modbus and DMC2610 emulators take their plant from plant_for, as the in-process
    sim does: the compiled plant under ``auto``, the Python one when the config asks for it."""
    import can

    from railc_hil.app.assemble import emulator_info
    from railc_hil.app.config import parse_config
    from sim_backend.canopen.drives import create_emulator
    from sim_backend.native_plant import plant_for

    text = ('[timing]\nduration = 0.3\n[backend]\nname = "can"\n[backend.options]\ninterface = "virtual"\n'
            f'channel = "native-plant"\n[emulator]\ncontrol = "{tmp_path / "control.sock"}"\n')
    for integrator, plant in (("auto", NativePlant), ("python", Plant)):
        info = emulator_info(parse_config(text + f'[plant]\nintegrator = "{integrator}"\n'))
        assert type(plant_for(info.plant)) is plant
        bus = can.Bus(interface="virtual", channel="native-plant")
        try:
            assert type(create_emulator(info, bus).plant) is plant
        finally:
            bus.shutdown()


def test_the_daemons_unit_gives_the_plant_a_cache_folder_it_may_write():
    """The daemon runs as a system user without a home: its unit names the build cache, inside the
    cache directory systemd creates for that user."""
    lines = (ROOT / "configs/railc-hil.service").read_text().splitlines()
    assert "CacheDirectory=railc-hil" in lines
    assert f"Environment={native_build.CACHE_ENV}=/var/cache/railc-hil/native" in lines
