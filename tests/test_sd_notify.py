"""systemd notifications (railc_hil/app/sd_notify.py) to real AF_UNIX datagram sockets: a path in a
temporary folder and one in Linux's abstract namespace ('@')."""

from __future__ import annotations

import os
import socket
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from railc_hil.app.sd_notify import Notifier


def bound(address: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(2.0)
    return sock


def drain(sock: socket.socket) -> list[str]:
    """Every datagram already queued, without waiting for more."""
    out = []
    sock.setblocking(False)
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except BlockingIOError:
        return out
    finally:
        sock.settimeout(2.0)


@pytest.fixture
def path_socket() -> Iterator[tuple[str, socket.socket]]:
    folder = tempfile.mkdtemp(prefix="sdn-", dir="/tmp")  # AF_UNIX paths are limited to 107 bytes
    path = os.path.join(folder, "notify")
    sock = bound(path)
    yield path, sock
    sock.close()
    os.unlink(path)
    os.rmdir(folder)


@pytest.fixture
def abstract_socket() -> Iterator[tuple[str, socket.socket]]:
    name = f"railc-hil-test-{os.getpid()}-{time.monotonic_ns()}"
    sock = bound("\0" + name)
    yield "@" + name, sock
    sock.close()


@pytest.mark.parametrize("which", ["path_socket", "abstract_socket"])
def test_messages_reach_the_socket(request, which) -> None:
    address, sock = request.getfixturevalue(which)
    notifier = Notifier(address, None)
    notifier.ready("run 1 started")
    notifier.status("run 1: pass 0 completed")
    notifier.stopping()
    assert [sock.recv(4096).decode() for _ in range(3)] == [
        "READY=1\nSTATUS=run 1 started\n", "STATUS=run 1: pass 0 completed\n", "STOPPING=1\n"]


def test_keepalive_is_rate_limited_to_half_the_watchdog(path_socket) -> None:
    address, sock = path_socket
    notifier = Notifier(address, watchdog_usec=2_000_000)  # kick at most once a second
    assert notifier.watchdog_interval == 1.0
    for _ in range(500):
        notifier.keepalive()
    assert drain(sock) == ["WATCHDOG=1\n"]

    fast = Notifier(address, watchdog_usec=40_000)  # every 20 ms
    fast.keepalive()
    time.sleep(0.03)
    fast.keepalive()
    fast.keepalive()
    assert drain(sock) == ["WATCHDOG=1\n", "WATCHDOG=1\n"]


def test_without_notify_socket_everything_is_a_silent_no_op(monkeypatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    notifier = Notifier.from_env()
    assert notifier.path is None and notifier.watchdog_interval is None
    assert notifier.send("READY=1\n") is False
    notifier.ready("x")
    notifier.keepalive()
    notifier.stopping()


def test_from_env_reads_socket_and_watchdog(monkeypatch, abstract_socket) -> None:
    address, sock = abstract_socket
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    monkeypatch.setenv("WATCHDOG_USEC", "300000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    notifier = Notifier.from_env()
    assert notifier.watchdog_interval == pytest.approx(0.15)
    notifier.keepalive()
    assert sock.recv(4096) == b"WATCHDOG=1\n"
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid() + 1))  # the watchdog is another process's
    assert Notifier.from_env().watchdog_interval is None
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert Notifier.from_env().watchdog_interval == pytest.approx(0.15)


def test_a_vanished_socket_never_raises(tmp_path) -> None:
    """systemd gone (or a stale variable): the loop must go on."""
    assert Notifier(str(tmp_path / "nobody-here"), None).send("READY=1\n") is False
    assert Notifier(f"@railc-hil-unbound-{os.getpid()}-{time.monotonic_ns()}", None).send("READY=1\n") is False
    assert not Path(tmp_path / "nobody-here").exists()
