"""Shared fixtures: the repository's configs and a small, fast experiment."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def var_beside(text: str) -> str:
    """A shipped config's text for a copy written elsewhere: the shipped files keep their store
    and plots in the checkout's var/ (``../var/`` from configs/, paths being relative to the
    config's folder), a copy in a test's folder keeps them in a var/ beside it."""
    return text.replace('"../var/', '"var/')


def shipped(name: str) -> str:
    """A shipped config's effective text (no ``extends``), with its store, plots and sockets in a
    var/ beside the copy it is written to, as var_beside does for a file's own text."""
    from railc_hil.app.config import effective_toml, load_config

    return effective_toml(load_config(CONFIGS / name)).replace(f'"{ROOT / "var"}/', '"var/')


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
