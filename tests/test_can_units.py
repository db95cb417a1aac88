"""The pieces of the CAN path one by one: unit conversions at the edge, the bus budget, the
0x60C2 encoding, the drive-side 402 state machine, the emulator's mapping checks and its free
running clock."""

from __future__ import annotations

import math
import time

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError

from drivers.canopen.bus import bus_load, frame_bits
from drivers.canopen.cia402 import Cia402Axes
from drivers.canopen.drive import encode_period
from drivers.canopen.options import EDS, parse_options
from drivers.canopen.scale import AxisScale
from railc_hil.app.assemble import emulator_info, hardware_info
from sim_backend.canopen.drives import create_emulator
from sim_backend.canopen.options import CanFault
from sim_backend.canopen.state402 import State, StateMachine402
from tests.test_can_support import can_config, emulated_drives

ROTARY = AxisScale.from_objects("q1 (node 1)", (4000, 1), (100, 1), (6283185, 1), 300, 5000)
LINEAR = AxisScale.from_objects("d3 (node 3)", (4000, 1), (1, 1), (20000, 1), 300, 5000)


def test_increments_to_si() -> None:
    # 4000 increments per motor turn, 100 motor turns per joint turn of 6.283185 rad
    assert ROTARY.si_per_increment == pytest.approx(6.283185 / 400_000, rel=1e-12)
    # a 20 mm lead screw driven directly
    assert LINEAR.si_per_increment == pytest.approx(0.02 / 4000, rel=1e-12)


def test_torque_to_tenths_of_a_percent_of_rated() -> None:
    # 0.3 N·m motor torque through 100:1 is 30 N·m at the joint: 0.03 N·m per 0.1 %
    assert ROTARY.si_per_permille == pytest.approx(0.03, rel=1e-6)
    assert ROTARY.permille("q1", 1.0) == 33  # 33.3 rounds down
    assert ROTARY.permille("q1", -100.0) == -3333
    # a screw of 20 mm per turn turns 0.3 N·m into 2 pi 0.3 / 0.02 = 94.2 N
    assert LINEAR.si_per_permille == pytest.approx(2 * math.pi * 0.3 / 0.02 / 1000, rel=1e-6)
    assert LINEAR.permille("d3", 24.5) == 260  # 260.07


def test_torque_out_of_the_int16_range_is_an_error_naming_the_axis() -> None:
    with pytest.raises(ValueError, match=r"q2: torque 1000 is 33333 x 0\.1 % .* outside the INT16 range"):
        ROTARY.permille("q2", 1000.0)
    with pytest.raises(ValueError, match=r"q2: torque nan"):
        ROTARY.permille("q2", float("nan"))


def test_commissioned_zero_is_refused() -> None:
    with pytest.raises(ValueError, match=r"q1: 0x6091 gear ratio is 0/1"):
        AxisScale.from_objects("q1", (4000, 1), (0, 1), (6283185, 1), 300, 5000)


def test_frame_bits_and_the_bus_budget_of_the_cycle() -> None:
    # a standard data frame is 44 + 8 n bits plus 3 of intermission; stuffing adds one bit per
    # four of the 34 + 8 n stuffed ones after the first (ARCHITECTURE.md: 8 bytes = 111-135 bits)
    assert frame_bits(8) == (111, 135)
    assert frame_bits(0) == (47, 55)
    ours = bus_load([0] + [4] * 3 + [8] * 3, 1000.0, 1_000_000)
    assert (round(ours.nominal, 3), round(ours.worst, 3)) == (0.617, 0.745)
    # the four-PDO mapping: statusword + position and velocity + torque, 6 bytes each
    four = bus_load([0] + [4] * 3 + [6] * 6, 1000.0, 1_000_000)
    assert four.nominal > 0.85 and four.worst > 1.0
    assert bus_load([0] + [4] * 3 + [8] * 3, 100.0, 1_000_000).worst < 0.08  # 6-7 % at 100 Hz


@pytest.mark.parametrize(("seconds", "encoded"), [(0.001, (1, -3)), (0.002, (2, -3)), (0.0025, (25, -4)),
                                                  (0.01, (1, -2)), (0.0001, (1, -4))])
def test_interpolation_period(seconds, encoded) -> None:
    assert encode_period(seconds) == encoded
    value, index = encoded
    assert value * 10.0**index == pytest.approx(seconds)


def test_an_unencodable_period_is_named() -> None:
    with pytest.raises(ValueError, match=r"timing\.sample_time: 0\.000333333 s"):
        encode_period(1 / 3000)


def test_drive_state_machine_follows_the_controlword() -> None:
    m = StateMachine402()
    assert m.state is State.SWITCH_ON_DISABLED and m.statusword == 0x0240
    assert m.controlword(0x0F) is State.SWITCH_ON_DISABLED  # only shutdown leaves it
    assert m.controlword(0x06) is State.READY_TO_SWITCH_ON and m.statusword == 0x0231
    assert m.controlword(0x07) is State.SWITCHED_ON
    assert m.controlword(0x0F) is State.OPERATION_ENABLED and m.producing_torque
    assert m.statusword & 0x6F == 0x27
    assert m.controlword(0x02) is State.QUICK_STOP_ACTIVE and not m.producing_torque
    assert m.controlword(0x00) is State.SWITCH_ON_DISABLED
    m.fault()
    assert m.statusword & 0x4F == 0x08
    assert m.controlword(0x06) is State.FAULT  # no command but fault reset
    assert m.controlword(0x80) is State.SWITCH_ON_DISABLED  # rising edge of bit 7
    m.refuse_enable = True
    assert m.controlword(0x06) is State.SWITCH_ON_DISABLED


def test_emulator_refuses_unmappable_objects_and_long_pdos() -> None:
    config = can_config()
    with emulated_drives(config):
        network = canopen.Network(can.Bus(interface="virtual", channel=config.backend.options["channel"]))
        network.connect()
        try:
            node = network.add_node(2, str(EDS))
            with pytest.raises(SdoAbortedError, match="0x06040041"):
                node.sdo[0x1A00][1].raw = 0x10000020  # the device type is not mappable
            with pytest.raises(SdoAbortedError, match="0x06040041"):
                node.sdo[0x1A00][1].raw = 0x60640010  # position actual is 32 bits, not 16
            node.sdo[0x1A00][3].raw = 0x60410010
            with pytest.raises(SdoAbortedError, match="0x06040042"):
                node.sdo[0x1A00][0].raw = 3  # 32 + 32 + 16 bits
            with pytest.raises(SdoAbortedError, match="0x06090030"):
                node.sdo[0x6060].raw = 8  # cyclic synchronous position: not in 0x6502
            with pytest.raises(SdoAbortedError, match="0x06010002"):
                node.sdo[0x6091][1].raw = 50  # the gear ratio is commissioned, read-only on CAN
        finally:
            network.disconnect()


def test_free_running_plant_follows_the_wall_clock() -> None:
    now = [100.0]
    config = can_config(emulator={"mode": "free-running"})
    bus = can.Bus(interface="virtual", channel=config.backend.options["channel"])
    emulator = create_emulator(emulator_info(config), bus, clock=lambda: now[0])
    master = can.Bus(interface="virtual", channel=config.backend.options["channel"])
    emulator.start()
    try:
        assert not emulator.lockstep
        sync = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
        counted = emulator.counters.syncs
        for dt in (0.0, 0.0055, 0.0025):  # the first SYNC starts the clock; then 5.5 ms, 2.5 ms
            now[0] += dt
            master.send(sync)
            counted += 1
            deadline = time.monotonic() + 5
            while emulator.counters.syncs < counted and time.monotonic() < deadline:
                time.sleep(0.001)
        # 1 ms samples: 5 at the second SYNC (0.5 ms carried), 3 at the third
        assert emulator.plant.t == pytest.approx(0.008, abs=1e-12)
    finally:
        master.shutdown()
        emulator.stop()


def test_a_late_read_judges_the_tpdos_by_their_arrival() -> None:
    """With a real-time clock the loop reads a tick after the SYNC: TPDOs that came in before
    the deadline are fresh, ones that came in after it are stale although they are there."""
    config = can_config(feedback_deadline=0.01)
    with emulated_drives(config) as emulator:
        axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
        axes.open()
        try:
            axes.cycle()
            time.sleep(0.05)
            assert axes.read().fresh
            emulator.inject(CanFault(kind="delay-tpdo", axis=0, delay=0.03))
            axes.cycle()
            time.sleep(0.06)
            assert axes.feedback.completed_at > 0 and not axes.read().fresh
            assert axes.counters.stale_cycles == 1
        finally:
            axes.close()
