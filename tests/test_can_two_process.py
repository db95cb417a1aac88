"""The design card's HIL test: the daemon's code path (`railc-hil run`) and the plant emulator
(`railc-hil sim-plant can`) as two processes that share nothing but the CAN wire.

Over SocketCAN vcan0 where there is one (the industrial PC, docs/can.md) or where the test, as
root with iproute2, can create one inside a network namespace of its own; skipped with the
reason where neither works (this machine's kernel has no vcan module). Where vcan is missing
but the test runs as root with iproute2, the same two processes talk over python-can's
udp_multicast interface inside a network namespace that the test creates and deletes itself
(loopback up, 224.0.0.0/4 routed to lo), so no datagram leaves the namespace.

Lockstep is deterministic whatever the bus, so the two processes must reproduce the in-process
run over the virtual bus exactly.
"""

from __future__ import annotations

import json
import os
import selectors
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT, shipped
from tests.test_can_lockstep import wire_tolerance
from tests.test_can_support import CAN_TOML, can_config, emulated_drives, in_process, run

GROUP = "239.74.163.2"  # python-can's IPv4 default group; only ever joined inside the test's namespace
DURATION, PASSES = 0.5, 3
IS_ROOT_WITH_IP = os.geteuid() == 0 and shutil.which("ip") is not None


def ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@contextmanager
def namespace() -> Iterator[str]:
    name = f"railc-can-{uuid.uuid4().hex[:8]}"
    made = ip("netns", "add", name)
    if made.returncode != 0:
        pytest.skip(f"cannot create a network namespace: {made.stderr.strip()}")
    try:
        ip("-n", name, "link", "set", "lo", "up")
        yield name
    finally:
        ip("netns", "delete", name)


def add_vcan(ns: str) -> str | None:
    """vcan0 inside ``ns``; None (and the kernel's answer) when vcan is not available."""
    made = ip("-n", ns, "link", "add", "dev", "vcan0", "type", "vcan")
    if made.returncode != 0:
        return made.stderr.strip() or "ip link add ... type vcan failed"
    ip("-n", ns, "link", "set", "vcan0", "txqueuelen", "1000", "up")
    return None


def vcan_missing_reason() -> str | None:
    """None when vcan works here; else why not."""
    if Path("/sys/class/net/vcan0").exists():
        return None
    if not IS_ROOT_WITH_IP:
        return "no vcan0 interface, and creating one needs root and iproute2"
    with namespace() as ns:
        why = add_vcan(ns)
    return None if why is None else f"SocketCAN vcan is unavailable (the kernel has no vcan module: {why})"


def config_file(tmp_path: Path, interface: str, channel: str) -> Path:
    text = shipped(CAN_TOML.name)
    replacements = [
        ('interface = "virtual"', f'interface = "{interface}"'),
        ('channel = "railc-hil"', f'channel = "{channel}"'),
        ("duration = 6.283185307179586", f"duration = {DURATION}"),
        ("iterations = 16", f"iterations = {PASSES}"),
        ('path = "var/railc-hil.sqlite"', f'path = "{tmp_path / "store.sqlite"}"'),
        ('plots_dir = "var/plots"', f'plots_dir = "{tmp_path / "plots"}"'),
        # lockstep: the deadline only proves liveness (a busy machine must not make a sample stale)
        ("abort_connection_option = 2", "abort_connection_option = 2\nfeedback_deadline = 1.0"),
        ('control = "var/can-emulator.sock"', f'control = "{tmp_path / "emulator.sock"}"'),
    ]
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "can.toml"
    path.write_text(text)
    return path


def wait_for_line(proc: subprocess.Popen, timeout: float) -> str:
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout):
            return ""
        return proc.stdout.readline()


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM, the way systemd stops an emulator; SIGKILL only if it has not gone in 15 s."""
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def two_processes(tmp_path: Path, interface: str, channel: str, prefix: list[str]) -> list[dict]:
    """sim-plant in one process, `run --json` in another; the emulator is stopped by SIGTERM."""
    cfg = str(config_file(tmp_path, interface, channel))
    cli = [sys.executable, "-m", "railc_hil.app.cli"]
    plant = ["sim-plant", "can", "--wire", f"{interface}:{channel}", "--config", cfg]
    emulator = subprocess.Popen([*prefix, *cli, *plant], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    try:
        ready = wait_for_line(emulator, 30)
        assert ready.startswith("sim-plant: CiA 402 drives"), (ready, emulator.poll())
        driver = subprocess.run([*prefix, *cli, "run", "--config", cfg, "--json"], cwd=ROOT, capture_output=True,
                                text=True, timeout=120)
        assert driver.returncode == 0, driver.stderr
    finally:
        stop(emulator)
        emulator.stdout.close()
        emulator.stderr.close()
    assert emulator.returncode == 0
    return [json.loads(line) for line in driver.stdout.splitlines() if line.startswith("{")]


def check_against_one_process(summaries: list[dict]) -> None:
    config = can_config(duration=DURATION, iterations=PASSES, feedback_deadline=1.0)
    with emulated_drives(config):
        one_process = [s.max_abs_error for s in run(config)[0]]
    assert [s["status"] for s in summaries] == ["completed"] * PASSES
    assert [s["max_abs_error"] for s in summaries] == one_process
    reference = np.array([s.max_abs_error for s in in_process(config)])
    assert np.all(np.abs(np.array(one_process) - reference) <= wire_tolerance(config))


def test_two_processes_over_vcan(tmp_path) -> None:
    if Path("/sys/class/net/vcan0").exists():  # set up as in docs/can.md
        check_against_one_process(two_processes(tmp_path, "socketcan", "vcan0", []))
        return
    if not IS_ROOT_WITH_IP:
        pytest.skip("no vcan0 interface, and creating one needs root and iproute2")
    with namespace() as ns:
        why = add_vcan(ns)
        if why is not None:
            pytest.skip(f"SocketCAN vcan is unavailable (the kernel has no vcan module: {why})")
        summaries = two_processes(tmp_path, "socketcan", "vcan0", ["ip", "netns", "exec", ns])
    check_against_one_process(summaries)


def test_two_processes_over_udp_multicast_in_a_namespace(tmp_path) -> None:
    if not IS_ROOT_WITH_IP:
        pytest.skip("the udp_multicast stand-in for vcan needs root and iproute2 for its network namespace")
    pytest.importorskip("msgpack", reason="python-can's udp_multicast interface needs msgpack (python-can[multicast])")
    if vcan_missing_reason() is None:
        pytest.skip("vcan is available here: test_two_processes_over_vcan covers the two processes")
    with namespace() as ns:
        route = ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "lo")
        assert route.returncode == 0, route.stderr
        summaries = two_processes(tmp_path, "udp_multicast", GROUP, ["ip", "netns", "exec", ns])
    check_against_one_process(summaries)


def test_sigkill_of_the_controller_disables_the_drives_of_the_emulator_process(tmp_path) -> None:
    """The loss-of-master reaction across processes: `railc-hil run` is SIGKILLed mid-pass (no
    disable, nothing more on the wire); the sim-plant process's drives must leave Operation
    enabled on their own (0x1016 timeout, 0x6007) and say so when it stops."""
    if not IS_ROOT_WITH_IP:
        pytest.skip("two processes on one bus need vcan0, or root and iproute2 for a namespace")
    if Path("/sys/class/net/vcan0").exists():
        lost = sigkill_mid_pass(tmp_path, "socketcan", "vcan0", [])
    else:
        pytest.importorskip("msgpack", reason="python-can's udp_multicast interface needs msgpack")
        with namespace() as ns:
            route = ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "lo")
            assert route.returncode == 0, route.stderr
            lost = sigkill_mid_pass(tmp_path, "udp_multicast", GROUP, ["ip", "netns", "exec", ns])
    for node in (1, 2, 3):
        assert f"node {node}: master heartbeat lost" in lost, lost
    final = [line for line in lost.splitlines() if "sim-plant stopped" in line]
    assert final and "master_heartbeat_lost=3" in final[0], lost
    assert "OPERATION_ENABLED" not in final[0] and final[0].count("SWITCH_ON_DISABLED") == 3, final[0]


def sigkill_mid_pass(tmp_path: Path, interface: str, channel: str, prefix: list[str]) -> str:
    """The emulator's stderr after the controller was killed during its second pass."""
    path = config_file(tmp_path, interface, channel)
    path.write_text(path.read_text().replace(f"duration = {DURATION}", "duration = 3.0")
                    .replace(f"iterations = {PASSES}", "iterations = 8"))
    cli = [sys.executable, "-m", "railc_hil.app.cli"]
    plant = ["sim-plant", "can", "--wire", f"{interface}:{channel}", "--config", str(path)]
    emulator = subprocess.Popen([*prefix, *cli, *plant], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    driver = None
    try:
        ready = wait_for_line(emulator, 30)
        assert ready.startswith("sim-plant: CiA 402 drives"), (ready, emulator.poll())
        driver = subprocess.Popen([*prefix, *cli, "run", "--config", str(path), "--json"], cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        first = wait_for_line(driver, 60)  # pass 0 done: pass 1 is running, drives enabled
        assert first.startswith("{") and json.loads(first)["status"] == "completed", (first, driver.poll())
        driver.send_signal(signal.SIGKILL)
        driver.wait(10)
        time.sleep(0.5)  # several consumer timeouts
    finally:
        if driver is not None and driver.poll() is None:
            driver.kill()
            driver.wait(5)
        if driver is not None:
            driver.stdout.close()
        emulator.send_signal(signal.SIGTERM)
        try:
            _, err = emulator.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            emulator.kill()
            _, err = emulator.communicate(timeout=5)
    assert emulator.returncode == 0, err
    return err
