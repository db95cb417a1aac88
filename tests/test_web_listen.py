"""`railc-hil web --listen`: an address it cannot listen on is one line and exit 2, at once (it
listens before waiting for the router, so no router is needed here); an IPv6 address listens on
IPv6 and serves the page."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import urllib.request

import pytest

from tests.fleet_rig import router, watcher

CLI = [sys.executable, "-m", "railc_hil.app.cli"]


@pytest.fixture
def busy_port():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        yield taken.getsockname()[1]


@pytest.mark.parametrize(("listen", "why"), [
    ("127.0.0.1:{busy}", "Address already in use"),
    ("192.0.2.1:8080", "Cannot assign requested address"),  # TEST-NET-1: never this machine's
    ("no-such-host.invalid:8080", ""),  # the resolver's words vary; the line names the address
])
def test_an_address_it_cannot_listen_on_is_one_line_and_exit_2(busy_port, listen, why) -> None:
    listen = listen.format(busy=busy_port)
    done = subprocess.run([*CLI, "web", "--listen", listen, "--connect", "tcp/127.0.0.1:1"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"error: web --listen {listen}: {why}"), done.stderr
    assert len(done.stderr.splitlines()) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "waiting" not in done.stderr  # said before any wait for the router


def test_an_ipv6_address_listens_on_ipv6_and_serves_the_page() -> None:
    from railc_hil.web.server import WebView

    with router() as endpoint, watcher(endpoint) as session:
        server = WebView(("::1", 0), session)
        serving = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
        serving.start()
        try:
            assert server.address_family == socket.AF_INET6
            with urllib.request.urlopen(f"http://[::1]:{server.server_address[1]}/", timeout=10) as page:
                assert page.status == 200 and b"<html" in page.read().lower()
        finally:
            server.shutdown()
            server.server_close()
