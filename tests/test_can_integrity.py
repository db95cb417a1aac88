"""Issue 12 class 5: a third node on the CAN bus (drivers/canopen/integrity.py). It replays the
drives' TPDOs after every SYNC, sends SYNCs of its own, writes 0x6072 / 0x1016 between passes,
and floods stray SDO responses; each is detected, and none lets a forged pass be learned from."""

from __future__ import annotations

import re
import threading
import time

import can
import pytest

from drivers.canopen.cia402 import Cia402Axes
from drivers.canopen.integrity import answers
from drivers.canopen.options import parse_options
from railc_hil.app.assemble import hardware_info, make_law, make_reference, make_session
from railc_hil.data.states import LoopState
from railc_hil.hal.registry import BackendError
from tests.test_can_support import can_config, emulated_drives, run

TPDO1 = (0x181, 0x182, 0x183)


class Rogue(can.Listener):
    """A node of its own on the virtual channel: replays each TPDO1 it saw once per SYNC."""

    def __init__(self, channel: str, replay: bool = False) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.replay, self.last, self.sent = replay, {}, 0
        self.notifier = can.Notifier(self.bus, [self])

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id in TPDO1:
            self.last[msg.arbitration_id] = bytes(msg.data)
        elif msg.arbitration_id == 0x080 and self.replay:
            for cob_id, data in list(self.last.items()):
                self.send(cob_id, data)

    def send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        self.sent += 1

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


def sdo_write(node: int, index: int, sub: int, value: int, size: int = 4) -> tuple[int, bytes]:
    """An expedited SDO download of ``size`` bytes, as any node may send it."""
    command = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    data = value.to_bytes(size, "little").ljust(4, b"\0")
    return 0x600 + node, bytes([command, index & 0xFF, index >> 8, sub]) + data


def test_replayed_feedback_aborts_the_pass_and_nothing_is_learned() -> None:
    config = can_config(duration=0.3, iterations=2)
    with emulated_drives(config):
        rogue = Rogue(config.backend.options["channel"], replay=True)
        try:
            summaries, axes = run(config)
        finally:
            rogue.close()
    (summary,) = summaries
    assert summary.status == "aborted" and re.match(r"CAN integrity: \d+ suspect frames this pass", summary.reason)
    assert "more than backend.options.suspect_frames = 3" in summary.reason
    assert summary.bus["duplicate_pdos"] >= 4
    assert axes.counters.duplicate_pdos >= 4


def test_foreign_syncs_abort_the_pass(tmp_path) -> None:
    config = can_config(duration=0.3, iterations=2)
    with emulated_drives(config) as emulator:
        rogue = Rogue(config.backend.options["channel"])
        reference = make_reference(config)

        storms: list[threading.Thread] = []

        def sync_storm(state: LoopState, iteration: int, reason: str | None) -> None:
            if state is LoopState.RUNNING:  # 200 SYNCs of its own, 1 ms apart, during the pass
                storms.append(threading.Thread(target=lambda: [rogue.send(0x080, b"") or time.sleep(0.001)
                                                               for _ in range(200)]))
                storms[-1].start()

        session = make_session(config, reference, make_law(config, reference.n_samples), on_status=sync_storm)
        try:
            summaries = session.run(2)
        finally:
            for storm in storms:
                storm.join(10)
            rogue.close()
    assert summaries[0].status == "aborted" and "CAN integrity" in summaries[0].reason
    assert summaries[0].bus["foreign_syncs"] >= 1
    assert emulator.counters.syncs > 0


def test_max_torque_written_between_passes_aborts_the_next_pass() -> None:
    config = can_config(duration=0.3, iterations=3)
    with emulated_drives(config):
        rogue = Rogue(config.backend.options["channel"])
        reference = make_reference(config)

        def tamper(state: LoopState, iteration: int, reason: str | None) -> None:
            if state is LoopState.IDLE and iteration == 1:  # pass 0 is done and stored
                rogue.send(*sdo_write(2, 0x6072, 0, 1234, size=2))

        session = make_session(config, reference, make_law(config, reference.n_samples), on_status=tamper)
        try:
            summaries = session.run(3)
        finally:
            rogue.close()
    assert [s.status for s in summaries] == ["completed", "aborted"]
    assert summaries[1].reason.startswith("CAN integrity: q2 (node 2) 0x6072 (max torque) is 0x4D2, was 0x1388")
    assert session.law.iteration == 1  # nothing learned from the pass after the write


def test_a_changed_loss_of_master_watch_refuses_to_enable() -> None:
    config = can_config()
    with emulated_drives(config):
        rogue = Rogue(config.backend.options["channel"])
        axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
        axes.open()
        try:
            rogue.send(*sdo_write(3, 0x1016, 1, 0))  # consumer heartbeat time 0: the watch is off
            time.sleep(0.05)
            with pytest.raises(BackendError, match=r"0x1016.1 \(consumer heartbeat time .*\) is 0x0, was 0x7F"):
                axes.enable()
            assert not axes._enabled
        finally:
            axes.close()
            rogue.close()


def test_stray_sdo_responses_do_not_desynchronise_the_client() -> None:
    config = can_config()
    with emulated_drives(config):
        rogue = Rogue(config.backend.options["channel"])
        axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
        axes.open()
        stop = threading.Event()

        def flood() -> None:  # answers to nothing: uploads of 0x1018.1 and a download ack of 0x6072
            while not stop.is_set():
                rogue.send(0x581, bytes([0x43, 0x18, 0x10, 0x01, 1, 2, 3, 4]))
                rogue.send(0x581, bytes([0x60, 0x72, 0x60, 0x00, 0, 0, 0, 0]))
                time.sleep(0.0005)

        flooder = threading.Thread(target=flood, daemon=True)
        try:
            expected = axes.drives[0].read(0x6072)
            flooder.start()
            reads = [axes.drives[0].read(0x6072) for _ in range(40)]
            devices = [axes.drives[0].read(0x1000) for _ in range(10)]
        finally:
            stop.set()
            flooder.join(5)
            axes.close()
            rogue.close()
    assert reads == [expected] * 40 and len(set(devices)) == 1
    assert axes.drives[0].node.sdo.stray > 0


def test_the_pass_summary_carries_the_bus_counters() -> None:
    config = can_config(iterations=2)
    with emulated_drives(config):
        summaries, axes = run(config)
    assert [s.status for s in summaries] == ["completed"] * 2
    for s in summaries:
        assert s.bus["frames_tpdo"] >= 300 * 3 and s.bus["syncs_sent"] >= 300
        assert s.bus["duplicate_pdos"] == s.bus["foreign_syncs"] == 0
    assert sum(s.bus["syncs_sent"] for s in summaries) <= axes.counters.syncs_sent


@pytest.mark.parametrize(("request_", "response", "ok"), [
    (b"\x40\x72\x60\x00" + bytes(4), b"\x4b\x72\x60\x00\xe8\x03\x00\x00", True),
    (b"\x40\x72\x60\x00" + bytes(4), b"\x43\x00\x10\x00\x01\x02\x03\x04", False),  # another object
    (b"\x40\x72\x60\x00" + bytes(4), b"\x60\x72\x60\x00" + bytes(4), False),  # a download ack
    (b"\x40\x72\x60\x00" + bytes(4), b"\x80\x72\x60\x00\x00\x00\x02\x06", True),  # its abort
    (b"\x40\x72\x60\x00" + bytes(4), b"\x80\x00\x10\x00\x00\x00\x02\x06", False),  # someone else's abort
    (b"\x60" + bytes(7), b"\x00" + bytes(7), True),  # upload segment, toggle 0
    (b"\x70" + bytes(7), b"\x00" + bytes(7), False),  # toggle 1 asked, 0 answered
    (b"\x40\x72\x60\x00" + bytes(4), b"\x4b\x72\x60", False),  # short
])
def test_which_responses_answer_which_requests(request_, response, ok) -> None:
    assert answers(request_, request_[1:4] if request_[0] >> 5 in (1, 2) else b"\x72\x60\x00", response) is ok


def test_a_late_answer_after_a_missed_cycle_is_no_duplicate() -> None:
    """On a loaded host a TPDO can miss its cycle and arrive in the next, before that cycle's
    own: the own one then wins and is not counted; a third one is a duplicate again."""
    import canopen

    from drivers.canopen.options import EDS
    from drivers.canopen.pdo import CyclicFeedback

    node = canopen.RemoteNode(1, str(EDS))
    canopen.Network().add_node(node)  # unconnected: the mapping comes from the EDS
    node.tpdo.read(from_od=True)
    pdo = next(p for p in node.tpdo.values() if p.enabled and p.trans_type == 1)
    feedback = CyclicFeedback(1)
    on_tpdo = feedback.handler(0, pdo)
    feedback.armed = True

    def frame(position: int) -> bytearray:
        return bytearray(pdo_bytes(pdo, position))

    feedback.start_cycle()
    on_tpdo(pdo.cob_id, frame(1), 0.0)  # cycle 1 answered
    feedback.start_cycle()  # cycle 2: its answer comes late ...
    feedback.start_cycle()
    on_tpdo(pdo.cob_id, frame(2), 0.0)  # ... in cycle 3, before cycle 3's own
    on_tpdo(pdo.cob_id, frame(3), 0.0)
    assert feedback.counters.duplicate_pdos == 0 and feedback.position[0] == 3
    on_tpdo(pdo.cob_id, frame(99), 0.0)  # a third in one cycle
    feedback.start_cycle()
    on_tpdo(pdo.cob_id, frame(4), 0.0)
    on_tpdo(pdo.cob_id, frame(98), 0.0)  # a second after a cycle that was answered
    assert feedback.counters.duplicate_pdos == 2 and feedback.position[0] == 4


def pdo_bytes(pdo, position: int) -> bytes:
    from drivers.canopen.pdo import layout
    from drivers.canopen.profile import POSITION_ACTUAL

    pack, indices = layout(pdo)
    return pack.pack(*(position if index == POSITION_ACTUAL else 0 for index in indices))
