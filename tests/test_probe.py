"""`railc-hil probe`: each backend opened, asked, closed, never enabled."""

from __future__ import annotations

import json

import canopen
import pytest

from drivers.canopen.options import EDS
from railc_hil.app.assemble import create_backend
from railc_hil.app.probe import probe
from railc_hil.hal.axes import AxisStatus
from sim_backend.canopen.state402 import State
from sim_backend.dmc2610.host import build_library
from tests.dmc2610_lockstep import card_for, with_library
from tests.test_can_support import can_config, emulated_drives
from tests.test_cli import railc
from tests.test_dmc2610_binding import CONFIGS, load_config


def test_sim_probe_from_the_command_line(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    done = railc("probe", "--config", str(cfg), "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    axes = [json.loads(line) for line in done.stdout.splitlines()]
    assert [(a["axis"], a["backend"], a["command_mode"], a["status"]) for a in axes] == \
        [(j, "sim", "torque", "READY") for j in range(3)]
    assert not (tmp_path / "var").exists()  # a probe records nothing


def watch_states(emulator) -> list[State]:
    """Every state the emulated drives enter on a controlword from now on."""
    seen: list[State] = []
    for drive in emulator.drives:
        machine = drive.machine
        original = machine.controlword

        def controlword(word, original=original, machine=machine):
            result = original(word)
            seen.append(machine.state)
            return result

        machine.controlword = controlword
    return seen


def test_can_probe_reads_identity_and_state_and_never_enables() -> None:
    config = can_config()
    od = canopen.import_od(str(EDS))
    identity = [od[0x1018][sub].default for sub in range(1, 5)]
    with emulated_drives(config) as emulator:
        seen = watch_states(emulator)
        mode, found = probe(config)
        probed = list(seen)
        axes = create_backend(config)  # the control: what enabling looks like to the same watch
        axes.open()
        axes.enable()
        axes.close()
    assert mode == "torque" and [a["node_id"] for a in found] == [1, 2, 3]
    for entry in found:
        assert int(entry["device_type"], 16) & 0xFFFF == 402
        assert [int(entry[k], 16) for k in ("vendor_id", "product_code", "revision", "serial_number")] == identity
        assert entry["state"] == "SWITCH ON DISABLED" and entry["faults"] == "NONE"
        assert AxisStatus.ENABLED.name not in entry["status"]
    assert State.OPERATION_ENABLED not in probed
    assert State.OPERATION_ENABLED in seen[len(probed):]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return build_library(tmp_path_factory.mktemp("dmc2610"))


def test_dmc2610_probe_reads_the_card(library) -> None:
    config = with_library(load_config(CONFIGS / "dmc2610.toml"), library)
    card = card_for(config, library)  # the emulated card with its plant attached
    mode, found = probe(config)
    assert mode == "velocity"
    assert [(a["cards"], a["card_axis"]) for a in found] == [(1, 0), (1, 1), (1, 2)]
    assert all(int(a["io_status"], 16) & (1 << 11) == 0 for a in found)  # no alarm
    assert all(a["status"] == "READY" for a in found)
    card.close()
