"""`railc-hil web` in headless Chromium (Playwright driving Debian's chromium): a real `railc-hil
web` started before its router (the page says "connecting…", then "no arms yet", then the arm
with its charts, then when a gone arm was last seen); two robots through a router, the fleet
page with both arms on it (the faulted one first), the page updating when a pass ends, the arm's
history page, and a hostile peer's strings shown as text. What is asserted is what the page
shows: its text, the charts' titles, legends and axis labels with their units (from uPlot, which
draws them), and pixels of the joints' colours on the charts' canvases. Screenshots go to the
test's tmp folder (RAILC_SCREENSHOTS=DIR keeps them)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest

from railc_hil.telemetry import publisher as tm
from railc_hil.web.listen import parse_listen
from railc_hil.web.server import WebView
from tests.browser import Browser, chromium_path
from tests.fleet_rig import free_port, robot_config, router, watcher
from tests.test_telemetry_zenoh import run_passes, wait_for

FAULT = '[emulator]\nfaults = [{kind = "drive-fault", iteration = 1, sample = 120, axis = 1}]\n'
REALTIME = '[clock]\nkind = "realtime"\nmax_consecutive_overruns = 1000000\n'
ZONE = "Europe/Berlin"  # the browser's time zone: the pages print local times, not UTC
BLUE, VERMILLION, GREEN = (0, 114, 178), (213, 94, 0), (0, 158, 115)  # Okabe-Ito, joints 1-3 (charts.js)
SHOWN_TIME = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d")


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
def web_view(session) -> Iterator[WebView]:
    """The web view on a free loopback port, asking ``session``, served until the block ends."""
    server = WebView(("127.0.0.1", 0), session)
    serving = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    serving.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()


@contextmanager
def served(session) -> Iterator[str]:
    """The web view's URL (``web_view``)."""
    with web_view(session) as server:
        yield f"http://127.0.0.1:{server.server_address[1]}"


@contextmanager
def web_command(endpoint: str) -> Iterator[str]:
    """`railc-hil web` as its own process, listening on a free loopback port and connecting to
    ``endpoint`` (which need not be up yet); its URL once it answers."""
    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", "web", "--listen", f"127.0.0.1:{port}",
                                "--connect", endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    url = f"http://127.0.0.1:{port}"

    def answers() -> bool:
        try:
            with urllib.request.urlopen(url + "/", timeout=1):
                return True
        except OSError:
            return process.poll() is not None

    try:
        assert wait_for(answers, 30) and process.poll() is None, f"railc-hil web exited: {process.communicate()[1]}"
        yield url
    finally:
        process.terminate()
        process.wait(10)


def card(key: str) -> str:
    return f"document.querySelector('.card[data-key=\"{key}\"]')"


def chart(box: str) -> dict:
    """What a chart (the uPlot in the element ``box`` selects, a JS expression) shows: its title,
    legend, each axis's label and tick labels, and the points of each series."""
    return f"""(() => {{
      const box = {box}, u = box.railcChart;
      return {{title: box.querySelector('.u-title').textContent,
               legend: [...box.querySelectorAll('.u-legend .u-series')].map(s => s.textContent.trim()),
               axes: u.axes.map(a => ({{label: a.label, side: a.side, ticks: a._values || []}})),
               points: u.data.slice(1).map(y => y.filter(v => v !== null).length),
               empty: box.querySelector('.empty').textContent}};
    }})()"""


def coloured_pixels(browser: Browser, box: str, rgb: tuple[int, int, int]) -> int:
    """Pixels of the chart canvas in ``box`` within a few levels of ``rgb``: its series drawn."""
    return browser.eval(f"""(() => {{
      const c = {box}.querySelector('canvas'), g = c.getContext('2d');
      const d = g.getImageData(0, 0, c.width, c.height).data;
      let n = 0;
      for (let k = 0; k < d.length; k += 4) {{
        const near = (i, v) => Math.abs(d[k + i] - v) < 24;
        if (near(0, {rgb[0]}) && near(1, {rgb[1]}) && near(2, {rgb[2]})) n++;
      }}
      return n;
    }})()""")


def settle(browser: Browser, key: str, passes: int, shot: Path) -> None:
    """Until the card of ``key`` has drawn ``passes`` passes and their last one's live samples and
    says stopped; then a screenshot."""
    browser.wait_for(f"window.railcDrawn.filter(d => d.key === '{key}').length === {passes}", 20)
    browser.wait_for(f"{card(key)}?.querySelector('.state').textContent === 'stopped'", 10)
    # its live charts are redrawn at most 4 times a second: until they show the last pass's samples
    browser.wait_for(f"{card(key)}.querySelector('.e .u-title').textContent === 'error e(t), pass {passes - 1}'", 5)
    browser.screenshot(shot)


def history_rows(browser: Browser, url: str, robot: str, passes: int) -> list[str]:
    """The text of each row of the history table on ``robot``'s arm page, once it has ``passes``."""
    browser.open(url + f"/arm.html?robot={robot}&arm=arm")
    browser.wait_for(f"document.querySelectorAll('#table tbody tr').length === {passes}")
    return browser.eval("[...document.querySelectorAll('#table tbody tr')].map(r => r.innerText)")


def shown_time(text: str) -> float:
    """The time (s since the epoch) a page printed as local time in ZONE."""
    found = SHOWN_TIME.search(text)
    assert found, text
    return datetime.strptime(found.group(), "%Y-%m-%d %H:%M:%S").replace(tzinfo=ZoneInfo(ZONE)).timestamp()


def test_the_page_says_connecting_then_no_arms_yet_then_draws_the_arm_and_when_it_was_last_seen(tmp_path,
                                                                                                   chromium) -> None:
    folder = shots(tmp_path)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with web_command(endpoint) as url:
        browser = Browser(chromium, timezone=ZONE)
        try:
            # the command listens, its router is not up: connecting, and neither "live" nor "0 arms"
            browser.open(url + "/")
            time.sleep(1.5)
            assert browser.eval("document.getElementById('link').textContent") == "connecting…"
            assert browser.eval("document.getElementById('placeholder').textContent") == "connecting…"
            assert browser.eval("document.getElementById('count').textContent") == ""
            assert browser.eval("document.getElementById('link').className") == "down"
            browser.screenshot(folder / "fleet-connecting.png")
            for path in ("/events", "/api/runs?robot=r1&arm=arm"):  # until the session is there: 503, then again
                with pytest.raises(urllib.error.HTTPError) as error:
                    urllib.request.urlopen(url + path, timeout=10)
                assert error.value.code == 503, path
            with router(port):
                browser.wait_for("document.getElementById('link').textContent === 'live'", 30)
                assert browser.eval("document.getElementById('placeholder').hidden") is False
                assert browser.eval("document.getElementById('placeholder').textContent").startswith("no arms yet")
                assert browser.eval("document.querySelectorAll('.card').length") == 0
                browser.screenshot(folder / "fleet-no-arms.png")

                config = robot_config(tmp_path, "r1", endpoint)
                robot = tm.start_telemetry(config)
                started = time.time()
                try:
                    assert wait_for(lambda: robot.subscribed)
                    run_passes(config, robot, 3)
                    settle(browser, "r1/arm", 3, folder / "fleet-arm.png")
                    assert browser.eval("document.getElementById('placeholder').hidden") is True
                    assert browser.eval("document.getElementById('count').textContent") == \
                        "1 arm, 0 with alerts, 0 gone"
                    passes = browser.eval(chart(f"{card('r1/arm')}.querySelector('.passes')"))
                    assert passes["title"] == "max |e| per pass"
                    assert passes["legend"] == ["q1 (rad)", "q2 (rad)", "d3 (m)"]
                    assert [(a["label"], a["side"]) for a in passes["axes"]] == \
                        [("pass", 2), ("max |e| (rad)", 3), ("max |e| (m)", 1)]
                    assert passes["axes"][0]["ticks"] and all(t.isdigit() for t in passes["axes"][0]["ticks"])
                    assert all(re.fullmatch(r"1e-?\d+", t) for a in passes["axes"][1:] for t in a["ticks"])
                    assert passes["points"] == [3, 3, 3] and passes["empty"] == ""
                    for field, quantity, units, title in (("e", "e", ("rad", "m"), "error e(t), pass 2"),
                                                          ("q", "q", ("rad", "m"), "position q(t), pass 2"),
                                                          ("u", "u", ("N·m", "N"), "torque u(t), pass 2")):
                        box = f"{card('r1/arm')}.querySelector('.{field}')"  # live charts: 4 redrawings a second
                        browser.wait_for(f"{box}.querySelector('.u-title').textContent === {json.dumps(title)}", 5)
                        live = browser.eval(chart(box))  # the pass ended: not "(live)"
                        assert [a["label"] for a in live["axes"]] == ["t (s)", *(f"{quantity} ({u})" for u in units)]
                        assert live["legend"] == [f"q1 ({units[0]})", f"q2 ({units[0]})", f"d3 ({units[1]})"]
                        assert min(live["points"]) > 5, live
                        for axis in live["axes"]:  # one format per axis: all fixed-point or all exponent form
                            forms = {"e" in t for t in axis["ticks"]}
                            assert axis["ticks"] and len(forms) == 1, axis
                        for rgb in (BLUE, VERMILLION, GREEN):
                            assert coloured_pixels(browser, box, rgb) > 20
                    # the arm's page: the run picker's time is the store's, local and to the second
                    with urllib.request.urlopen(url + "/api/runs?robot=r1&arm=arm", timeout=10) as reply:
                        (run,) = json.load(reply)
                    browser.open(url + "/arm.html?robot=r1&arm=arm")
                    browser.wait_for("document.querySelectorAll('#table tbody tr').length === 3")
                    created = datetime.fromisoformat(run["created_at"]).astimezone(ZoneInfo(ZONE))
                    assert browser.eval("document.getElementById('runs').options[0].textContent") == \
                        f"1 ({created:%Y-%m-%d %H:%M:%S}, railc, 3 passes, {run['status']})"
                    header = browser.eval("[...document.querySelectorAll('#table thead th')]"
                                          ".map(th => th.textContent)")
                    assert header[2:5] == ["max |e| q1 (rad)", "max |e| q2 (rad)", "max |e| d3 (m)"]
                    assert header[8:11] == ["peak |u| q1 (N·m)", "peak |u| q2 (N·m)", "peak |u| d3 (N)"]
                    assert browser.eval(chart("document.getElementById('u')"))["axes"][1]["label"] == "u (N·m)"
                    browser.screenshot(folder / "arm-r1.png")
                finally:
                    robot.close()
                ended = time.time()
                # its telemetry gone: the card says so, and when the arm was last seen, in local time
                browser.open(url + "/")
                browser.wait_for(f"{card('r1/arm')}?.querySelector('.state').textContent === 'GONE (stopped)'", 20)
                seen = browser.eval(f"{card('r1/arm')}.querySelector('.seen').textContent")
                assert seen.startswith("last seen ") and started - 1 <= shown_time(seen) <= ended + 1, seen
                assert "(live)" not in browser.eval(f"{card('r1/arm')}.innerText")
                assert browser.eval("document.getElementById('count').textContent") == "1 arm, 0 with alerts, 1 gone"
                browser.screenshot(folder / "fleet-gone.png")

                browser.open(url + "/arm.html?robot=r1&arm=arm")
                browser.wait_for("document.getElementById('seen').textContent !== ''")
                assert shown_time(browser.eval("document.getElementById('seen').textContent")) == shown_time(seen)
                # nothing answers for its store now (no history server, no storage): the passes seen live
                browser.wait_for("document.querySelectorAll('#table tbody tr').length === 3")
                assert browser.eval("document.getElementById('runinfo').textContent") == "no stored run answers for" \
                    " this arm (its robot, a history server or a storage would); 3 passes seen live"
                browser.screenshot(folder / "arm-gone.png")
            assert browser.errors == []
        finally:
            browser.close()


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
            # the running pass of a live arm, and only that, is "(live)" (read with the state, in one go)
            browser.wait_for(f"{card('r1/arm')}.querySelector('.state').textContent === 'running' && "
                             f"{card('r1/arm')}.querySelector('.e .u-title').textContent.endsWith('(live)')", 10)
            assert not browser.eval(f"{card('r2/arm')}.innerText").count("(live)")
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
                f"[{card('r1/arm')}.querySelector('.passes canvas').toDataURL(),"
                f" {card('r1/arm')}.querySelector('.where').textContent, "
                "Math.max(...window.railcDrawn.filter(d => d.key === 'r1/arm').map(d => d.iteration))]")
            assert newest < 3, "r1's last pass was drawn before the page was read"
            browser.wait_for(f"window.railcDrawn.some(d => d.key === 'r1/arm' && d.iteration === {newest + 1})", 10)
            assert browser.eval(f"{card('r1/arm')}.querySelector('.passes canvas').toDataURL()") != before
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
            assert browser.errors == []
        finally:
            browser.close()
            for t in robots:
                t.close()


def test_the_server_refuses_what_it_does_not_serve(tmp_path) -> None:
    with router() as endpoint, watcher(endpoint) as session, served(session) as url:
        for name, kind, text in (("charts.js", "text/javascript", b"function railcChart"),
                                 ("uPlot.iife.min.js", "text/javascript", b"var uPlot="),
                                 ("uPlot.min.css", "text/css", b".uplot")):
            with urllib.request.urlopen(url + "/static/" + name) as reply:
                assert reply.headers["Content-Type"].startswith(kind)
                assert "default-src 'self'" in reply.headers["Content-Security-Policy"]
                assert text in reply.read()
        for path, code in (("/static/../server.py", 404), ("/api/runs?robot=*&arm=arm", 400),
                           ("/api/run?robot=r1&arm=arm&run=x", 400)):
            with pytest.raises(urllib.error.HTTPError) as error:
                urllib.request.urlopen(url + path)
            assert error.value.code == code, path
    with pytest.raises(Exception, match="is not HOST:PORT"):
        parse_listen("8080")


def test_a_four_joint_arm_is_drawn_and_tabled_by_its_joints_names(tmp_path, chromium) -> None:
    """A SCARA's card and history page: a series per joint, named and in its unit as its run's
    descriptor has them, and a max, RMS, peak command and saturated-samples column per joint in
    the history table."""
    folder = shots(tmp_path)
    joints = ["shoulder", "elbow", "quill", "wrist"]
    units, commands = ["rad", "rad", "m", "rad"], ["N·m", "N·m", "N", "N·m"]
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
            named = [f"{j} ({u})" for j, u in zip(joints, units)]
            assert header == ["pass", "status", *(f"max |e| {j}" for j in named), *(f"rms e {j}" for j in named),
                              *(f"peak |u| {j} ({u})" for j, u in zip(joints, commands)),
                              *(f"saturated {j}" for j in joints), "reason"]
            assert cells[:2] == ["1", "completed"] and all(float(c) > 0 for c in cells[2:2 + 3 * len(joints)])
            assert cells[2 + 3 * len(joints):2 + 4 * len(joints)] == ["0"] * len(joints)
            legend = browser.eval(chart("document.getElementById('passes')"))["legend"]
            assert legend == named
            browser.screenshot(folder / "arm-scara.png")
            assert browser.errors == []
        finally:
            browser.close()
            robot.close()


def test_a_log_chart_over_many_decades_labels_the_decades_that_fit(tmp_path, chromium) -> None:
    """Errors from 1e-7 to 1 (a converged arm, then a disturbance) on a card-sized chart: uPlot
    leaves out decades it has no room for (as null ticks), which must not break the drawing. Drawn
    by the served page's own charts.js, under its Content-Security-Policy."""
    with router() as endpoint, watcher(endpoint) as session, served(session) as url:
        browser = Browser(chromium)
        try:
            browser.open(url + "/")
            browser.wait_for("document.getElementById('link').textContent === 'live'")
            browser.eval("""(() => {
              const box = document.createElement('div');
              box.className = 'chart';
              box.style.width = '300px';
              document.body.append(box);
              const passes = [0, 1, 2, 3, 4, 5, 6, 7].map(k => ({iteration: k, max: [10 ** -k, 1e-3, 0.5 * 10 ** -k]}));
              drawPasses(box, passes, null, 'max |e| per pass', 150);
            })()""")
            axes = browser.wait_for("document.querySelector('body > .chart').railcChart.axes[1]._values"
                                    " && document.querySelector('body > .chart').railcChart.axes.map(a => a._values)")
            time.sleep(0.3)
            assert browser.errors == []
            decades = [t for t in axes[1] if t]
            assert 3 <= len(decades) < len(axes[1]) and all(re.fullmatch(r"1e-?\d+", t) for t in decades), axes
        finally:
            browser.close()


def test_a_page_opened_after_the_robots_stopped_shows_their_last_state_from_the_router(tmp_path, chromium) -> None:
    """`railc-hil router`'s storages keep the robots' last state: a page opened once both have
    stopped shows each with its passes, the aborted one first, and when each was last seen."""
    from tests.test_router import router_process, run_and_stop

    with router_process() as (endpoint, _, _):
        before = time.time()
        run_and_stop(tmp_path, endpoint)
        after = time.time()
        with watcher(endpoint) as session, served(session) as url:
            browser = Browser(chromium, timezone=ZONE)
            try:
                browser.open(url + "/")
                browser.wait_for("document.querySelectorAll('.card').length === 2 && "
                                 f"{card('r1/arm')}.querySelector('.passes').railcChart.data[0].length === 3", 20)
                assert browser.eval("[...document.querySelectorAll('.card')].map(c => c.dataset.key)") == \
                    ["r2/arm", "r1/arm"]
                for key, state in (("r1/arm", "stopped"), ("r2/arm", "aborted")):
                    assert browser.eval(f"{card(key)}.querySelector('.state').textContent") == state
                    seen = browser.eval(f"{card(key)}.querySelector('.seen').textContent")
                    assert seen.startswith("last seen ") and before - 1 <= shown_time(seen) <= after + 1, seen
                    live = browser.eval(chart(f"{card(key)}.querySelector('.e')"))  # none came: no scale made up
                    assert live["empty"] == "no live samples" and live["points"] == [0, 0, 0], live
                    assert all(t == "" for axis in live["axes"] for t in axis["ticks"]), live
                browser.screenshot(shots(tmp_path) / "fleet-late.png")
                assert browser.errors == []
            finally:
                browser.close()



def test_the_page_says_what_the_watcher_dropped_and_when_a_robots_clock_is_off(tmp_path, chromium) -> None:
    """A flood the web view could not keep up with is said on the page (the count its inbox
    dropped), and a status stamped an hour ahead is a warning on the arm's card, gone with the
    next status on time. The hub is held (its lock) while the forger floods, so its inbox
    overflows however fast this machine is."""
    from tests.test_watcher_zenoh import forger, summary

    with forger() as robot:
        session = tm.open_subscriber(robot.endpoint, None)
        try:
            with web_view(session) as server:
                browser = Browser(chromium)
                try:
                    browser.open(f"http://127.0.0.1:{server.server_address[1]}/")
                    browser.wait_for("document.getElementById('placeholder').textContent.startsWith('no arms')", 20)
                    assert browser.eval("document.getElementById('losses').hidden") is True
                    assert wait_for(lambda: robot.watched() and robot.watched("iteration"), 20)
                    robot.status("running", 0, time.time() + 3600)  # the robot's clock an hour ahead
                    skew = f"{card('clock/arm')}?.querySelector('.skew').textContent"
                    browser.wait_for(f"/^WARNING clock 3[56]\\d\\d s ahead$/.test({skew})", 20)
                    hub = server.hub
                    with hub.lock:  # the hub applies nothing meanwhile: the inbox fills and drops its oldest
                        for i in range(6000):
                            robot.put("iteration", tm.iteration_payload(1, summary(i), "store"))
                        assert wait_for(lambda: hub.feed.inbox.dropped > 0, 20), "the inbox never overflowed"
                    robot.status("running", 1, time.time())  # on time again
                    browser.wait_for("/^this watcher fell behind: \\d+ messages dropped$/"
                                     ".test(document.getElementById('losses').textContent)", 20)
                    browser.wait_for(f"{skew} === ''", 20)
                    shown = browser.eval("document.getElementById('losses').textContent")
                    assert int(shown.split(": ")[1].split()[0]) == hub.feed.state.dropped > 0, shown
                    browser.screenshot(shots(tmp_path) / "fleet-losses.png")
                    assert browser.errors == []
                finally:
                    browser.close()
        finally:
            session.close()
