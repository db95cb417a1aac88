"""The drives' command timeout (their communication watchdog, docs/serial.md): written and read back
at open, never tripping in a healthy run (between passes included, where the driver's keeper
repeats the last command), and powering every emulated drive off with the communication-timeout
fault when the controller dies: its ports closed under it, or its process SIGKILLed. All against
the emulator process on real pseudo-terminals; short passes (0.5 s, 45 samples)."""

from __future__ import annotations

import gc
import re
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import tomli_w

from drivers.modbus.rtu import ModbusAxes
from railc_hil.app.assemble import create_backend
from railc_hil.hal.axes import AxisStatus
from railc_hil.hal.registry import BackendError
from sim_backend.modbus.process import SerialPlantProcess
from tests.modbus_hil import MAP, SHORT, experiment, session, with_ports

TIMEOUT_CODE = 5  # configs/dcs303-modbus.toml: [watchdog] fault_code, "communication timeout"
ROOT = Path(__file__).resolve().parents[1]


def assert_timed_out(report: dict, timeout: float) -> None:
    """Every drive powered itself off: command zeroed, the timeout fault latched, tripped after
    the timeout's silence and not much later (the emulator's select loop wakes at the deadline)."""
    assert report["timeouts"] == 3, report
    for d in report["drives"]:
        assert not d["enabled"] and d["command"] == 0 and d["torque"] == 0.0, d
        assert d["fault_code"] == TIMEOUT_CODE, d
        assert timeout <= d["tripped_after"] < timeout + 0.5, d  # the emulator's own scheduling, on a busy host


@pytest.mark.parametrize("command_timeout", [None, 0.2])
def test_a_healthy_run_never_trips_it_between_passes_either(tmp_path, command_timeout) -> None:
    """Default: max(250 ms, 10 Ts) + (2 retries + 1) x 0.5 s reply timeout (a stepped clock); 200 ms
    while the session idles at least 0.4 s between passes (a slow commit, a daemon's period) and
    only the keeper's writes hold the watchdog off."""
    path = experiment(tmp_path, command_timeout=command_timeout, **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        config = with_ports(path, plant.paths)
        s = session(config)
        s.on_pass = lambda summary, signals: time.sleep(0.2)
        summaries = s.run(3, period=0.6)
        report = plant.stop()
    assert [x.status for x in summaries] == ["completed"] * 3
    expected = 200 if command_timeout else round((max(0.25, 10 * 0.0111) + 5 * 0.5) * 1e3)
    assert s.axes.command_timeout_ms == expected
    assert report["timeouts"] == 0
    for d in report["drives"]:
        assert d["command_timeout_ms"] == expected and d["fault_code"] == 0 and d["tripped_after"] is None, d



def heap_slower_to_collect_than(seconds: float) -> list:
    """Objects the collector must scan, added until one full collection takes ``seconds`` (at most
    6 million lists, 0.4 GB): what a loaded host does to a smaller heap (a 30 ms collection of
    this process took 290 ms while four busy processes shared its two cores)."""
    heap: list = []
    while len(heap) < 6_000_000:
        heap.extend([] for _ in range(500_000))
        started = time.perf_counter()
        gc.collect()
        if time.perf_counter() - started > seconds:
            return heap
    pytest.skip(f"a collection of 6 million objects takes under {seconds} s here")


def test_a_slow_collection_of_the_heap_never_trips_it(tmp_path) -> None:
    """The session collects the whole heap before the drives are enabled, never while only the
    keeper (a thread, which needs the GIL the collector holds) holds their command timeout off."""
    timeout = 0.2
    path = experiment(tmp_path, command_timeout=timeout, **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        s = session(with_ports(path, plant.paths))
        heap = heap_slower_to_collect_than(timeout + 0.1)
        try:
            summaries = s.run(2)
        finally:
            del heap
        report = plant.stop()
    assert [x.status for x in summaries] == ["completed"] * 2
    assert report["timeouts"] == 0, report

def cycles(axes: ModbusAxes, n: int) -> None:
    for _ in range(n):
        axes.read()
        axes.write((1.0, 1.0, 1.0))
        axes.cycle()



def test_the_keeper_repeats_the_command_a_quarter_timeout_after_the_last_one_was_sent(tmp_path) -> None:
    """The keeper starts later than the last command (after enable()'s status read, or a session
    busy before hold()): its first repeat is due a quarter of the timeout after that command was
    sent, not after its own start, or the two delays add up to the timeout."""
    timeout = 0.4
    path = experiment(tmp_path, command_timeout=timeout, **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        axes = create_backend(with_ports(path, plant.paths))
        axes.open()
        axes.enable()
        try:
            cycles(axes, 1)  # the pass's read stops enable()'s keeper; its write is the last command
            time.sleep(0.8 * timeout)  # then 320 ms before hold(): a quarter more would be 420 ms of silence
            axes.hold()
            time.sleep(timeout)  # the keeper alone
            cycles(axes, 1)
        finally:
            axes.disable()
            axes.close()
        report = plant.stop()
    assert report["timeouts"] == 0, report

def test_a_controller_that_dies_mid_pass_leaves_every_drive_off(tmp_path) -> None:
    """The driver's ports closed under it mid-pass, without disable(): each drive powers off by
    itself within the timeout, and a new master finds the fault latched in the registers."""
    timeout = 0.1
    path = experiment(tmp_path, command_timeout=timeout, **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        config = with_ports(path, plant.paths)
        axes = create_backend(config)
        axes.open()
        axes.enable()
        cycles(axes, 1)  # the first read stops the keeper enable() started
        before = axes.stats.requests
        cycles(axes, 19)  # the watchdog costs the hot path nothing: one FC03 + one FC16 per axis per cycle
        assert axes.stats.requests - before == 19 * 2 * 3
        for link in axes.links:  # what the kernel does to a killed process's ports
            link.port.close()
        axes.links = []
        time.sleep(timeout + 0.2)
        again = create_backend(config)  # the lines outlive their master: a new one can look
        again.open()
        try:
            state = again.read()
            assert all(AxisStatus.ENABLED not in s and AxisStatus.READY in s for s in state.status)
            with pytest.raises(BackendError, match=r"drives did not enable: q1 \(status 0x0005, fault code 5 "
                                                   r"\(communication timeout\)\); q2 .*; d3 \(status 0x0005"):
                again.enable()
        finally:
            again.close()
        report = plant.stop()
    assert_timed_out(report, timeout)
    assert report["steps"] == 20


CONTROLLER = """
import sys
from pathlib import Path
from railc_hil.app.config import load_config
from tests.modbus_hil import session
s = session(load_config(Path(sys.argv[1])))
s.on_pass = lambda summary, signals: print(summary.status, flush=True)
s.run(1000)
"""


def test_a_sigkilled_controller_leaves_every_drive_off(tmp_path) -> None:
    """A controller process running passes is SIGKILLed just after a pass (its keeper running, or
    the next pass starting): nothing disables the drives but their own watchdog."""
    timeout = 0.1
    path = experiment(tmp_path, command_timeout=timeout, **SHORT)
    with SerialPlantProcess(path, lines=3) as plant:
        data = tomllib.loads(path.read_text())
        data["backend"]["options"]["ports"] = plant.paths
        path.write_text(tomli_w.dumps(data))
        controller = subprocess.Popen([sys.executable, "-c", CONTROLLER, str(path)], cwd=ROOT, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True)
        try:
            printed = [controller.stdout.readline().strip() for _ in range(2)]
        finally:
            controller.send_signal(signal.SIGKILL)
            _, err = controller.communicate(timeout=10)
        assert printed == ["completed"] * 2, err
        assert controller.returncode == -signal.SIGKILL
        time.sleep(timeout + 0.2)
        report = plant.stop()
    assert_timed_out(report, timeout)


def test_the_timeout_is_read_back_at_open(tmp_path) -> None:
    """A drive that clips the value (the emulated firmware holds at most 60 s) and a drive without
    the register (the driver's map puts it where the emulated drives have none) are refused at
    open, before anything is enabled."""
    path = experiment(tmp_path, command_timeout=65.0, **SHORT)
    elsewhere = tmp_path / "map.toml"
    elsewhere.write_text(MAP.read_text().replace("command_timeout = { address = 20 }",
                                                 "command_timeout = { address = 21 }"))
    with SerialPlantProcess(path, lines=3) as plant:
        with pytest.raises(BackendError, match=r"the command timeout \(register 20\) was written as 65000 ms, but "
                                               r"q1 reads back 60000 ms, q2 reads back 60000 ms, d3 reads back 60000"):
            create_backend(with_ports(path, plant.paths)).open()
        config = with_ports(path, plant.paths)
        options = dict(config.backend.options, map=str(elsewhere), command_timeout=0.5)
        with pytest.raises(BackendError, match=r"setting the drives' command timeout failed: .*writing the command "
                                               r"timeout \(FC16\) failed 3 times: exception 0x02"):
            create_backend(with_ports(path, plant.paths, options=options)).open()
        report = plant.stop()
    assert all(not d["enabled"] and d["fault_code"] == 0 for d in report["drives"])


@pytest.mark.parametrize(("timeout", "message"), [
    (0.02, "command_timeout: 20 ms is shorter than two cycles (22.2 ms)"),
    (70.0, "command_timeout: 70 s is more than the 16-bit ms register holds"),
])
def test_a_timeout_the_drives_cannot_keep_is_refused(tmp_path, timeout, message) -> None:
    path = experiment(tmp_path, command_timeout=timeout, **SHORT)
    with pytest.raises(BackendError, match=re.escape(message)):
        create_backend(with_ports(path, ["a", "b", "c"]))
