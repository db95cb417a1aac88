"""The tick path's two builds (railc_hil/compiled.py): the compiled one and the interpreted one
run the same passes bit for bit, each process runs the build it says, and the choice between
them falls to the interpreted build, never to a mix, when the compiled one cannot be trusted.

Each build runs in a process of its own (a process has one build), through `railc-hil run`, and
the two stores are compared signal by signal with ==, not with a tolerance.
"""

from __future__ import annotations

import importlib.machinery
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from railc_hil import compiled
from railc_hil.data.store import SIGNAL_NAMES, Store
from tests.conftest import shipped

WHICH = "import json, sys; from railc_hil import compiled; import railc_hil.runtime.loop, sim_backend.native_plant; " \
        "json.dump({'build': compiled.build().compiled, 'files': compiled.loaded()}, sys.stdout)"


def needs_compiled_build() -> None:
    """Here (scripts/bootstrap's editable install) the compiled build is expected; a machine whose
    install could not compile skips, with the reason, rather than compare a build with itself."""
    found = compiled.build()
    if not found.compiled and "without the compiler" in found.reason:
        pytest.skip(f"no compiled build here: {found.reason}")
    assert found.compiled, f"the compiled build does not run: {found.reason}"


def env(interpreted: bool) -> dict[str, str]:
    out = {k: v for k, v in os.environ.items() if k != compiled.INTERPRETED_ENV}
    if interpreted:
        out[compiled.INTERPRETED_ENV] = "1"
    return out


def which(interpreted: bool) -> dict:
    done = subprocess.run([sys.executable, "-c", WHICH], capture_output=True, text=True, env=env(interpreted),
                          timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def run(folder: Path, text: str, iterations: int, interpreted: bool) -> Store:
    folder.mkdir()
    (folder / "c.toml").write_text(text)
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", "c.toml", "--iterations",
                           str(iterations), "--json", "-q"], cwd=folder, capture_output=True, text=True,
                          env=env(interpreted), timeout=300)
    assert done.returncode in (0, 3), done.stderr  # 3: a pass aborted by an injected fault
    (path,) = folder.glob("var/*.sqlite")
    return Store(path)


def test_each_process_runs_the_build_it_reports() -> None:
    needs_compiled_build()
    native, interpreted = which(False), which(True)
    assert native["build"] and all(f.endswith(".so") for f in native["files"].values()), native
    assert set(native["files"]) >= {"railc_hil.runtime.loop", "sim_backend.native_plant"}
    assert not interpreted["build"] and all(f.endswith(".py") for f in interpreted["files"].values()), interpreted


FAULTS = """
[[emulator.faults]]
kind = "push"
iteration = 1
sample = 200
axis = 1
value = 40.0
[[emulator.faults]]
kind = "nan-feedback"
iteration = 2
sample = 300
axis = 2
"""


@pytest.mark.parametrize(("name", "integrator", "duration", "iterations", "extra"), [
    ("sim.toml", "native", None, 7, ""),  # the main job's config, the disturbance from pass 5
    ("scenario-noisy.toml", "native", 1.0, 4, ""),  # measurement noise, a random disturbance phase
    ("sim.toml", "python", 0.5, 3, FAULTS),  # the Python plant (compiled too), a push, a NaN that aborts
])
def test_compiled_and_interpreted_builds_run_the_same_passes_bit_for_bit(tmp_path, name, integrator, duration,
                                                                         iterations, extra) -> None:
    needs_compiled_build()
    text = shipped(name).replace('integrator = "auto"', f'integrator = "{integrator}"', 1)
    assert f'integrator = "{integrator}"' in text
    if duration is not None:
        text = text.replace("duration = 6.283185307179586", f"duration = {duration}")
    text += extra
    native = run(tmp_path / "compiled", text, iterations, interpreted=False)
    interpreted = run(tmp_path / "interpreted", text, iterations, interpreted=True)
    (a,), (b,) = native.runs(), interpreted.runs()
    assert a.status == b.status and a.reason == b.reason
    summaries = [s.to_json() for s in native.summaries(a.id)]
    assert summaries == [s.to_json() for s in interpreted.summaries(b.id)]
    assert len(summaries) == iterations
    if extra:
        assert [s["status"] for s in summaries] == ["completed", "completed", "aborted"]
    iterations_stored = native.signal_iterations(a.id)
    assert iterations_stored == interpreted.signal_iterations(b.id) and iterations_stored
    for i in iterations_stored:
        x, y = native.signals(a.id, i), interpreted.signals(b.id, i)
        assert set(x) == set(y) and set(x) >= {"q", "qdot", "tau"}
        for key in x:
            assert np.array_equal(x[key], y[key], equal_nan=True), (i, key)
    for p, q in zip(native.profiles(a.id), interpreted.profiles(b.id), strict=True):
        assert np.array_equal(p.feedforward, q.feedforward) and p.kp == q.kp and p.kd == q.kd
    assert SIGNAL_NAMES  # the store's own list of what it keeps per pass


def fake_build(root: Path) -> None:
    """A tree as a build leaves it: the sources, an (empty) extension beside each and the group
    library, and the manifest of the sources' digests."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    for module in compiled.COMPILED:
        source = root / compiled.source_path(module)
        source.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(compiled.ROOT / compiled.source_path(module), source)
        source.with_suffix(suffix).write_bytes(b"")
    recorded = compiled.manifest(root)
    (root / recorded["group"]).write_bytes(b"")
    (root / "railc_hil" / compiled.MANIFEST).write_text(json.dumps(recorded))


def test_the_build_is_compiled_only_when_every_module_is_built_from_its_source(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv(compiled.INTERPRETED_ENV, raising=False)
    fake_build(tmp_path)
    assert compiled.decide(tmp_path) == compiled.Build(True, "")
    monkeypatch.setenv(compiled.INTERPRETED_ENV, "1")
    assert not compiled.decide(tmp_path).compiled
    monkeypatch.setenv(compiled.INTERPRETED_ENV, "0")
    assert compiled.decide(tmp_path).compiled

    loop = tmp_path / "railc_hil/runtime/loop.py"
    loop.write_text(loop.read_text() + "\n# edited after the build\n")
    found = compiled.decide(tmp_path)  # one edited source: the whole list interpreted
    assert not found.compiled and "railc_hil/runtime/loop.py changed" in found.reason

    fake_build(tmp_path)
    next(tmp_path.glob("sim_backend/plant.*.so")).unlink()
    found = compiled.decide(tmp_path)
    assert not found.compiled and "sim_backend.plant has no compiled module" in found.reason

    fake_build(tmp_path)
    (tmp_path / "railc_hil" / compiled.MANIFEST).unlink()
    found = compiled.decide(tmp_path)
    assert not found.compiled and "without the compiler" in found.reason


def test_a_tree_built_without_the_compiler_runs_interpreted_after_one_warning(tmp_path) -> None:
    """Where the build had no compiler the package is the sources alone: `railc-hil run` serves
    from them and says so once per process (not once per pass, not silently), as the plant does."""
    for package in ("railc_hil", "sim_backend", "drivers"):
        shutil.copytree(compiled.ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("*.so", "__pycache__", compiled.MANIFEST))
    (tmp_path / "c.toml").write_text(shipped("sim.toml").replace("duration = 6.283185307179586", "duration = 0.3"))
    env = {**{k: v for k, v in os.environ.items() if k != compiled.INTERPRETED_ENV}, "PYTHONPATH": str(tmp_path)}
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", "c.toml", "--iterations",
                           "3", "--json", "-q"], cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert [json.loads(line)["status"] for line in done.stdout.splitlines()] == ["completed"] * 3
    warnings = [line for line in done.stderr.splitlines() if "compiled tick path unavailable" in line]
    assert len(warnings) == 1 and "without the compiler" in warnings[0], done.stderr
    probe = subprocess.run([sys.executable, "-c", WHICH], cwd=tmp_path, capture_output=True, text=True, env=env,
                           timeout=60)
    assert probe.returncode == 0, probe.stderr
    files = json.loads(probe.stdout)["files"]
    assert files and all(Path(f).is_relative_to(tmp_path) and f.endswith(".py") for f in files.values()), files
