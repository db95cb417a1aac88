"""Shared fixtures: the repository's configs and a small, fast experiment."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture
def short_config_text() -> str:
    """The default experiment shortened to 0.5 s per pass, so CLI tests run in a second."""
    text = (CONFIGS / "sim.toml").read_text()
    return text.replace("duration = 6.283185307179586", "duration = 0.5")
