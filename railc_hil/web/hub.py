"""The web view's model: every arm's state as the browser shows it, kept from a Zenoh ``Feed``,
and fanned out to the connected pages as JSON messages (server-sent events).

One thread applies the feed's events (``run``); each page has a bounded queue of its own. A
page that connects gets a snapshot and every message after it, taken under one lock, so it
never misses or doubles a pass. A page that cannot keep up (its queue full) is disconnected:
its EventSource reconnects by itself and starts again from a fresh snapshot.

Messages (``type``):
  snapshot  {"arms": [arm, ...]}                    first, on connecting
  arm       {"arm": head}                           state, pass, alive or alerts changed
  pass      {"key", "run", "pass": {...}}           a pass summary (live or from history)
  samples   {"key", "run", "iteration", "t", "q", "e", "u"}   live samples of the running pass
where head is {"key", "robot", "arm", "alive", "state", "run", "iteration", "reason", "time",
"alerts", "joints", "command_mode", "alert_count", "error_count"}, "time" the robot's wall clock
(s since the epoch) at its newest status, "joints" the current run's joints as its descriptor has
them ([{"name", "kind", "units"}], null until its run message came) and "command_mode" its
"torque" or "velocity", and an arm in a snapshot adds "passes" (the current run's) and "trace"
(the running pass's t, q, e and u so far: LIVE_FIELDS). A pass is {"iteration", "status",
"reason", "max", "rms", "peak_u", "saturated"} (per joint: max |e|, RMS e, peak |u| after limits,
samples at the limit). All strings were made printable by MonitorState.
"""

from __future__ import annotations

import json
import math
import queue
import threading
from collections.abc import Iterator
from typing import Any

from railc_hil.telemetry.monitor import ArmView, Feed

LIVE_FIELDS = ("q", "e", "u")  # what the pages draw of each live sample: position, error, command after limits
TRACE_POINTS = 4000  # live samples kept per arm for the running pass (80 s at 50 Hz)
PAGE_QUEUE = 20_000  # messages queued per page before it is cut off


def _finite(values: Any) -> Any:
    """Lists of numbers for JSON.parse: NaN and infinities become null."""
    return [None if not isinstance(v, int | float) or not math.isfinite(v) else v for v in values or []]


def pass_json(summary: dict) -> dict:
    return {"iteration": summary.get("iteration"), "status": summary.get("status"), "reason": summary.get("reason"),
            "max": _finite(summary.get("max_abs_error")), "rms": _finite(summary.get("rms_error")),
            "peak_u": _finite(summary.get("peak_torque")), "saturated": _finite(summary.get("saturated_samples"))}


def run_json(view: ArmView) -> dict:
    """The current run's joints (names, kinds, units) and command mode, for the pages' axis
    labels; nulls until the run's descriptor came."""
    descriptor = view.descriptor.to_json() if view.descriptor is not None else {}
    return {"joints": descriptor.get("joints"), "command_mode": descriptor.get("command_mode")}


def samples_json(records: Any) -> dict:
    """Live records as the pages get them: "t" (s) and, per LIVE_FIELDS, a row per record."""
    out = {"t": [float(x) for x in records["t"]]}
    for name in LIVE_FIELDS:
        out[name] = [_finite(row) for row in records[name].tolist()]
    return out


def extend_trace(trace: dict, samples: dict) -> None:
    """The running pass's trace with ``samples`` (samples_json) appended, its newest TRACE_POINTS kept."""
    for name in ("t", *LIVE_FIELDS):
        trace[name] = (trace[name] + samples[name])[-TRACE_POINTS:]


def head_json(view: ArmView) -> dict:
    s = view.status or {}
    return {"key": view.name, "robot": view.robot, "arm": view.arm, "alive": view.alive, "state": s.get("state"),
            "run": view.run_id, "iteration": s.get("iteration"), "reason": s.get("reason"), "time": s.get("time"),
            "alerts": view.alerts[-5:], "alert_count": len(view.alerts), "error_count": view.errors,
            **run_json(view)}


class Page:
    """One connected page: the messages for it; ``cut`` once it fell too far behind."""

    def __init__(self) -> None:
        self.queue: queue.Queue[str] = queue.Queue(PAGE_QUEUE)
        self.cut = threading.Event()

    def send(self, text: str) -> None:
        try:
            self.queue.put_nowait(text)
        except queue.Full:
            self.cut.set()


class Hub:
    """The arms as pages show them; ``run`` applies a Feed until ``stop`` is set."""

    def __init__(self, feed: Feed) -> None:
        self.feed = feed
        self.lock = threading.Lock()
        self.pages: set[Page] = set()
        self.traces: dict[str, dict] = {}  # key -> {"run", "iteration", "t": [...], "q"|"e"|"u": [[...], ...]}
        self.stop = threading.Event()

    # -- pages -------------------------------------------------------------------------------

    def snapshot(self) -> dict:
        arms = []
        for view in self.feed.state.views.values():
            arm = head_json(view)
            arm["passes"] = [pass_json(view.summaries[i]) for i in sorted(view.summaries)]
            arm["trace"] = self.traces.get(view.name)
            arms.append(arm)
        return {"type": "snapshot", "arms": arms}

    def connect(self) -> Page:
        page = Page()
        with self.lock:
            page.send(json.dumps(self.snapshot(), allow_nan=False))
            self.pages.add(page)
        return page

    def disconnect(self, page: Page) -> None:
        with self.lock:
            self.pages.discard(page)

    def _broadcast(self, message: dict) -> None:
        text = json.dumps(message, allow_nan=False)
        for page in list(self.pages):
            page.send(text)
            if page.cut.is_set():  # its stream ends, the browser reconnects to a fresh snapshot
                self.pages.discard(page)

    # -- the feed ------------------------------------------------------------------------------

    def run(self) -> None:
        while not self.stop.is_set():
            event = self.feed.take(0.25)
            if event is None:
                continue
            with self.lock:  # a page's snapshot never sees the state half-applied
                lines = self.feed.apply(event)
                for message in self.messages(event, bool(lines)):
                    self._broadcast(message)
            self.feed.catch_up()

    def messages(self, event: tuple, new: bool) -> Iterator[dict]:
        """What the pages need to know after ``event`` was applied to the feed's state (``new``:
        it changed something: a pass summary seen before, live and from history, is not sent twice)."""
        kind, robot, arm, data = event
        if kind == "error":
            return
        view = self.feed.state.views.get((robot, arm))
        if view is None:
            return
        if kind == "samples":
            run_id, iteration, records = data
            if not len(records) or run_id != view.run_id:
                return
            trace = self.traces.get(view.name)
            if trace is None or (trace["run"], trace["iteration"]) != (run_id, iteration):
                trace = self.traces[view.name] = {"run": run_id, "iteration": iteration,
                                                  **{name: [] for name in ("t", *LIVE_FIELDS)}}
            samples = samples_json(records)
            extend_trace(trace, samples)
            yield {"type": "samples", "key": view.name, "run": run_id, "iteration": iteration, **samples}
            return
        yield {"type": "arm", "arm": head_json(view)}
        if kind == "iteration" and new and data.get("run_id") == view.run_id:
            i = data.get("summary", {}).get("iteration")
            if i in view.summaries:
                yield {"type": "pass", "key": view.name, "run": view.run_id, "pass": pass_json(view.summaries[i])}

    @staticmethod
    def stream(page: Page, heartbeat: float = 15.0) -> Iterator[list[str]]:
        """Batches of a page's messages as they come (an empty batch each ``heartbeat`` s);
        ends when the page was cut off."""
        while not page.cut.is_set():
            try:
                batch = [page.queue.get(timeout=heartbeat)]
            except queue.Empty:
                yield []
                continue
            while len(batch) < 256:
                try:
                    batch.append(page.queue.get_nowait())
                except queue.Empty:
                    break
            yield batch
