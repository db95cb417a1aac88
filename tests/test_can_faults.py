"""Each fault the plant emulator injects ends in the service's safe state: the pass is aborted
with a reason naming the axis and the fault, nothing is learned from it, every drive is out of
Operation enabled with zero torque, and the driver has closed the bus."""

from __future__ import annotations

import re

import can
import pytest
from can.interfaces.virtual import VirtualBus

from drivers.canopen.cia402 import Cia402Axes
from drivers.canopen.options import parse_options
from railc_hil.app.assemble import hardware_info, make_law, make_reference, make_session
from railc_hil.hal.axes import Phase
from railc_hil.hal.registry import BackendError
from sim_backend.canopen.state402 import State
from tests.test_can_support import can_config, emulated_drives, run

FAULT_PASS, FAULT_SAMPLE = 1, 40


def assert_safe(emulator, axes: Cia402Axes) -> None:
    assert axes.phase is Phase.CLOSED and axes.network is None
    for d in emulator.drives:
        assert d.machine.state is not State.OPERATION_ENABLED, (d.node.id, d.machine.state)
        assert d.torque == 0.0


def case(fault: dict, reason: str, **options) -> pytest.ParameterSet:
    return pytest.param(fault, options, reason, id=fault["kind"])


@pytest.mark.parametrize(
    ("fault", "options", "reason"),
    [
        case({"kind": "drop-tpdo", "axis": 1}, r"stale feedback for 4 cycles"),
        case({"kind": "delay-tpdo", "axis": 0, "delay": 0.2}, r"stale feedback", feedback_deadline=0.02),
        case({"kind": "emcy", "axis": 2, "code": 0x2310}, r"drive fault \(d3: EMERGENCY\)"),
        case({"kind": "drive-fault", "axis": 1}, r"drive fault \(q2: DRIVE\)"),
        # its TPDOs stop with everything else; a short deadline makes that the first thing seen
        case({"kind": "silent", "axis": 0}, r"stale feedback", feedback_deadline=0.02),
        # 15 periods of timeout: on a loaded two-core machine 0.15 s (7 periods) went by without a
        # heartbeat from any node in a healthy pass
        case({"kind": "no-heartbeat", "axis": 2}, r"drive fault \(d3: COMMUNICATION\)", heartbeat_period=0.02,
             heartbeat_timeout=0.3),
    ],
)
def test_fault_aborts_the_pass_into_the_safe_state(fault, options, reason) -> None:
    # no-heartbeat needs the pass to outlast the heartbeat timeout in wall time: 8 s of samples take
    # about 1.2 s here, four times the timeout, so a faster machine still sees the fault
    duration = 8.0 if fault["kind"] == "no-heartbeat" else 0.3
    scheduled = {**fault, "iteration": FAULT_PASS, "sample": FAULT_SAMPLE}
    config = can_config(duration=duration, iterations=3, emulator={"faults": [scheduled]}, **options)
    with emulated_drives(config) as emulator:
        summaries, axes = run(config)
        assert [s.status for s in summaries] == ["completed", "aborted"]
        assert summaries[1].iteration == FAULT_PASS
        assert re.search(reason, summaries[1].reason or ""), summaries[1].reason
        assert_safe(emulator, axes)


def test_a_drive_refusing_enable_names_axis_and_state_and_leaves_all_disabled() -> None:
    config = can_config(iterations=1, emulator={"faults": [{"kind": "refuse-enable", "axis": 1}]}, state_timeout=0.1)
    with emulated_drives(config) as emulator:
        with pytest.raises(BackendError, match=r"q2 \(node 2\): not OPERATION ENABLED .* stays in SWITCH ON DISABLED"):
            run(config)
        first = emulator.drives[0]
        assert first.machine.state is State.SWITCH_ON_DISABLED  # it had been enabled, and was disabled again
        assert all(d.torque == 0.0 for d in emulator.drives)


def test_emcy_error_reset_is_not_a_fault() -> None:
    """EMCY 0x0000 (error reset) ends an emergency; it must not trip a healthy pass."""
    config = can_config()
    with emulated_drives(config) as emulator:
        axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
        axes.open()
        try:
            emulator.drives[0].node.emcy.reset()
            emulator.drives[1].node.emcy.send(0x2310, 0x01)
            for _ in range(3):  # the EMCYs went out before these SYNCs, so they are in by now
                axes.cycle()
                state = axes.read()
            assert state.fresh and state.faults[0] == 0 and state.faults[1] != 0
        finally:
            axes.close()


def test_a_bus_that_refuses_one_drives_sdo_does_not_keep_the_others_enabled(monkeypatch) -> None:
    """The abort path talks to each drive in turn; a CanError (ENOBUFS) on drive 1's SDO
    requests must not stop drives 2 and 3 from getting quick stop and disable voltage."""
    scheduled = {"kind": "drive-fault", "axis": 0, "iteration": 1, "sample": FAULT_SAMPLE}
    config = can_config(duration=0.3, iterations=3, emulator={"faults": [scheduled]})
    refusing = {"on": False}
    send = VirtualBus.send

    def send_or_refuse(bus, msg, timeout=None):
        if refusing["on"] and msg.arbitration_id == 0x601:  # SDO requests to node 1
            raise can.CanOperationError("Failed to transmit: [Errno 105] No buffer space available")
        return send(bus, msg, timeout)

    monkeypatch.setattr(VirtualBus, "send", send_or_refuse)
    with emulated_drives(config) as emulator:
        reference = make_reference(config)

        def on_status(state: str, iteration: int, reason: str | None) -> None:
            # from pass 1 on: after each completed pass the watched objects are read back by SDO
            refusing["on"] = refusing["on"] or (state == "running" and iteration >= 1)

        session = make_session(config, reference, make_law(config, reference.n_samples), on_status=on_status)
        summaries = session.run(config.run.iterations)
        assert [s.status for s in summaries] == ["completed", "aborted"]
        for d in emulator.drives[1:]:
            assert d.machine.state is not State.OPERATION_ENABLED, (d.node.id, d.machine.state)
            assert d.torque == 0.0
        assert session.axes.phase is Phase.CLOSED
