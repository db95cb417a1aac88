"""Shared fixtures: the repository's configs and a small, fast experiment."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


BESIDE = '\n[store]\npath = "var/railc-hil.sqlite"\n\n[output]\nplots_dir = "var/plots"\n'


def var_beside(text: str) -> str:
    """A config's text for a copy written elsewhere, its store and plots in a var/ beside the copy
    (the shipped configs name no store: theirs is in the state directory, one per test here)."""
    return text + BESIDE


def shipped(name: str) -> str:
    """A shipped config's effective text (no ``extends``), with its store, plots and sockets in a
    var/ beside the copy it is written to instead of the state directory."""
    from railc_hil.app.config import effective_toml, load_config
    from railc_hil.app.places import state_dir

    return effective_toml(load_config(CONFIGS / name)).replace(f'"{state_dir()}/', '"var/')


def pytest_configure(config: pytest.Config) -> None:
    """A state directory for the whole session too, for what module-scoped fixtures write before
    a test's own (state_directory) is set."""
    os.environ["STATE_DIRECTORY"] = tempfile.mkdtemp(prefix="railc-state-")
    os.environ.pop("XDG_STATE_HOME", None)


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(os.environ.pop("STATE_DIRECTORY", ""), ignore_errors=True)


@pytest.fixture(autouse=True)
def state_directory(monkeypatch) -> Iterator[Path]:
    """Each test's own state directory (a short path: the emulators' Unix sockets go there), so no
    test writes into ~/.local/state or sees another's store; subprocesses inherit it."""
    folder = Path(tempfile.mkdtemp(prefix="railc-state-"))
    monkeypatch.setenv("STATE_DIRECTORY", str(folder))
    monkeypatch.delenv("XDG_STATE_HOME", raising=False)
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def short_config_text() -> str:
    """The default experiment shortened to 0.5 s per pass, so CLI tests run in a second."""
    text = var_beside((CONFIGS / "sim.toml").read_text())
    return text.replace("duration = 6.283185307179586", "duration = 0.5")


def with_papers_law(config, law: str = "railc"):
    """The config with the paper's learning: ``law`` from H^0 = 0, no divergence guard (the
    shipped configs for drives ship noilc; tests of the paper's experiment through them say so)."""
    from railc_hil.app.config import Config

    data = config.model_dump()
    data["learning"].update(law=law, initial="zero")
    data["learning"]["guard"]["enabled"] = False
    return Config.model_validate(data)
