"""Emulator control off the axis interface and the error contract.

A plant emulator's controls (pass index, ideal reset, injected faults: railc_hil/hal/emulator.py)
reach it either as the backend itself (``sim``) or over its own control socket beside the wire
(sim_backend/control.py), never through the driver: a real driver has no emulator. The session
treats an AxisError (railc_hil/hal/errors.py) as a fault and anything else as a bug, and
disables first either way.
"""

from __future__ import annotations

import logging
import socket

import numpy as np
import pytest

from railc_hil.app.assemble import make_law, make_reference, make_session
from railc_hil.hal.errors import AxisError, BackendError, CommunicationLost
from sim_backend.canopen.state402 import State
from sim_backend.control import ControlClient, ControlServer
from tests.test_can_support import can_config, emulated_drives
from tests.test_session import experiment, make_rig

# -- the session and the in-process emulator ------------------------------------------------------


class Spy:
    """An EmulatorControl that records each call and passes it on to the real one."""

    def __init__(self, target) -> None:
        self.target, self.calls = target, []

    def start_pass(self, iteration: int) -> None:
        self.calls.append(("start_pass", iteration))
        self.target.start_pass(iteration)

    def end_pass(self) -> None:
        self.calls.append(("end_pass",))
        self.target.end_pass()

    def place(self, q, qdot) -> bool:
        self.calls.append(("place", q, qdot))
        return self.target.place(q, qdot)


def test_the_session_places_and_tells_passes_through_the_emulator_control(tmp_path) -> None:
    """Each pass: place at (q_d(0), qdot_d(0)), start_pass(i), the pass, end_pass; tick 0 reads
    exactly the placed state (the cycle after placing does not step the plant)."""
    config = experiment(0.3)
    reference = make_reference(config)
    with make_rig(config, tmp_path) as rig:
        spy = rig.session.emulator = Spy(rig.emulator)
        summaries = rig.run(2)
        first_q = [rig.store.signals(rig.run_id, i)["q"][0] for i in range(2)]
    start = ("place", tuple(reference.q_rows[0]), tuple(reference.qdot_rows[0]))
    assert spy.calls == [start, ("start_pass", 0), ("end_pass",), start, ("start_pass", 1), ("end_pass",)]
    assert [s.reset_error for s in summaries] == [[0.0, 0.0, 0.0]] * 2
    assert all(np.array_equal(q, reference.q[0]) for q in first_q)


def note_disable(emulator, order: list[str], text: str) -> None:
    """``text`` on ``order`` at each _disable() of the emulator, which then disables."""
    disable = emulator._disable

    def noted() -> None:  # returns None, as the hook it stands for (the compiled caller checks)
        order.append(text)
        disable()

    emulator._disable = noted


def test_an_aborted_pass_ends_the_emulators_pass_after_disabling(tmp_path) -> None:
    config = experiment(0.3)
    with make_rig(config, tmp_path) as rig:
        emulator = rig.emulator
        order: list[str] = []
        spy = rig.session.emulator = Spy(emulator)
        spy.end_pass = lambda: order.append("end_pass (enabled)" if emulator.enabled else "end_pass")
        note_disable(emulator, order, "disable")
        fail_reading_in_pass(rig, 0, CommunicationLost("q1: the port is gone"))
        rig.run(2)
    assert order == ["disable", "end_pass"]  # and close() finds the axes disabled already


# -- the error contract ---------------------------------------------------------------------------


def fail_reading_in_pass(rig, iteration: int, exc: Exception) -> None:
    """From 0.1 s into pass ``iteration`` on, reading the axes raises ``exc``."""
    emulator = rig.emulator

    def fail() -> BaseException | None:
        return exc if rig.law.iteration == iteration and emulator.plant.t > 0.1 else None

    emulator.fail = fail


def test_an_axis_error_is_a_fault_stored_with_its_message_and_no_traceback(tmp_path, caplog) -> None:
    with make_rig(experiment(0.3), tmp_path) as rig, caplog.at_level(logging.ERROR):
        fail_reading_in_pass(rig, 1, CommunicationLost("q2: no reply within 20 ms"))
        summaries = rig.run(3)
        assert [s.status for s in summaries] == ["completed", "aborted"]
        assert summaries[1].reason == "q2: no reply within 20 ms"
        assert rig.seen[-1].enabled is False and rig.seen[-1].torque == (0.0, 0.0, 0.0)
        assert rig.seen[-1].rows is not None and rig.seen[-1].rows > 0  # what was recorded before it is kept
    assert not [r for r in caplog.records if r.exc_info], "a fault is not a bug: no traceback"


def test_any_other_exception_is_a_bug_logged_with_its_traceback_after_disabling(tmp_path, caplog) -> None:
    with make_rig(experiment(0.3), tmp_path) as rig, caplog.at_level(logging.ERROR):
        emulator = rig.emulator
        order: list[str] = []
        note_disable(emulator, order, "disabled")
        session_log = logging.getLogger("railc_hil.runtime.session")
        note = logging.Filter()
        note.filter = lambda record: order.append(record.getMessage()) or True
        session_log.addFilter(note)
        fail_reading_in_pass(rig, 1, ZeroDivisionError("float division by zero"))
        try:
            summaries = rig.run(3)
        finally:
            session_log.removeFilter(note)
    assert [s.status for s in summaries] == ["completed", "aborted"]
    assert summaries[1].reason == "bug: ZeroDivisionError: float division by zero (traceback in the log)"
    bugs = [r for r in caplog.records if r.exc_info and "a bug" in r.getMessage()]
    assert len(bugs) == 1 and bugs[0].exc_info[0] is ZeroDivisionError
    assert order[0] == "disabled" and "a bug" in order[1], order  # disabled first, then logged
    assert not emulator.enabled and emulator.torque == (0.0, 0.0, 0.0)


# -- CAN: the driver has no emulator; the session reaches it beside the bus -----------------------


def can_session(config):
    reference = make_reference(config)
    return make_session(config, reference, make_law(config, reference.n_samples))


def test_a_can_driver_has_no_emulator_and_the_ideal_reset_goes_beside_the_bus() -> None:
    config = can_config(iterations=2, feedback_deadline=1.0)
    with emulated_drives(config) as emulator:
        session = can_session(config)
        assert session.axes.emulator is None  # the driver: nothing of the emulator
        assert isinstance(session.emulator, ControlClient)
        summaries = session.run(2)
        assert emulator.control.calls == 3 * 2  # place, start_pass, end_pass per pass
    assert [s.status for s in summaries] == ["completed"] * 2
    assert [s.reset_error for s in summaries] == [[0.0, 0.0, 0.0]] * 2


def test_without_a_control_socket_the_session_moves_the_can_drives_to_the_start() -> None:
    """What real drives get: no [emulator] control, no ideal reset, a move."""
    config = can_config(duration=0.2, iterations=1, emulator={"control": None}, feedback_deadline=1.0)
    with emulated_drives(config) as emulator:
        session = can_session(config)
        assert session.control is None
        (summary,) = session.run(1)
        assert emulator.control is None
    assert summary.status == "completed"
    assert 0 < max(map(abs, summary.reset_error)) <= config.reset.settle_position


def test_a_can_driver_raising_a_bug_still_leaves_every_drive_disabled(caplog) -> None:
    config = can_config(iterations=2, feedback_deadline=1.0)
    with emulated_drives(config) as emulator, caplog.at_level(logging.ERROR):
        session = can_session(config)
        axes, reads = session.axes, [0]
        read = axes._read

        def read_then_fail():
            reads[0] += 1
            if reads[0] == 400:  # pass 1, mid-pass
                raise KeyError("a driver's own bug")
            return read()

        axes._read = read_then_fail
        summaries = session.run(2)
        states = [d.machine.state for d in emulator.drives]
        torques = [d.torque for d in emulator.drives]
    assert [s.status for s in summaries] == ["completed", "aborted"]
    assert summaries[1].reason.startswith("bug: KeyError")
    assert State.OPERATION_ENABLED not in states and torques == [0.0, 0.0, 0.0]
    assert any(r.exc_info and r.exc_info[0] is KeyError for r in caplog.records)


# -- the control socket itself --------------------------------------------------------------------


class Refusing:
    def start_pass(self, iteration: int) -> None:
        raise ValueError(f"no pass {iteration} here")

    def end_pass(self) -> None:
        pass

    def place(self, q, qdot) -> bool:
        return False


def test_the_control_socket_answers_refuses_and_is_missed_with_its_path(tmp_path) -> None:
    path = tmp_path / "emulator.sock"
    client = ControlClient(path, timeout=1.0)
    with pytest.raises(CommunicationLost, match=rf"emulator control {path}: start_pass: .*No such file"):
        client.start_pass(0)
    server = ControlServer(path, Refusing()).serve_in_thread()
    try:
        assert client.place((0.0,), (0.0,)) is False
        client.end_pass()
        with pytest.raises(AxisError, match=r"start_pass: the emulator refused: ValueError: no pass 7 here"):
            client.start_pass(7)
        assert server.calls == 3
        with pytest.raises(BackendError, match="another emulator serves"):
            ControlServer(path, Refusing())
    finally:
        server.close()
    assert not path.exists()


def test_a_socket_left_by_a_killed_emulator_is_taken_over_and_a_file_is_not(tmp_path) -> None:
    stale = tmp_path / "stale.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.bind(str(stale))  # bound, never listened on, closed: what a SIGKILLed emulator leaves
    server = ControlServer(stale, Refusing()).serve_in_thread()
    try:
        assert ControlClient(stale).place((1.0,), (0.0,)) is False
    finally:
        server.close()
    regular = tmp_path / "not-a-socket"
    regular.write_text("keep me")
    with pytest.raises(BackendError, match="exists and is not a socket"):
        ControlServer(regular, Refusing())
    assert regular.read_text() == "keep me"
