"""Helpers of the Modbus HIL tests: configs/serial.toml variants and a session over the driver."""

from __future__ import annotations

from pathlib import Path

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.app.config import Config, load_config
from railc_hil.data.metrics import IterationSummary
from railc_hil.runtime.session import Session
from sim_backend.modbus.process import config_variant
from tests.conftest import CONFIGS, shipped

SERIAL = CONFIGS / "serial.toml"
MAP = CONFIGS / "dcs303-modbus.toml"
SHORT = {"duration": 0.5}  # 45 samples at 11.1 ms: enough to inject a fault mid-pass and see it handled


def experiment(tmp_path: Path, emulator: dict | None = None, retries: int = 2, reply_timeout: float = 0.5,
               command_timeout: float | None = None, **timing: float) -> Path:
    """configs/serial.toml with the default map, no gap keeping (a pty), and emulator settings
    (its control socket in ``tmp_path`` unless they name one). The ports are placeholders: the
    emulator prints the real ones, ``with_ports`` puts them in."""
    emulator = {"control": str(tmp_path / "emulator.sock"), **(emulator or {})}
    options = {"ports": ["unset"] * 3, "map": str(MAP), "enforce_gaps": False, "reply_timeout": reply_timeout,
               "retries": retries}
    if command_timeout is not None:
        options["command_timeout"] = command_timeout
    path = tmp_path / "serial.toml"
    path.write_text(config_variant(shipped(SERIAL.name), options, emulator, **timing))
    return path


def with_ports(path: Path, ports: list[str], clock: dict | None = None, **backend: object) -> Config:
    """The config at ``path`` on these ports, with [clock] and [backend] keys replaced."""
    data = load_config(path).model_dump()
    data["backend"]["options"]["ports"] = ports
    data["backend"].update(backend)
    data["clock"].update(clock or {})
    return Config.model_validate(data)


def session(config: Config) -> Session:
    reference = make_reference(config)
    return make_session(config, reference, make_law(config, reference.n_samples))


def run(config: Config, iterations: int | None = None) -> tuple[list[IterationSummary], Session]:
    s = session(config)
    return s.run(iterations or config.run.iterations), s
