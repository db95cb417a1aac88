"""Malformed traffic is counted and survived on both sides: wrong DLC, unknown COB-IDs, PDOs
before configuration and a babbling node, sent by a third bus on the same virtual channel."""

from __future__ import annotations

import threading
import time

import can
import pytest

from drivers.canopen.cia402 import Cia402Axes
from drivers.canopen.options import parse_options
from railc_hil.app.assemble import hardware_info
from tests.test_can_support import can_config, emulated_drives, run

BABBLE = 2000


def frame(cob_id: int, data: bytes, extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=extended)


def settle(read, expected, timeout: float = 5.0):
    """The receive threads count asynchronously; wait until they have seen everything."""
    deadline = time.monotonic() + timeout
    while read() != expected and time.monotonic() < deadline:
        time.sleep(0.01)
    return read()


@pytest.fixture
def rig():
    # a generous deadline: the babbler is a thread of this process, and on a busy machine its
    # GIL share may hold a SYNC's answer up for tens of ms; a late sample is not what this tests
    config = can_config(feedback_deadline=1.0)
    with emulated_drives(config) as emulator:
        rogue = can.Bus(interface="virtual", channel=config.backend.options["channel"])
        try:
            yield config, emulator, rogue
        finally:
            rogue.shutdown()


def test_rpdo_before_the_node_is_started_is_counted_and_ignored(rig) -> None:
    config, emulator, rogue = rig
    rogue.send(frame(0x201, bytes([0x0F, 0x00, 0xE8, 0x03])))  # enable operation, 100 %: must not act
    assert settle(lambda: emulator.counters.pdo_before_operational, 1) == 1
    assert emulator.drives[0].target == 0 and emulator.drives[0].torque == 0.0
    assert run(config)[0][0].status == "completed"


def test_pdos_before_configuration_are_counted_and_the_run_goes_on() -> None:
    # lockstep: the feedback deadline only proves liveness, so a loaded machine must not make a
    # sample stale (the early PDOs, not the machine's speed, are what this test is about)
    config = can_config(iterations=1, emulator={"faults": [{"kind": "early-pdo", "axis": 0}]}, feedback_deadline=1.0)
    with emulated_drives(config):
        summaries, axes = run(config)
    assert summaries[0].status == "completed"
    assert axes.counters.pdo_before_configuration >= 10  # one per SDO request of node 1 during open
    assert axes.counters.stale_cycles == 0


def test_wrong_dlc_unknown_ids_and_a_babbling_node_are_counted_and_survived(rig) -> None:
    config, emulator, rogue = rig
    axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
    axes.open()
    try:
        axes.enable()
        emulator.place((0.0, 1.0, 0.0), (0.0, 0.0, 0.0))  # the ideal reset, as the session makes it
        axes.cycle()
        assert axes.read().q[1] == pytest.approx(1.0, abs=1e-4)
        babbler = threading.Thread(target=lambda: [rogue.send(frame(0x050, b"\xff" * 8)) for _ in range(BABBLE)])
        fresh = []
        for k in range(300):
            if k == 50:
                for f in (frame(0x123, b"\x01"), frame(0x18FF50E5, b"\x02" * 8, extended=True), frame(0x7FF, b""),
                          frame(0x181, b"\x00\x00\x00"),  # TPDO1 of node 1, 3 bytes instead of 8
                          frame(0x202, b"\x0f\x00"),  # RPDO1 of node 2, 2 bytes instead of 4
                          frame(0x080, b"\x00\x00\x00")):  # SYNC with 3 bytes
                    rogue.send(f)
            if k == 100:
                babbler.start()
            axes.cycle()
            state = axes.read()
            fresh.append(state.fresh)
            axes.write((0.0, 0.0, 25.0))
        babbler.join(10)
    finally:
        axes.close()
    assert all(fresh)
    unknown = 3 + BABBLE
    assert settle(lambda: axes.counters.unknown_cob_id, unknown) == unknown
    assert axes.counters.wrong_dlc == 2  # the short TPDO and the short RPDO (SYNC may have any length)
    assert settle(lambda: emulator.counters.unknown_cob_id, unknown) == unknown
    assert emulator.counters.wrong_dlc == 2  # the short RPDO and the short SYNC
    # the short SYNC was no plant step; besides the 300: one at open, at the reset, at the quick stop
    assert emulator.counters.syncs == 300 + 3
