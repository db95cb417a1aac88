"""The watchers over real Zenoh on loopback (issue 25, items 5 and 6): every message a robot
puts carries its session and sequence number; a forger's clock steps of an hour either way never
freeze an arm's state or hide a later "aborted"; a flood is dropped oldest first and counted; the
web view lets go of a page that stops reading instead of waiting for it. The forger is a plain
Zenoh peer on tcp/127.0.0.1 (multicast scouting off) putting to a robot's keys; the watchers are
client sessions to it. Conditions are waited for with deadlines, never slept for."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import zenoh

from railc_hil.data.metrics import IterationSummary
from railc_hil.telemetry import publisher as tm
from railc_hil.telemetry.inbox import Inbox
from railc_hil.telemetry.monitor import Feed
from railc_hil.web import server as web_server
from tests.test_telemetry_zenoh import PREFIX, experiment, free_port, run_passes, wait_for, zenoh_file

FORGED = "railc/@v1/clock/arm"
WAIT = 20.0  # s at most for anything to arrive: generous for a loaded 2-core machine, never slept for


def forger_config(port: int) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "scouting": {"multicast": {"enabled": False}},
        "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "connect": {"endpoints": []}}))


@dataclass
class Forger:
    """A peer that puts to FORGED's keys what a robot would, with its own session and seq."""

    session: zenoh.Session
    endpoint: str
    name: str = "forged-session"
    seq: int = 0
    publishers: dict = field(default_factory=dict)

    def publisher(self, leaf: str) -> zenoh.Publisher:
        """BLOCK, as a robot's: nothing is lost before it reaches the watcher, however loaded the machine."""
        if leaf not in self.publishers:
            self.publishers[leaf] = self.session.declare_publisher(
                f"{FORGED}/{leaf}", congestion_control=zenoh.CongestionControl.BLOCK)
        return self.publishers[leaf]

    def put(self, leaf: str, payload: bytes) -> None:
        self.publisher(leaf).put(payload, attachment=tm.order_attachment(self.name, self.seq))
        self.seq += 1

    def status(self, state: str, iteration: int, stamp: float, reason: str | None = None) -> None:
        self.put("status", tm.status_payload(state, 1, iteration, reason, 0, stamp, "store"))

    def watched(self, leaf: str = "status") -> bool:
        return self.publisher(leaf).matching_status.matching


@contextmanager
def forger() -> Iterator[Forger]:
    port = free_port()
    session = zenoh.open(forger_config(port))
    try:
        yield Forger(session, f"tcp/127.0.0.1:{port}")
    finally:
        session.close()


@contextmanager
def feed_of(endpoint: str, **options: object) -> Iterator[Feed]:
    session = tm.open_subscriber(endpoint, None)
    feed = Feed(session, timeout=1.0, **options)
    try:
        yield feed
    finally:
        feed.close()
        session.close()


def pump(feed: Feed, condition: Callable[[], bool], lines: list[str] | None = None, timeout: float = WAIT) -> bool:
    """Apply the feed's events until ``condition`` holds (False if ``timeout`` s pass first)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        _, new = feed.next(0.05)
        if lines is not None:
            lines += new
    return True


def summary(i: int) -> IterationSummary:
    return IterationSummary(i, "railc", "completed", [0.1, 0.01, 0.02], [0.05, 0.005, 0.01], [10.0, 5.0, 3.0],
                            [0, 0, 0], [30.0] * 3, [30.0] * 3)


def test_every_message_of_a_robot_carries_its_session_and_increasing_seq(tmp_path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    config = experiment(tmp_path, zenoh_file(tmp_path / "z.json5", listen=[endpoint]), sample_rate=100.0)
    telemetry = tm.start_telemetry(config)
    assert isinstance(telemetry, tm.Telemetry)
    got: list[tuple[str, tuple[str, int] | None]] = []
    subscriber = tm.open_subscriber(endpoint, None)
    try:
        subscriber.declare_subscriber(f"{PREFIX}/**", lambda s: got.append((str(s.key_expr).removeprefix(
            PREFIX + "/"), tm.decode_order(s.attachment.to_bytes()) if s.attachment is not None else None)))
        assert wait_for(lambda: telemetry.subscribed.matching, WAIT)
        run_passes(config, telemetry, 2)
        assert wait_for(lambda: sum(k == "iteration" for k, _ in got) == 2, WAIT)
        reply = next(iter(subscriber.get(f"{PREFIX}/status", timeout=WAIT)))
        replied = tm.decode_order(reply.ok.attachment.to_bytes())
    finally:
        subscriber.close()
        telemetry.close()
    # the leaves: status, iteration, samples, profile; run/<r>, run/<r>/iteration/<i>, run/<r>/profile/<i>
    leaves = {k if not k.startswith("run/") else "/".join(["run", *k.split("/")[2:3]]) for k, _ in got}
    assert {"status", "iteration", "samples", "profile", "run", "run/iteration", "run/profile"} <= leaves, leaves
    ordered = [(k, o) for k, o in got if "profile" not in k]  # a profile's attachment is its metadata
    assert all(o is not None and o[0] == telemetry.session_id for _, o in ordered), ordered
    for kind in ("status", "iteration", "samples"):
        seqs = [o[1] for k, o in ordered if k == kind]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) and seqs, kind  # in order, none twice
    statuses = [o for k, o in ordered if k == "status"]
    assert replied == statuses[-1]  # the status queryable answers with the last status's own seq


def test_clock_steps_of_an_hour_never_freeze_the_state_or_hide_a_later_aborted() -> None:
    with forger() as robot, feed_of(robot.endpoint, samples=False) as feed:
        assert wait_for(lambda: robot.watched(), WAIT)
        now = time.time()
        lines: list[str] = []
        view = lambda: feed.state.views.get(("clock", "arm"))  # noqa: E731
        robot.status("running", 0, now)
        robot.status("running", 1, now - 3600)  # the robot's clock steps back an hour
        robot.status("running", 2, now - 3599)
        assert pump(feed, lambda: view() is not None and view().status["iteration"] == 2, lines), lines
        assert view().clock_skew is not None and abs(view().clock_skew + 3600) < 60
        assert "warning: clock/arm: clock 3600 s behind" in "\n".join(lines)
        robot.status("running", 3, now + 3600)  # and one status dated an hour ahead
        robot.status("aborted", 3, time.time(), reason="drive fault (q2: DRIVE)")  # then the real one
        assert pump(feed, lambda: view().status["state"] == "aborted", lines), lines
        assert "clock/arm: aborted run 1 pass 3: drive fault (q2: DRIVE)" in lines
        assert view().clock_skew is None


def test_a_restarted_robot_is_followed_and_its_old_sessions_stragglers_dropped() -> None:
    with forger() as robot, feed_of(robot.endpoint, samples=False) as feed:
        assert wait_for(lambda: robot.watched(), WAIT)
        view = lambda: feed.state.views.get(("clock", "arm"))  # noqa: E731
        robot.status("running", 7, time.time())
        assert pump(feed, lambda: view() is not None and view().status["iteration"] == 7)
        old, robot.name, robot.seq = (robot.name, robot.seq), "restarted", 0  # the daemon restarted
        robot.status("idle", 0, time.time() - 7200)  # with its clock two hours back, before NTP
        assert pump(feed, lambda: view().status["state"] == "idle")
        robot.name, robot.seq = old  # a straggler of the first session
        robot.status("stopped", 8, time.time())
        robot.name, robot.seq = "restarted", 1
        robot.status("running", 0, time.time() - 7199)
        assert pump(feed, lambda: view().status["state"] == "running")
        assert view().order.retired[-1] == "forged-session"


def test_a_flood_is_dropped_oldest_first_and_counted() -> None:
    sent = 3000
    with forger() as robot, feed_of(robot.endpoint, samples=False, inbox=Inbox(items=200)) as feed:
        assert wait_for(lambda: robot.watched("iteration"), WAIT)
        robot.status("running", 0, time.time())
        for i in range(sent):  # nobody applies meanwhile: the inbox fills and drops its oldest
            robot.put("iteration", tm.iteration_payload(1, summary(i), "store"))
        robot.status("running", sent, time.time())
        assert wait_for(lambda: feed.inbox.dropped + len(feed.inbox) == sent + 2, WAIT), feed.inbox.dropped
        assert len(feed.inbox) == 200
        while (event := feed.take(0)) is not None:
            feed.apply(event)
        view = feed.state.views[("clock", "arm")]
        assert feed.state.dropped == feed.inbox.dropped > 0
        assert sent - 1 in view.summaries and view.status["iteration"] == sent  # the newest kept


def test_the_web_view_lets_go_of_a_page_that_stops_reading(monkeypatch) -> None:
    monkeypatch.setattr(web_server, "SEND_TIMEOUT", 2.0)
    with forger() as robot:
        session = tm.open_subscriber(robot.endpoint, None)
        server = web_server.WebView(("127.0.0.1", 0), session)
        serving = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
        serving.start()
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        try:
            stuck.connect(server.server_address[:2])
            stuck.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")  # and never reads
            hub = server.hub
            assert wait_for(lambda: len(hub.pages) == 1, WAIT)
            assert wait_for(lambda: robot.watched("iteration"), WAIT)
            robot.status("running", 0, time.time())
            i = 0
            deadline = time.monotonic() + 60
            while hub.pages and time.monotonic() < deadline:  # until the page is let go
                robot.put("iteration", tm.iteration_payload(1, summary(i), "store"))
                i += 1
                if i % 200 == 0:
                    time.sleep(0.01)
            assert not hub.pages, f"{i} passes sent, the page still held"
            robot.put("iteration", tm.iteration_payload(1, summary(i), "store"))  # and the hub goes on
            view = lambda: hub.feed.state.views.get(("clock", "arm"))  # noqa: E731
            assert wait_for(lambda: view() is not None and i in view().summaries, WAIT)
        finally:
            stuck.close()
            server.shutdown()
            server.server_close()
            session.close()
