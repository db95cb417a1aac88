"""The rig of the CAN tests (driver and plant emulator on python-can's in-process ``virtual``
bus, one fresh channel per test), and the tests of the rig's own parts: channel resolution
through python-can's configuration and the options' error messages."""

from __future__ import annotations

import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
import pytest

from drivers.canopen.bus import resolve_channel
from drivers.canopen.cia402 import Cia402Axes
from drivers.canopen.options import parse_options
from railc_hil.app.assemble import emulator_info, hardware_info, make_law, make_reference, make_session
from railc_hil.app.cli import main
from railc_hil.app.config import BackendSection, Config, load_config
from railc_hil.data.metrics import IterationSummary
from railc_hil.hal.registry import BackendError
from sim_backend.canopen.drives import DriveBus, create_emulator
from tests.conftest import CONFIGS

CAN_TOML = CONFIGS / "can.toml"


def can_config(duration: float = 0.3, iterations: int = 2, emulator: dict[str, Any] | None = None,
               **options: Any) -> Config:
    """configs/can.toml with shorter passes, a channel of its own and quick SDO timeouts."""
    data = load_config(CAN_TOML).model_dump()
    data["timing"]["duration"] = duration
    data["run"]["iterations"] = iterations
    opts = data["backend"]["options"]
    name = f"railc-test-{uuid.uuid4().hex[:8]}"
    opts.update({"channel": name, "sdo_timeout": 0.1}, **options)
    data["emulator"] = {**data["emulator"], "control": str(Path(tempfile.gettempdir()) / f"{name}.sock"),
                        **(emulator or {})}
    return Config.model_validate(data)


@contextmanager
def emulated_drives(config: Config) -> Iterator[DriveBus]:
    """The plant emulator on the config's virtual channel, answering from its own Notifier thread."""
    bus = can.Bus(interface="virtual", channel=config.backend.options["channel"])
    emulator = create_emulator(emulator_info(config), bus).start()
    try:
        yield emulator
    finally:
        emulator.stop()


def run(config: Config) -> tuple[list[IterationSummary], Any]:
    """The session the CLI would run, without store and plots; returns the summaries and the axes."""
    reference = make_reference(config)
    session = make_session(config, reference, make_law(config, reference.n_samples))
    return session.run(config.run.iterations), session.axes


def in_process(config: Config) -> list[IterationSummary]:
    """The same experiment on the in-process emulator (backend ``sim``, whose [emulator] is its own)."""
    return run(config.model_copy(update={"backend": BackendSection(name="sim"), "emulator": {}}))[0]


def test_python_can_configuration_supplies_unset_channel(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-the-environment")
    data = can_config().model_dump()
    for key in ("interface", "channel", "bitrate"):
        del data["backend"]["options"][key]
    settings = resolve_channel(parse_options(hardware_info(Config.model_validate(data))))
    assert (settings["interface"], settings["channel"]) == ("virtual", "from-the-environment")


def test_missing_interface_is_named(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(can, "rc", {})
    data = can_config().model_dump()
    del data["backend"]["options"]["interface"]
    with pytest.raises(BackendError, match=r"backend\.options\.interface: not set"):
        resolve_channel(parse_options(hardware_info(Config.model_validate(data))))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"bogus": 1}, r"backend\.options\.bogus: unknown key"),
        ({"node_ids": [1, 2]}, r"node_ids: expected 3 node ids"),
        ({"node_ids": [1, 1, 2]}, r"node_ids: must be distinct"),
        ({"node_ids": [1, 2, 200]}, r"backend\.options\.node_ids\.2: Input should be less than or equal to 127"),
        ({"heartbeat_timeout": 0.05}, r"heartbeat_timeout: 0\.05 s must exceed heartbeat_period"),
        ({"eds": "/nonexistent/x.eds"}, r"backend\.options\.eds: no object dictionary"),
    ],
)
def test_bad_options_are_named(change, message) -> None:
    data = can_config().model_dump()
    data["backend"]["options"].update(change)
    with pytest.raises(BackendError, match=message):
        parse_options(hardware_info(Config.model_validate(data)))


def test_sim_plant_names_a_malformed_endpoint(capsys) -> None:
    assert main(["sim-plant", "can", "--wire", "vcan0", "--config", str(CAN_TOML)]) == 2
    assert "--wire: expected INTERFACE:CHANNEL (e.g. socketcan:vcan0), got 'vcan0'" in capsys.readouterr().err


def test_sim_plant_names_an_emulator_nothing_registers(capsys) -> None:
    assert main(["sim-plant", "nope", "--config", str(CAN_TOML)]) == 2
    assert "no plant emulator serves 'nope'; installed: can, dmc2610, modbus" in capsys.readouterr().err


def test_no_drives_on_the_bus_times_out_naming_the_node() -> None:
    config = can_config(boot_timeout=0.2)
    axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
    with pytest.raises(BackendError, match=r"q1 \(node 1\): no boot-up message within 0\.2 s"):
        axes.open()
    assert axes.network is None  # the bus was shut down again


def test_the_group_opens_again_after_close() -> None:
    config = can_config()
    with emulated_drives(config):
        axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
        for _ in range(2):
            axes.open()
            axes.cycle()
            assert axes.read().fresh
            axes.close()
