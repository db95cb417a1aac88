"""Paths in a config are the config file's, whatever folder a command is typed in; the
read-only commands never create a store."""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import pytest

from railc_hil.app.config import load_config, parse_config
from railc_hil.data.store import Store, StoreError
from tests.conftest import CONFIGS
from tests.descriptors import descriptor
from tests.test_cli import railc

OPTIONS = """
[backend.options]
eds = "dev/dcs303.eds"
map = "/abs/map.toml"
library = "lib/DMC2610.dll"
ports = ["tty/a", "/dev/ttyS0", "COM3"]
channel = "railc-hil/x"

[emulator]
control = "../emulator.sock"
eds = "../shared.eds"
"""


def robot_config(tmp_path: Path, monkeypatch, backend: str, text: str = OPTIONS):
    """A config of backend ``backend`` in etc/robot/, loaded from another folder, and that folder."""
    folder = tmp_path / "etc" / "robot"
    folder.mkdir(parents=True, exist_ok=True)
    cfg = folder / "robot.toml"
    cfg.write_text('[store]\npath = "state/s.sqlite"\n[telemetry]\nzenoh_config = "z.json5"\n'
                   f'[backend]\nname = "{backend}"\n' + text)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(exist_ok=True)
    monkeypatch.chdir(elsewhere)
    return load_config(Path(os.path.relpath(cfg, elsewhere))), folder  # "../etc/robot/robot.toml"


def test_every_relative_path_is_taken_from_the_config_folder(tmp_path, monkeypatch) -> None:
    config, folder = robot_config(tmp_path, monkeypatch, "can")
    assert config.store.path == folder / "state" / "s.sqlite"
    assert config.output.plots_dir == folder / "var" / "plots"  # a default is the file's too
    assert config.telemetry.zenoh_config == folder / "z.json5"
    options = config.backend.options
    assert options["eds"] == str(folder / "dev" / "dcs303.eds")  # the CAN backend's file options
    assert options["channel"] == "railc-hil/x"  # not a path option: left alone
    assert config.emulator["control"] == str(tmp_path / "etc" / "emulator.sock")  # the CAN emulator's
    assert config.emulator["eds"] == "../shared.eds"  # the emulator declares no such file: its own to refuse


def test_which_options_name_files_is_each_backends_own(tmp_path, monkeypatch) -> None:
    """The backend declares its path keys (railc_hil.hal.registry.PathKeys): the same key is a file
    for one backend and a plain value for another, and a bare name is the system's to find."""
    can, folder = robot_config(tmp_path, monkeypatch, "can")
    assert can.backend.options["ports"] == ["tty/a", "/dev/ttyS0", "COM3"]  # not the CAN backend's
    assert can.backend.options["library"] == "lib/DMC2610.dll"
    modbus, _ = robot_config(tmp_path, monkeypatch, "modbus")
    assert modbus.backend.options["ports"] == [str(folder / "tty" / "a"), "/dev/ttyS0", "COM3"]
    assert modbus.backend.options["eds"] == "dev/dcs303.eds"
    dmc, _ = robot_config(tmp_path, monkeypatch, "dmc2610", OPTIONS.replace("lib/DMC2610.dll", "DMC2610.dll"))
    assert dmc.backend.options["library"] == "DMC2610.dll"  # a bare name is the loader's to find
    dmc, _ = robot_config(tmp_path, monkeypatch, "dmc2610")
    assert dmc.backend.options["library"] == str(folder / "lib" / "DMC2610.dll")


def test_an_overlay_anchors_options_for_the_backend_its_base_names(tmp_path) -> None:
    (tmp_path / "base").mkdir()
    (tmp_path / "base" / "robot.toml").write_text('[backend]\nname = "modbus"\n[backend.options]\nports = ["a/b"]\n')
    (tmp_path / "site").mkdir()
    leaf = tmp_path / "site" / "leaf.toml"
    leaf.write_text('extends = "../base/robot.toml"\n[backend.options]\nmap = "m.toml"\n')
    options = load_config(leaf).backend.options
    assert options["ports"] == [str(tmp_path / "base" / "a" / "b")]  # from the file that set it
    assert options["map"] == str(tmp_path / "site" / "m.toml")


def test_parsed_text_without_a_file_keeps_relative_paths() -> None:
    config = parse_config('[store]\npath = "s.sqlite"\n' + OPTIONS)
    assert config.store.path == Path("s.sqlite") and config.backend.options["eds"] == "dev/dcs303.eds"


def test_shipped_configs_share_the_checkouts_var() -> None:
    for name in ("sim.toml", "can.toml", "serial.toml", "dmc2610.toml"):
        config = load_config(CONFIGS / name)
        assert config.store.path == CONFIGS.parent / "var" / "railc-hil.sqlite", name
        assert config.output.plots_dir == CONFIGS.parent / "var" / "plots", name


def test_read_only_store_is_never_created(tmp_path) -> None:
    missing = tmp_path / "no" / "such.sqlite"
    with pytest.raises(StoreError, match="no store here"):
        Store(missing, read_only=True)
    assert not (tmp_path / "no").exists()
    with Store(tmp_path / "s.sqlite") as store:
        store.create_run(descriptor("railc", "sim", 3, 1e-3, 10), "")
    with Store(tmp_path / "s.sqlite", read_only=True) as store:
        assert [r.id for r in store.runs()] == [1]
        with pytest.raises(sqlite3.OperationalError, match="readonly"):
            store.create_run(descriptor("railc", "sim", 3, 1e-3, 10), "")


def test_runs_from_another_folder_finds_the_store_and_never_makes_one(tmp_path, short_config_text) -> None:
    robot = tmp_path / "robot"
    robot.mkdir()
    cfg = robot / "robot.toml"
    cfg.write_text(short_config_text.replace('plots_dir = "var/plots"', 'plots_dir = "var/plots"\nplots = false'))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()

    missing = railc("runs", "--config", str(cfg), cwd=elsewhere)
    assert missing.returncode == 2 and missing.stdout == ""
    assert missing.stderr.strip() == f"error: {robot / 'var' / 'railc-hil.sqlite'}: no store here " \
                                     "(store.path of the config; nothing has run with it yet?)"
    exported = railc("export", "1", "--config", str(cfg), cwd=elsewhere)
    assert exported.returncode == 2
    assert list(elsewhere.iterdir()) == [] and not (robot / "var").exists()

    assert railc("run", "--config", str(cfg), "--iterations", "1", cwd=elsewhere).returncode == 0
    assert (robot / "var" / "railc-hil.sqlite").is_file() and list(elsewhere.iterdir()) == []
    listed = railc("runs", "--config", str(cfg), cwd=tmp_path)
    assert listed.returncode == 0 and listed.stdout.splitlines()[1].split()[0] == "1"
