"""The serial plant emulator as its own process, spoken to by pymodbus: a third-party master that
shares no framing code with the emulator's register logic or with our driver."""

from __future__ import annotations

import os
import struct
import subprocess
import sys

from pymodbus.client import ModbusSerialClient

from sim_backend.control import ControlClient
from sim_backend.modbus.process import SerialPlantProcess
from tests.modbus_hil import MAP, experiment

Q1_COUNT, VELOCITY_COUNT = 3.141592653589793e-05, 0.001  # the map's q1 position_scale, velocity_scale


def position_and_velocity(client: ModbusSerialClient) -> tuple[int, int]:
    r = client.read_holding_registers(1, count=3, device_id=1)
    assert not r.isError(), r
    hi, lo, v = r.registers  # the map: int32 position high word first, then int16 velocity
    return struct.unpack(">i", struct.pack(">HH", hi, lo))[0], struct.unpack(">h", struct.pack(">H", v))[0]


def test_registers_lockstep_and_exceptions_for_a_third_party_master(tmp_path) -> None:
    path = experiment(tmp_path)
    links = [str(tmp_path / f"ttyRAILC{k}") for k in range(3)]
    with SerialPlantProcess(path, lines=3, endpoint=",".join(links)) as plant:
        assert plant.paths == links
        assert all(os.readlink(p).startswith("/dev/pts/") for p in links)
        clients = [ModbusSerialClient(p, baudrate=115200, parity="N", stopbits=2, timeout=1, retries=0) for p in links]
        try:
            assert all(c.connect() for c in clients)
            q1, q2, d3 = clients
            status = q1.read_holding_registers(0, count=1, device_id=1)
            assert status.registers == [0b001]  # ready (bit 0), not enabled, no fault
            # an ideal reset through the control socket, not the registers: in SI units, read back in counts
            control = ControlClient(tmp_path / "emulator.sock")
            assert control.place((-123456 * Q1_COUNT, 0.0, 0.0), (-250 * VELOCITY_COUNT, 0.0, 0.0))
            assert position_and_velocity(q1) == (-123456, -250)
            assert q1.read_holding_registers(33, count=1, device_id=1).exception_code == 2  # no emulator registers
            for c in clients:  # enable, zero torque; the toggle bit stays 0: not a new cycle
                assert not c.write_registers(16, [0, 0b1], device_id=1).isError()
            assert q1.read_holding_registers(0, count=1, device_id=1).registers == [0b011]
            for c in (q1, q2):  # a new command (toggle flipped) on two of three drives: no step yet
                assert not c.write_registers(16, [0, 0b1 | 1 << 8], device_id=1).isError()
            assert position_and_velocity(q1) == (-123456, -250)
            assert not d3.write_registers(16, [0, 0b1 | 1 << 8], device_id=1).isError()  # the third: one step
            position, velocity = position_and_velocity(q1)
            assert -123456 - 100 < position < -123456 and -250 < velocity < 0  # coasting, braked by friction
            missing = q1.read_holding_registers(100, count=1, device_id=1)
            assert missing.isError() and missing.exception_code == 2  # illegal data address
            read_only = q1.write_register(0, 7, device_id=1)  # FC06 on the status register
            assert read_only.isError() and read_only.exception_code == 2
        finally:
            for c in clients:
                c.close()
        report = plant.stop()
    assert report["steps"] == 1
    assert report["requests"] == 14 and report["bad_requests"] == 0  # every request above, answered
    assert report["control_calls"] == 1
    assert not any(os.path.lexists(p) for p in links)  # the symlinks went with the emulator


def test_the_emulator_refuses_a_map_it_cannot_serve(tmp_path) -> None:
    regmap = tmp_path / "velocity.toml"
    regmap.write_text(MAP.read_text().replace('command_mode = "torque"', 'command_mode = "velocity"'))
    path = experiment(tmp_path)
    path.write_text(path.read_text().replace(f'map = "{MAP}"', f'map = "{regmap}"'))
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "sim-plant", "modbus", "--config", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stdout == ""
    assert "error: backend.options.map: command_mode 'velocity': the emulated drives take torque" in done.stderr
