"""The watchers' state stays bounded whatever peers send, and an arm's newest status is found by
the robot's session and sequence number, never by its clock (issue 25, items 5 and 6). Unit level:
the inbox, MonitorState and the web hub's batches, fed events as the Feed makes them; the paths
through Zenoh are tests/test_watcher_zenoh.py."""

from __future__ import annotations

import io
import json
import threading

from hypothesis import given, settings
from hypothesis import strategies as st

from railc_hil.telemetry import monitor as mon
from railc_hil.telemetry.fleet_monitor import fleet_lines, render_fleet
from railc_hil.telemetry.inbox import Inbox
from railc_hil.telemetry.monitor import MonitorState, render
from railc_hil.telemetry.ordering import RETIRED_SESSIONS, SKEW_WARNING, Event, Origin

NOW = 1_800_000_000.0  # this machine's clock in these tests (Unix s)


def status(state: str, i: int, t: float, run: int = 1, reason: str | None = None) -> dict:
    return {"state": state, "run_id": run, "iteration": i, "reason": reason, "dropped": 0, "time": t}


def live(kind: str, data: object, session: str | None, seq: int | None, robot: str = "r1") -> Event:
    return Event(kind, robot, "arm", data, Origin(True, session, seq, NOW))


def replied(kind: str, data: object, session: str | None = None, seq: int | None = None) -> Event:
    return Event(kind, "r1", "arm", data, Origin(False, session, seq))


def passed(i: int, run: int = 1) -> dict:
    return {"run_id": run, "summary": {"iteration": i, "status": "completed", "max_abs_error": [0.1 / (i + 1)] * 3,
                                       "rms_error": [0.01] * 3, "law": "railc", "kp": [30.0] * 3}}


# -- the inbox --------------------------------------------------------------------------------


def test_the_inbox_drops_its_oldest_and_counts_them() -> None:
    inbox: Inbox[int] = Inbox(items=3, size=100)
    for i in range(5):
        inbox.put(i, 10)
    assert inbox.dropped == 2 and [inbox.get(0) for _ in range(3)] == [2, 3, 4] and inbox.get(0) is None
    inbox.put(7, 60)
    inbox.put(8, 60)  # 120 bytes: the older goes
    assert inbox.dropped == 3 and inbox.get(0) == 8
    inbox.put(9, 1000)  # heavier than the whole inbox: dropped itself
    assert inbox.dropped == 4 and len(inbox) == 0


def test_the_inbox_loses_nothing_uncounted_between_threads() -> None:
    inbox: Inbox[int] = Inbox(items=50)
    producers = [threading.Thread(target=lambda: [inbox.put(i) for i in range(5000)]) for _ in range(4)]
    got = 0
    for p in producers:
        p.start()
    while any(p.is_alive() for p in producers) or len(inbox):
        got += inbox.get(0.01) is not None
    assert got + inbox.dropped == 4 * 5000 and inbox.dropped > 0


def test_an_empty_inbox_waits_only_as_long_as_asked() -> None:
    inbox: Inbox[int] = Inbox()
    threading.Timer(0.05, inbox.put, (1,)).start()
    assert inbox.get(30) == 1  # woken by the put, not by the timeout
    assert inbox.get(0.01) is None


# -- bounds -----------------------------------------------------------------------------------

arm_names = st.sampled_from([f"r{i}" for i in range(12)])
floods = st.lists(st.tuples(arm_names, st.sampled_from(["status", "iteration", "alert", "alive"]),
                            st.integers(0, 400), st.integers(1, 6), st.booleans()), max_size=300)


@settings(max_examples=60, deadline=None)
@given(events=floods)
def test_whatever_comes_the_state_keeps_within_its_bounds(events) -> None:
    state = MonitorState(max_arms=5)
    for n, (robot, kind, i, run, flag) in enumerate(events):
        data: object = {
            "status": status("running", i, NOW + (3600 if flag else 0), run),
            "iteration": passed(i, run),
            "alert": {"kind": "fault", "message": f"m{i}", "severity": "error" if flag else "warning", "run": run,
                      "pass": i},
            "alive": flag,
        }[kind]
        state.apply(live(kind, data, f"s{run}", n, robot))
        assert len(state.views) <= 5
    for view in state.views.values():
        assert len(view.summaries) <= mon.PASS_WINDOW and len(view.alerts) <= mon.ALERT_LINES
        assert len(view.alerted) <= mon.ALERT_KEYS and len(view.order.retired) <= RETIRED_SESSIONS
    assert len(state._heard) == len(state.views)
    render(state), render_fleet(state)


def test_an_arm_keeps_its_newest_passes_and_counts_every_alert() -> None:
    state = MonitorState()
    for i in range(3 * mon.PASS_WINDOW):
        state.apply(live("iteration", passed(i), "s", i))
    for n in range(mon.ALERT_KEYS * 2):
        state.apply(live("alert", {"kind": "saturation", "message": f"q{n}", "severity": "warning", "run": 1,
                                   "pass": n}, "s", 10_000 + n))
    view = state.view("r1", "arm")
    assert sorted(view.summaries) == list(range(2 * mon.PASS_WINDOW, 3 * mon.PASS_WINDOW))
    assert set(view.summaries[0 + 2 * mon.PASS_WINDOW]) == set(mon.SUMMARY_FIELDS)  # only what the views show
    state.apply(live("iteration", passed(5), "s", 20_000))  # older than the window: not let back in
    assert 5 not in view.summaries
    assert view.alert_count == 2 * mon.ALERT_KEYS and len(view.alerts) == mon.ALERT_LINES
    assert view.alerts[-1].endswith(f"q{2 * mon.ALERT_KEYS - 1}")
    line = next(x for x in fleet_lines(state) if x.startswith("r1/arm"))
    assert line.endswith(f"{2 * mon.ALERT_KEYS}  saturation, run 1 pass {2 * mon.ALERT_KEYS - 1}: q511")


def test_gone_arms_are_forgotten_first_then_the_least_recently_heard_of() -> None:
    state = MonitorState(max_arms=3)
    for robot in ("a", "b", "c"):
        state.apply(live("alive", True, None, None, robot))
    state.apply(live("alive", False, None, None, "b"))  # b gone
    state.apply(live("status", status("running", 0, NOW), "s", 0, "a"))  # a heard of again
    state.apply(live("alive", True, None, None, "d"))
    assert sorted(r for r, _ in state.views) == ["a", "c", "d"] and state.forgotten == 1
    state.apply(live("alive", True, None, None, "e"))  # none gone: the least recently heard of (c)
    assert sorted(r for r, _ in state.views) == ["a", "d", "e"] and state.forgotten == 2
    title = render_fleet(state, io.StringIO()).split("\n")[0]
    assert title.endswith("0 messages dropped, 2 arms forgotten   (Ctrl-C quits)")


# -- ordering ---------------------------------------------------------------------------------

stamps = st.sampled_from([NOW, NOW - 3600, NOW + 3600, NOW + 1, 0.0, 1e12])


@settings(max_examples=200, deadline=None)
@given(data=st.data(), n=st.integers(1, 12))
def test_one_sessions_statuses_in_any_order_and_stamp_end_at_the_last(data, n) -> None:
    """Live statuses delivered out of order and twice, history copies anywhere, stamps anything
    (clock steps of an hour either way): the arm shows the status with the highest seq."""
    stamped = [status("running" if k < n - 1 else "aborted", k, data.draw(stamps)) for k in range(n)]
    order = data.draw(st.permutations(range(n)))
    extra = data.draw(st.lists(st.tuples(st.integers(0, n - 1), st.booleans()), max_size=8))
    state = MonitorState()
    events = [live("status", stamped[k], "s", k) for k in order]
    for k, as_history in extra:
        at = data.draw(st.integers(0, len(events)))
        events.insert(at, replied("status", stamped[k], "s", k) if as_history else live("status", stamped[k], "s", k))
    for event in events:
        state.apply(event)
    assert state.view("r1", "arm").status == stamped[-1]


@settings(max_examples=100, deadline=None)
@given(data=st.data(), a=st.integers(1, 6), b=st.integers(1, 6))
def test_a_new_session_is_a_restart_and_the_old_ones_stragglers_are_dropped(data, a, b) -> None:
    first = [status("running", k, data.draw(stamps)) for k in range(a)]
    second = [status("idle" if k < b - 1 else "stopped", k, data.draw(stamps), run=2) for k in range(b)]
    state = MonitorState()
    for k in range(a):
        state.apply(live("status", first[k], "A", k))
    later = [live("status", second[k], "B", k) for k in range(b)]
    for k in data.draw(st.lists(st.integers(0, a - 1), max_size=4)):  # A's late ones, live or replayed
        later.insert(data.draw(st.integers(1, len(later))), live("status", first[k], "A", k + 100))
    for event in later:
        state.apply(event)
    view = state.view("r1", "arm")
    assert view.status == second[-1] and view.run_id == 2
    assert state.apply(live("iteration", passed(0), "A", 999)) == [] and not view.summaries  # A's pass: dropped


def test_history_never_replaces_what_live_data_showed() -> None:
    state = MonitorState()
    state.apply(live("status", status("running", 4, NOW - 3600), "B", 3))
    # a storage's copy of an older session's status, stamped later by the robot's stepped clock
    assert state.apply(replied("status", status("stopped", 9, NOW), "A", 40)) == []
    assert state.apply(replied("status", status("stopped", 9, NOW))) == []  # one without any sequence
    assert state.view("r1", "arm").status["iteration"] == 4
    # before any live status, history of two sessions: the newer stamp
    fresh = MonitorState()
    fresh.apply(replied("status", status("running", 2, NOW), "B", 3))
    fresh.apply(replied("status", status("stopped", 1, NOW - 100), "A", 50))
    assert fresh.view("r1", "arm").status["iteration"] == 2


def test_a_future_status_does_not_hide_a_later_aborted_and_the_skew_is_a_warning() -> None:
    state = MonitorState()
    state.apply(live("status", status("running", 1, NOW), "s", 0))
    lines = state.apply(live("status", status("running", 2, NOW + 3600), "s", 1))
    assert lines[0] == ("warning: r1/arm: clock 3600 s ahead (statuses are ordered by its sequence numbers, not "
                        "its clock)")
    assert state.apply(live("status", status("aborted", 2, NOW, reason="drive fault"), "s", 2)) == [
        "r1/arm: its clock agrees with this machine's again", "r1/arm: aborted run 1 pass 2: drive fault"]
    state.apply(live("status", status("running", 3, NOW - 3600), "s", 3))  # stepped back: still moves
    view = state.view("r1", "arm")
    assert view.status["iteration"] == 3 and view.clock_skew == -3600
    assert "WARNING clock 3600 s behind" in next(x for x in fleet_lines(state) if x.startswith("r1/arm"))
    assert "WARNING clock 3600 s behind" in render(state)
    state.apply(live("status", status("running", 4, NOW + SKEW_WARNING / 2), "s", 4))
    assert view.clock_skew is None


def test_events_without_a_sequence_keep_the_old_order() -> None:
    """Made by hand (no origin): by the robot's clock, as before; live from an old publisher
    (no attachment): in the order they arrive."""
    state = MonitorState()
    state.apply(("status", "r1", "arm", status("running", 2, 20.0)))
    state.apply(("status", "r1", "arm", status("running", 1, 10.0)))
    assert state.view("r1", "arm").status["iteration"] == 2
    state.apply(live("status", status("aborted", 3, 5.0), None, None))
    assert state.view("r1", "arm").status["state"] == "aborted"


# -- the web hub's batches ----------------------------------------------------------------------


class Fed:
    """A Feed's interface for the hub, from a list of events (no Zenoh)."""

    def __init__(self, events: list) -> None:
        self.state, self.events = MonitorState(), list(events)

    def take(self, wait: float | None):
        return self.events.pop(0) if self.events else None

    def apply(self, event) -> list[str]:
        return self.state.apply(event)

    def catch_up(self) -> None:
        pass


def test_a_flood_becomes_few_chunks_with_unchanged_heads_left_out_and_a_bounded_snapshot(monkeypatch) -> None:
    from railc_hil.web import hub as web

    monkeypatch.setattr(web, "BATCH_SECONDS", 60.0)  # batches by count only, however loaded the machine

    flood = [live("status", status("running", 0, NOW), "s", 0)] + [
        live("iteration", passed(i), "s", 1 + i) for i in range(5 * web.BATCH_EVENTS)]
    hub = web.Hub(Fed(flood))
    page = hub.connect()
    hub.feed.state.dropped = 7  # as the Feed sets it from its inbox
    chunks = []
    while (event := hub.feed.take(0)) is not None:
        chunks.append(web.sse(hub._batch(event)))
    assert len(chunks) <= 5 + 1  # one chunk per BATCH_EVENTS at most, not one per message
    messages = [json.loads(line[6:]) for chunk in chunks for line in chunk.split(b"\n\n") if line]
    kinds = [m["type"] for m in messages]
    assert kinds.count("arm") == 1 and kinds.count("pass") == 5 * web.BATCH_EVENTS  # heads only when changed
    assert {"type": "watcher", "dropped": 7, "forgotten": 0} in messages
    snapshot = hub.snapshot()
    assert snapshot["dropped"] == 7 and snapshot["pass_window"] == mon.PASS_WINDOW
    (arm,) = snapshot["arms"]
    assert [p["iteration"] for p in arm["passes"]] == list(range(5 * web.BATCH_EVENTS - mon.PASS_WINDOW,
                                                                 5 * web.BATCH_EVENTS))
    assert page.queue.qsize() == 1  # the snapshot; _batch alone broadcasts nothing


def test_a_page_that_falls_behind_is_cut_off_and_never_waited_for() -> None:
    from railc_hil.web import hub as web

    hub = web.Hub(Fed([]))
    page = hub.connect()
    for n in range(web.PAGE_QUEUE + 5):
        hub._broadcast(f"data: {n}\n\n".encode())
    assert page.cut.is_set() and page not in hub.pages and page.queue.qsize() == web.PAGE_QUEUE


def test_traces_are_thinned_and_kept_for_the_most_recent_arms_only() -> None:
    from railc_hil.web import hub as web

    trace: dict = {"t": [], "e": []}
    for k in range(10 * web.TRACE_POINTS):
        web.extend_trace(trace, {"t": [k * 0.02], "e": [[0.0, 0.0, 0.0]]})
        assert len(trace["t"]) <= web.TRACE_POINTS and len(trace["e"]) == len(trace["t"])
    assert trace["t"][0] == 0.0 and trace["t"][-1] >= (10 * web.TRACE_POINTS - 2) * 0.02  # the whole pass, thinned


def test_a_kept_pass_reads_as_the_summary_it_came_from_bounded() -> None:
    from railc_hil.telemetry.pass_row import MAX_JOINTS, MAX_REASON, PassRow

    given = {"iteration": 4, "status": "aborted", "reason": "drive fault (q2: DRIVE)", "max_abs_error": [0.5, None, 2],
             "rms_error": [0.1] * 3, "peak_torque": [], "saturated_samples": [0, 7, 1], "law": "railc"}
    kept = PassRow(given)
    assert dict(kept) == {k: given[k] for k in mon.SUMMARY_FIELDS}
    assert kept.get("law") is None and isinstance(kept["saturated_samples"][1], int)
    forged = PassRow({"iteration": 1, "reason": "x" * 1000, "rms_error": [1.0] * 64, "max_abs_error": "many"})
    assert len(forged["reason"]) == MAX_REASON and len(forged["rms_error"]) == MAX_JOINTS
    assert forged["max_abs_error"] == [] and forged["status"] is None


def test_on_a_pipe_losses_are_said_once_a_second_and_a_screen_draws_what_fits(monkeypatch) -> None:
    state, losses = MonitorState(), mon.Losses()
    assert losses.lines(state) == []  # nothing lost: nothing said
    state.dropped = 12
    assert losses.lines(state) == ["warning: 12 messages dropped so far (more came than this monitor could apply)"]
    state.dropped = 40
    assert losses.lines(state) == []  # within the second
    monkeypatch.setattr(mon.Losses, "REPORT_EVERY", 0.0)
    assert losses.lines(state)[0].startswith("warning: 40 messages dropped")
    for robot in range(50):
        state.apply(live("status", status("running", 0, NOW), "s", 0, f"r{robot:02d}"))
    screen = render(state, rows=24).rstrip("\n").split("\n")
    assert len(screen) <= 24 and screen[-1].endswith("more arms (monitor --fleet shows one line each)")
    assert len(render(state).split("\n")) > 50 * 3  # uncut without a terminal


def test_a_snapshot_past_its_budget_gives_the_rest_of_the_arms_short(monkeypatch) -> None:
    from railc_hil.web import hub as web

    monkeypatch.setattr(web, "SNAPSHOT_BYTES", 1000)
    events = [live("iteration", passed(i), "s", i, robot) for robot in ("a", "b", "c") for i in range(50)]
    hub = web.Hub(Fed(events))
    while (event := hub.feed.take(0)) is not None:
        hub._batch(event)
    arms = hub.snapshot()["arms"]
    assert [len(a["passes"]) for a in arms] == [50, web.SHORT_PASSES, web.SHORT_PASSES]  # the first one passes 1000 B
    assert [p["iteration"] for p in arms[2]["passes"]] == list(range(40, 50))  # the newest
    assert len(json.dumps(hub.snapshot())) < 1000 + 50 * 200 + 2 * web.SHORT_PASSES * 200
