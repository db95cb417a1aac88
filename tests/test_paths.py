"""Paths in a config are the config file's, whatever folder a command is typed in; what a config
names no place for goes to the state directory (app/places.py), never beside a copied config; the
read-only commands never create a store."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import railc_hil
from railc_hil.app.config import DEFAULT_CONFIG, load_config, parse_config
from railc_hil.data.store import Store, StoreError, StoreUnwritable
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
    assert config.output.plots_dir == folder / "state" / "plots"  # the plots' default: beside the store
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


def test_the_state_directory_is_systemds_else_xdgs_else_home(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("STATE_DIRECTORY", f"{tmp_path}/a:{tmp_path}/b")  # StateDirectory= with two names
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    assert parse_config("").store.path == tmp_path / "a" / "railc-hil.sqlite"
    monkeypatch.delenv("STATE_DIRECTORY")
    assert parse_config("").store.path == tmp_path / "xdg" / "railc-hil" / "railc-hil.sqlite"
    monkeypatch.setenv("XDG_STATE_HOME", "relative/state")  # the XDG specification: ignored
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    config = parse_config("")
    assert config.store.path == tmp_path / "home" / ".local" / "state" / "railc-hil" / "railc-hil.sqlite"
    assert config.output.plots_dir == tmp_path / "home" / ".local" / "state" / "railc-hil" / "plots"


def test_a_state_path_is_taken_from_the_state_directory(state_directory) -> None:
    config = parse_config('[store]\npath = "{state}/robot/s.sqlite"\n[backend]\nname = "can"\n'
                          '[backend.options]\neds = "{state}/x.eds"\n', base_dir=Path("/etc/railc-hil"))
    assert config.store.path == state_directory / "robot" / "s.sqlite"
    assert config.output.plots_dir == state_directory / "robot" / "plots"
    assert config.backend.options["eds"] == str(state_directory / "x.eds")
    serial = parse_config('[backend]\nname = "modbus"\n[backend.options]\nports = ["{state}/tty0"]\n',
                          base_dir=Path("/etc/railc-hil"))
    assert serial.backend.options["ports"] == [str(state_directory / "tty0")]


def shipped_paths(value: object) -> list[Path]:
    """Every absolute path in an effective config's values (strings that start with /)."""
    if isinstance(value, dict):
        return [p for v in value.values() for p in shipped_paths(v)]
    if isinstance(value, list):
        return [p for v in value for p in shipped_paths(v)]
    return [Path(value)] if isinstance(value, str) and value.startswith("/") else []


def test_no_shipped_config_names_a_path_outside_its_folder(state_directory) -> None:
    """A shipped config's files are in its folder, the package or the state directory: copied to
    /etc/railc-hil it writes nowhere beside itself (sim.toml said ../var/: /etc/var/)."""
    package = Path(railc_hil.__file__).parent.parent
    for path in sorted(CONFIGS.glob("*.toml")):
        if path.name == "dcs303-modbus.toml":  # the register map, not a config
            continue
        text = "\n".join(line.split("#")[0] for line in path.read_text().splitlines())
        assert "../" not in text, path.name
        config = load_config(path)
        assert config.store.path == state_directory / "railc-hil.sqlite", path.name
        assert config.output.plots_dir == state_directory / "plots", path.name
        for found in shipped_paths(config.model_dump(mode="json")):
            assert any(found.is_relative_to(p) for p in (CONFIGS, package, state_directory)), (path.name, found)


def test_a_copied_config_runs_with_its_store_in_the_state_directory(tmp_path, state_directory) -> None:
    etc = tmp_path / "etc" / "railc-hil"
    etc.mkdir(parents=True)
    robot = etc / "robot.toml"
    robot.write_text((CONFIGS / "sim.toml").read_text().replace("duration = 6.283185307179586", "duration = 0.3"))
    done = railc("run", "--config", str(robot), "--iterations", "1", "--wait-for-plots", cwd=etc)
    assert done.returncode == 0, done.stderr
    assert list(etc.iterdir()) == [robot]  # nothing beside the copy, nothing in tmp/etc/var
    assert (state_directory / "railc-hil.sqlite").is_file()
    assert list((state_directory / "plots").glob("railc-hil-*/run-1/max-error.png"))


def test_an_overlay_that_moves_its_store_takes_its_plots_along(tmp_path, state_directory) -> None:
    overlay = tmp_path / "mine.toml"
    overlay.write_text(f'extends = "{CONFIGS / "sim.toml"}"\n[timing]\nduration = 0.3\n'
                       '[store]\npath = "runs/my.sqlite"\n')
    done = railc("run", "--config", str(overlay), "--iterations", "1", "--wait-for-plots", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "runs" / "my.sqlite").is_file()
    assert list((tmp_path / "runs" / "plots").glob("my-*/run-1/max-error.png"))
    assert not (CONFIGS.parent / "var").exists() or not list((CONFIGS.parent / "var").glob("plots/my-*"))
    assert list(state_directory.iterdir()) == []


def test_with_no_config_the_built_in_default_runs_from_any_folder(tmp_path, state_directory) -> None:
    """What configs/sim.toml is (a link to the package's default.toml), without a checkout in sight."""
    assert (CONFIGS / "sim.toml").resolve() == DEFAULT_CONFIG
    shown = railc("config", "show", cwd=tmp_path)
    assert shown.returncode == 0 and shown.stdout == railc("config", "show", "--config", str(CONFIGS / "sim.toml"),
                                                          cwd=tmp_path).stdout
    done = railc("run", "--iterations", "1", "-q", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    listed = railc("runs", cwd=tmp_path)
    assert listed.returncode == 0 and listed.stdout.splitlines()[1].split()[:1] == ["1"]
    assert list(tmp_path.iterdir()) == [] and (state_directory / "railc-hil.sqlite").is_file()


def test_config_init_writes_the_commented_default_and_never_replaces_a_file(tmp_path, state_directory) -> None:
    made = railc("config", "init", "robot.toml", cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "robot.toml").read_text() == DEFAULT_CONFIG.read_text()
    assert "[service]" in DEFAULT_CONFIG.read_text()  # documented there, commented out
    assert str(state_directory) in made.stdout
    again = railc("config", "init", "robot.toml", cwd=tmp_path)
    assert again.returncode == 2 and again.stderr == "config error: config init robot.toml: exists; not replaced\n"
    nowhere = railc("config", "init", "no/such/robot.toml", cwd=tmp_path)
    assert nowhere.returncode == 2 and nowhere.stderr.startswith("config error: config init no/such/robot.toml: ")
    shown = railc("config", "show", "--config", "robot.toml", cwd=tmp_path)
    assert shown.returncode == 0 and shown.stdout == railc("config", "show", cwd=tmp_path).stdout


def test_read_only_store_is_never_created(tmp_path) -> None:
    missing = tmp_path / "no" / "such.sqlite"
    with pytest.raises(StoreError, match="no store here"):
        Store(missing, read_only=True)
    assert not (tmp_path / "no").exists()
    with Store(tmp_path / "s.sqlite") as store:
        store.create_run(descriptor("railc", "sim", 3, 1e-3, 10), "")
    with Store(tmp_path / "s.sqlite", read_only=True) as store:
        assert [r.id for r in store.runs()] == [1]
        with pytest.raises(StoreUnwritable, match="readonly"):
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
