"""Loss of master: the driver's own heartbeat (python-can's periodic send, started at open) and
each drive's 0x1016 consumer with its 0x6007 reaction. A controller that dies without disabling
(its heartbeat task or bus gone, nothing else sent) must leave no emulated drive in Operation
enabled, within the consumer timeout; a healthy session must never trip it."""

from __future__ import annotations

import contextlib
import time

import can
import pytest

from drivers.canopen.cia402 import Cia402Axes
from drivers.canopen.options import parse_options
from railc_hil.app.assemble import hardware_info, make_law, make_reference, make_session
from railc_hil.app.config import Config
from railc_hil.hal.errors import CommunicationLost
from railc_hil.hal.registry import BackendError
from sim_backend.canopen.node import HEARTBEAT_ERROR
from sim_backend.canopen.state402 import State
from tests.test_can_support import can_config, emulated_drives

MASTER = 0x7F
PERIOD, TIMEOUT = 0.02, 0.5  # the defaults of backend.options


def opened(config: Config) -> Cia402Axes:
    axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
    axes.open()
    return axes


def emcy_codes(frames: list[can.Message]) -> dict[int, set[int]]:
    out: dict[int, set[int]] = {}
    for f in frames:
        if 0x081 <= f.arbitration_id <= 0x0FF and len(f.data) == 8:
            out.setdefault(f.arbitration_id - 0x80, set()).add(int.from_bytes(f.data[:2], "little"))
    return out


def kill_heartbeat(axes: Cia402Axes) -> None:
    """The controller dies as far as the bus can tell: its periodic task stops, nothing more is sent."""
    axes._heartbeat.stop()


def kill_bus(axes: Cia402Axes) -> None:
    """What SIGKILL does: the receive thread stops and the bus (its socket) goes away, without
    any disable; the heartbeat task was the bus's, so it goes with it."""
    axes.network.notifier.stop()
    axes.network.bus.shutdown()


@pytest.mark.parametrize("abort_option", [2, 3])
@pytest.mark.parametrize("kill", [kill_heartbeat, kill_bus], ids=["task-stopped", "bus-closed"])
def test_a_dead_master_leaves_no_drive_enabled(kill, abort_option) -> None:
    config = can_config(abort_connection_option=abort_option)
    with emulated_drives(config) as emulator:
        watcher = can.Bus(interface="virtual", channel=config.backend.options["channel"])
        axes = opened(config)
        try:
            axes.enable()
            for _ in range(5):  # a few cycles with torque on every axis
                axes.cycle()
                assert axes.read().fresh
                axes.write((20.0, -20.0, 10.0))
            axes.cycle()
            axes.read()
            assert all(d.machine.state is State.OPERATION_ENABLED and d.torque != 0.0 for d in emulator.drives)
            while watcher.recv(0) is not None:  # only what follows the death
                pass
            killed = time.time()  # the virtual bus stamps frames with time.time() when sent
            kill(axes)
            deadline = time.monotonic() + 2.0
            while (any(d.machine.state is State.OPERATION_ENABLED for d in emulator.drives)
                   and time.monotonic() < deadline):
                time.sleep(0.002)
            expected = State.SWITCH_ON_DISABLED if abort_option == 2 else State.QUICK_STOP_ACTIVE
            assert [d.machine.state for d in emulator.drives] == [expected] * 3
            assert all(d.torque == 0.0 and d.target == 0 for d in emulator.drives)
            assert emulator.counters.master_heartbeat_lost == 3
            time.sleep(0.1)  # each drive's EMCY follows its state change
            frames = []  # what was sent until now: draining until silence never ends while the drives beat on
            while (msg := watcher.recv(0)) is not None:
                frames.append(msg)
            beats = [f.timestamp for f in frames if f.arbitration_id == 0x700 + MASTER]
            emcys = [f for f in frames if 0x081 <= f.arbitration_id <= 0x0FF]
            assert emcy_codes(emcys) == {1: {HEARTBEAT_ERROR}, 2: {HEARTBEAT_ERROR}, 3: {HEARTBEAT_ERROR}}
            assert not beats or max(beats) < min(f.timestamp for f in emcys)  # the heartbeat did stop
            # each drive reacts the consumer timeout after the last beat it saw (the last one
            # before the kill is at most one period old), not before, and within 0.3 s after (a loaded machine)
            for f in emcys:
                if beats:
                    assert TIMEOUT - 0.002 <= f.timestamp - max(beats) <= TIMEOUT + 0.3, f.timestamp - max(beats)
                else:
                    assert TIMEOUT - PERIOD - 0.002 <= f.timestamp - killed <= TIMEOUT + 0.3, f.timestamp - killed
        finally:
            watcher.shutdown()
            with contextlib.suppress(CommunicationLost):  # the disable of close() on a dead bus
                axes.close()


def test_a_healthy_session_never_trips_the_consumer() -> None:
    config = can_config(duration=0.3, iterations=4)
    with emulated_drives(config) as emulator:
        reference = make_reference(config)
        seen: list[tuple[int, int, list]] = []

        def on_status(state: str, iteration: int, reason: str | None) -> None:
            if state == "running":  # the drives are enabled and watching the master
                seen.append((iteration, emulator.counters.master_heartbeat_lost,
                             [(d.consumer, d.master_seen is not None) for d in emulator.drives]))

        session = make_session(config, reference, make_law(config, reference.n_samples), on_status=on_status)
        summaries = session.run(config.run.iterations)
        assert [s.status for s in summaries] == ["completed"] * 4
        assert [i for i, _, _ in seen] == [0, 1, 2, 3]
        assert all(lost == 0 for _, lost, _ in seen)
        assert all(w == [((MASTER, TIMEOUT), True)] * 3 for _, _, w in seen)
        assert session.axes.counters.emergencies == 0


def test_open_writes_and_verifies_the_loss_of_master_objects() -> None:
    config = can_config(master_node_id=0x70, master_heartbeat_period=0.01, master_heartbeat_timeout=0.04)
    with emulated_drives(config) as emulator:
        assert all(d.consumer is None for d in emulator.drives)  # never told about a master: not watching
        axes = opened(config)
        try:
            for d in emulator.drives:
                assert d.value(0x1016, 1) == 0x70 << 16 | 40
                assert d.value(0x6007) == 2
                assert d.consumer == (0x70, 0.04)
            assert emulator.counters.unknown_cob_id == 0  # the master's heartbeat is known traffic
        finally:
            axes.close()


def test_a_drive_never_configured_by_a_master_does_not_monitor() -> None:
    config = can_config()
    with emulated_drives(config) as emulator:
        talker = can.Bus(interface="virtual", channel=config.backend.options["channel"])
        try:  # another node's heartbeats start and stop: nobody told the drives to watch it
            task = talker.send_periodic(can.Message(arbitration_id=0x700 + MASTER, data=b"\x05",
                                                    is_extended_id=False), PERIOD)
            time.sleep(0.05)
            task.stop()
            time.sleep(2 * TIMEOUT)
        finally:
            talker.shutdown()
        assert emulator.counters.master_heartbeat_lost == 0
        assert all(d.consumer is None and d.error_code == 0 for d in emulator.drives)


def test_a_drive_refusing_the_consumer_objects_is_named_at_open() -> None:
    config = can_config(emulator={"faults": [{"kind": "no-master-monitoring", "axis": 1}]})
    with emulated_drives(config):
        axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
        with pytest.raises(BackendError, match=r"q2 \(node 2\): SDO write of 2 to 0x6007: .*"
                                               r"loss-of-master reaction: abort connection option code 0x6007"):
            axes.open()
        assert axes.network is None and axes._heartbeat is None


def test_the_emulator_refuses_an_unknown_abort_option() -> None:
    config = can_config()
    with emulated_drives(config):
        axes = opened(config)
        try:
            with pytest.raises(BackendError, match=r"d3 \(node 3\): SDO write of 7 to 0x6007"):
                axes.drives[2].write(0x6007, None, 7)
        finally:
            axes.close()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"master_node_id": 2}, r"master_node_id: 2 is also a drive's node id"),
        ({"master_heartbeat_timeout": 0.01}, r"master_heartbeat_timeout: 0\.01 s must exceed"),
        ({"master_heartbeat_timeout": 70.0}, r"does not fit 0x1016"),
        ({"abort_connection_option": 0}, r"abort_connection_option"),
    ],
)
def test_bad_master_options_are_named(change, message) -> None:
    data = can_config().model_dump()
    data["backend"]["options"].update(change)
    with pytest.raises(BackendError, match=message):
        parse_options(hardware_info(Config.model_validate(data)))
