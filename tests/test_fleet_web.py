"""`railc-hil web` in headless Chromium: two robots through a router, the fleet page with both
arms on it (the faulted one first), the page updating when a pass ends, the arm's history
page, and a hostile peer's strings shown as text. Screenshots go to the test's tmp folder
(RAILC_SCREENSHOTS=DIR keeps them)."""

from __future__ import annotations

import json
import os
import threading
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from railc_hil.telemetry import publisher as tm
from railc_hil.web.listen import parse_listen
from railc_hil.web.server import WebView
from tests.browser import Browser, chromium_path
from tests.fleet_rig import robot_config, router, watcher
from tests.test_telemetry_zenoh import run_passes, wait_for

FAULT = '[emulator]\nfaults = [{kind = "drive-fault", iteration = 1, sample = 120, axis = 1}]\n'
REALTIME = '[clock]\nkind = "realtime"\nmax_consecutive_overruns = 1000000\n'


@pytest.fixture(scope="module")
def chromium() -> str:
    binary, why = chromium_path()
    if binary is None:
        pytest.skip(why)
    return binary


def shots(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("RAILC_SCREENSHOTS", tmp_path))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@contextmanager
def served(session) -> Iterator[str]:
    """The web view on a free loopback port, asking ``session``; its URL, served until the block ends."""
    server = WebView(("127.0.0.1", 0), session)
    serving = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    serving.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def card(key: str) -> str:
    return f"document.querySelector('.card[data-key=\"{key}\"]')"


def settle(browser: Browser, key: str, passes: int, shot: Path) -> None:
    """Until the card of ``key`` has drawn ``passes`` passes and says stopped; then a screenshot."""
    browser.wait_for(f"window.railcDrawn.filter(d => d.key === '{key}').length === {passes}", 20)
    browser.wait_for(f"{card(key)}.querySelector('.state').textContent === 'stopped'", 10)
    browser.screenshot(shot)


def history_rows(browser: Browser, url: str, robot: str, passes: int) -> list[str]:
    """The text of each row of the history table on ``robot``'s arm page, once it has ``passes``."""
    browser.open(url + f"/arm.html?robot={robot}&arm=arm")
    browser.wait_for(f"document.querySelectorAll('#table tbody tr').length === {passes}")
    return browser.eval("[...document.querySelectorAll('#table tbody tr')].map(r => r.innerText)")


def test_the_fleet_page_lists_every_arm_live_and_updates_when_a_pass_ends(tmp_path, chromium) -> None:
    folder = shots(tmp_path)
    with router() as endpoint, watcher(endpoint) as session, served(session) as url:
        configs = [robot_config(tmp_path, "r1", endpoint, extra=REALTIME, duration=1.5),
                   robot_config(tmp_path, "r2", endpoint, mode="client", extra=FAULT)]
        robots = [tm.start_telemetry(c) for c in configs]
        browser = Browser(chromium)
        try:
            browser.open(url + "/")
            browser.wait_for("document.getElementById('link').textContent === 'live'")
            assert wait_for(lambda: all(t.subscribed for t in robots))
            r2 = threading.Thread(target=run_passes, args=(configs[1], robots[1], 2))
            r2.start()
            r2.join(60)
            r1 = threading.Thread(target=run_passes, args=(configs[0], robots[0], 4))
            r1.start()
            # r1 in its second real-time pass: its e(t) so far is on the page from the live samples
            browser.wait_for("window.railcDrawn.some(d => d.key === 'r1/arm' && d.iteration === 0)", 30)
            browser.wait_for(f"{card('r1/arm')}.querySelector('.state').textContent === 'running'", 10)
            time.sleep(0.6)
            browser.screenshot(folder / "fleet.png")
            order = browser.eval("[...document.querySelectorAll('.card')].map(c => c.dataset.key)")
            assert order == ["r2/arm", "r1/arm"]  # the error alert first
            r2_text = browser.eval(f"{card('r2/arm')}.innerText")
            assert "aborted" in r2_text and "fault, run 1 pass 1: drive fault (q2: DRIVE)" in r2_text
            # r1's real-time passes may overrun on a loaded machine: a warning, and nothing else
            r1_alerts = browser.eval(f"[...{card('r1/arm')}.querySelectorAll('.alerts li')].map(li => li.textContent)")
            assert all(a.startswith("WARNING r1/arm overrun, run 1 pass ") for a in r1_alerts), r1_alerts
            with_alerts = 1 + bool(r1_alerts)
            assert browser.eval("document.getElementById('count').textContent") == \
                f"2 arms, {with_alerts} with alerts, 0 gone"
            assert browser.eval(f"{card('r2/arm')}.classList.contains('alerting')")

            # a pass ends: the card's pass number, its chart and the log of drawn passes change (read
            # in one go: on a loaded machine the next pass may have ended during the screenshot)
            before, where, newest = browser.eval(
                f"[{card('r1/arm')}.querySelector('.passes').toDataURL(), {card('r1/arm')}.querySelector('.where')"
                ".textContent, Math.max(...window.railcDrawn.filter(d => d.key === 'r1/arm').map(d => d.iteration))]")
            assert newest < 3, "r1's last pass was drawn before the page was read"
            browser.wait_for(f"window.railcDrawn.some(d => d.key === 'r1/arm' && d.iteration === {newest + 1})", 10)
            assert browser.eval(f"{card('r1/arm')}.querySelector('.passes').toDataURL()") != before
            browser.wait_for(f"{card('r1/arm')}.querySelector('.where').textContent !== {json.dumps(where)}", 5)
            r1.join(60)
            settle(browser, "r1/arm", 4, folder / "fleet-after.png")

            # the arm's page: its history from the store, one row per pass
            rows = history_rows(browser, url, "r2", 2)
            assert rows[0].split("\t")[:2] == ["0", "completed"] and rows[1].split("\t")[:2] == ["1", "aborted"]
            assert "drive fault" in rows[1]
            browser.wait_for("document.getElementById('runs').options.length === 1")
            browser.screenshot(folder / "arm-r2.png")

            # a hostile peer: its strings are text on the page, never markup
            with watcher(endpoint) as impostor:
                publisher = impostor.declare_publisher("railc/@v1/evil/arm/status")
                assert wait_for(lambda: publisher.matching_status.matching)
                publisher.put(json.dumps({"state": "<img src=x onerror=alert(1)>", "run_id": 1, "iteration": 0,
                                          "reason": None, "dropped": 0, "time": 1.0}).encode())
                browser.open(url + "/")
                browser.wait_for(f"{card('evil/arm')} !== null")
                assert browser.eval(f"{card('evil/arm')}.querySelector('.state').textContent") == \
                    "<img src=x onerror=alert(1)>"
                assert browser.eval("document.querySelectorAll('img').length") == 0
        finally:
            browser.close()
            for t in robots:
                t.close()


def test_the_server_refuses_what_it_does_not_serve(tmp_path) -> None:
    with router() as endpoint, watcher(endpoint) as session, served(session) as url:
        with urllib.request.urlopen(url + "/static/chart.js") as reply:
            assert reply.headers["Content-Type"].startswith("text/javascript")
            assert "default-src 'self'" in reply.headers["Content-Security-Policy"]
            assert b"function railcChart" in reply.read()
        for path, code in (("/static/../server.py", 404), ("/api/runs?robot=*&arm=arm", 400),
                           ("/api/run?robot=r1&arm=arm&run=x", 400)):
            with pytest.raises(urllib.error.HTTPError) as error:
                urllib.request.urlopen(url + path)
            assert error.value.code == code, path
    with pytest.raises(Exception, match="is not HOST:PORT"):
        parse_listen("8080")


def test_a_four_joint_arm_is_drawn_and_tabled_by_its_joints_names(tmp_path, chromium) -> None:
    """A SCARA's card and history page: a series per joint, named and in its unit as its run's
    descriptor has them, and a max and an RMS column per joint in the history table."""
    folder = shots(tmp_path)
    joints = ["shoulder", "elbow", "quill", "wrist"]
    with router() as endpoint, watcher(endpoint) as session, served(session) as url:
        config = robot_config(tmp_path, "s1", endpoint, config="scara-4joint.toml")
        robot = tm.start_telemetry(config)
        browser = Browser(chromium)
        try:
            browser.open(url + "/")
            browser.wait_for("document.getElementById('link').textContent === 'live'")
            assert wait_for(lambda: robot.subscribed)
            run_passes(config, robot, 2)
            settle(browser, "s1/arm", 2, folder / "fleet-scara.png")
            cells = history_rows(browser, url, "s1", 2)[1].split("\t")
            header = browser.eval("[...document.querySelectorAll('#table thead th')].map(th => th.textContent)")
            assert header == ["pass", "status", *(f"max |e| {j}" for j in joints), *(f"rms e {j}" for j in joints),
                              "reason"]
            assert cells[:2] == ["1", "completed"] and all(float(c) > 0 for c in cells[2:2 + 2 * len(joints)])
            browser.screenshot(folder / "arm-scara.png")
        finally:
            browser.close()
            robot.close()
