"""The register map as data, the line arithmetic, and what the driver refuses before opening a port."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.modbus.map import MapError, load_register_map
from drivers.modbus.timing import cycle_budget
from railc_hil.app.assemble import create_backend
from railc_hil.app.config import Config, effective_toml, load_config
from railc_hil.hal.registry import BackendError
from sim_backend.modbus.process import config_variant
from tests.conftest import CONFIGS

MAP = CONFIGS / "dcs303-modbus.toml"
SERIAL = CONFIGS / "serial.toml"


def variant_map(tmp_path: Path, *replacements: tuple[str, str]) -> Path:
    text = MAP.read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "map.toml"
    path.write_text(text)
    return path


def shared_line(tmp_path: Path) -> Path:
    return variant_map(tmp_path, ('name = "q2"\nline = 1\nslave = 1', 'name = "q2"\nline = 0\nslave = 2'),
                       ('name = "d3"\nline = 2\nslave = 1', 'name = "d3"\nline = 0\nslave = 3'))


def serial_config(tmp_path: Path, regmap: Path, ports: int = 3, **timing: float) -> Config:
    options = {"ports": [f"/dev/null{k}" for k in range(ports)], "map": str(regmap), "enforce_gaps": False}
    path = tmp_path / "serial.toml"
    path.write_text(config_variant(effective_toml(load_config(SERIAL)), options, **timing))
    return load_config(path)


def test_default_map_is_what_the_file_says() -> None:
    m = load_register_map(MAP)
    assert [(a.name, a.line, a.slave) for a in m.axes] == [("q1", 0, 1), ("q2", 1, 1), ("d3", 2, 1)]
    assert m.registers.read_block == (0, 4)  # status, position (2), velocity: one FC03
    assert m.registers.write_block == (16, 2)  # command, control: one FC16
    assert m.line.bits_per_char == 11
    assert m.registers.command_timeout.address == 20 and m.fault_codes[m.watchdog.fault_code] == "communication timeout"


def per_axis_seconds(baud: int, gap: float) -> float:
    """Independently of the driver: FC03 of 4 registers is 8 + 13 bytes, FC16 of 2 is 13 + 8
    (Modbus over Serial Line, RTU framing), 11 bits a character, and a gap after each of the 4 frames."""
    return (8 + 13 + 13 + 8) * 11 / baud + 4 * gap


def test_line_arithmetic(tmp_path) -> None:
    per_axis = per_axis_seconds(115200, 1.75e-3)
    assert cycle_budget(load_register_map(MAP)).period == pytest.approx(per_axis)  # lines in parallel
    assert cycle_budget(load_register_map(shared_line(tmp_path))).period == pytest.approx(3 * per_axis)
    slow = load_register_map(variant_map(tmp_path, ("baudrate = 115200", "baudrate = 9600")))
    assert cycle_budget(slow).period == pytest.approx(per_axis_seconds(9600, 3.5 * 11 / 9600))  # t3.5 in chars


def test_serial_config_runs_at_the_computed_limit() -> None:
    config = load_config(SERIAL)
    period = per_axis_seconds(115200, 1.75e-3)
    assert period <= config.timing.sample_time < period + 1e-4


def test_too_fast_a_rate_is_refused_with_the_arithmetic(tmp_path) -> None:
    config = serial_config(tmp_path, shared_line(tmp_path), ports=1, sample_time=0.02)
    with pytest.raises(BackendError) as err:
        create_backend(config)
    text = str(err.value)
    assert "timing.sample_time = 20 ms is faster than the serial lines carry" in text
    assert "(8 + 13 bytes)" in text and "(13 + 8 bytes)" in text and "4 frame gaps of 1.750 ms" in text
    assert f"sample_time must be >= {3 * per_axis_seconds(115200, 1.75e-3) * 1e3:.3f} ms" in text
    assert create_backend(serial_config(tmp_path, shared_line(tmp_path), ports=1, sample_time=0.034)).n_axes == 3


@pytest.mark.parametrize(("replacements", "message"), [
    ((("\nvelocity = { address = 3,", "\nvelocity = { address = 2,"),),
     "registers.velocity: overlaps registers.position"),
    ((("control = { address = 17 }", "control = { address = 18 }"),),
     "command and control must be one contiguous block"),
    ((('name = "q2"\nline = 1', 'name = "q2"\nline = 0'),), "q2 and q1 are both slave 1 on line 0"),
    ((('name = "d3"\nline = 2', 'name = "d3"\nline = 3'),), "lines must be numbered 0, 1, ... without holes"),
    (((', type = "int32" }  # counts\n', ' }  # counts\n'),),
     "position.type: a signed value needs type int16 or int32"),
    ((("word_order", "wordorder"),), "registers.wordorder: unknown key"),
    ((("toggle = 8", "toggle = 7"),), "control_bits: two flags share a bit"),
    ((("\nvelocity = { address = 3,", "\nvelocity = { address = 6,"),),
     "registers: the per-cycle FC03 reads 0..6, but [3, 5] are not in the map"),
    ((("command_timeout = { address = 20 }", 'command_timeout = { address = 20, type = "int32" }'),),
     "command_timeout.type: a timeout in ms is one uint16 register, not int32"),
    ((("command_timeout = { address = 20 }", "command_timeout = { address = 17 }"),),
     "registers.command_timeout: overlaps registers.control"),
    ((("fault_code = 5  #", "fault_code = 6  #"),), "watchdog.fault_code: 6 is not one of fault_codes [1, 2, 3, 4, 5]"),
    ((("[watchdog]\nfault_code = 5", ""),), "watchdog: Field required"),
])
def test_map_errors_name_the_file_and_key(tmp_path, replacements, message) -> None:
    path = variant_map(tmp_path, *replacements)
    with pytest.raises(MapError) as err:
        load_register_map(path)
    assert message in str(err.value)
    assert str(err.value).startswith(str(path))


def test_backend_options_are_checked(tmp_path) -> None:
    with pytest.raises(BackendError, match=r"uses 3 line\(s\), so 3 port\(s\) are needed; got 1"):
        create_backend(serial_config(tmp_path, MAP, ports=1))
    with pytest.raises(BackendError, match="backend.options.map: .*nope.toml: cannot read register map"):
        create_backend(serial_config(tmp_path, tmp_path / "nope.toml"))
    text = config_variant(effective_toml(load_config(SERIAL)), {"ports": ["a", "b", "c"], "retry": 3})
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(BackendError, match="backend.options.retry: unknown key"):
        create_backend(load_config(tmp_path / "bad.toml"))
    coarse = variant_map(tmp_path, ("command_scale = 0.01                    # N·m per count",
                                    "command_scale = 0.001"))
    with pytest.raises(BackendError, match="limits.command: 100 on q1 is 100000 counts .* int16 command register"):
        create_backend(serial_config(tmp_path, coarse))
