"""The web view's model: every arm's state as the browser shows it, kept from a Zenoh ``Feed``,
and fanned out to the connected pages as JSON messages (server-sent events).

One thread applies the feed's events (``run``), in batches (what came within BATCH_SECONDS, at
most BATCH_EVENTS): a batch's messages are encoded once, as one chunk of SSE text, and each
page's bounded queue gets the chunk, so a flood costs one queue entry per page per batch, and an
arm's head is sent only when it changed. A page that connects gets a snapshot and every chunk
after it, taken under one lock, so it never misses or doubles a pass. A page that cannot keep up
(its queue of PAGE_QUEUE chunks full) is disconnected at once, never waited for: its EventSource
reconnects by itself and starts again from a fresh snapshot.

Messages (``type``):
  snapshot  {"arms": [arm, ...], "dropped", "forgotten", "pass_window"}   first, on connecting
  arm       {"arm": head}                           state, pass, alive or alerts changed
  pass      {"key", "run", "pass": {...}}           a pass summary (live or from history)
  samples   {"key", "run", "iteration", "t", "q", "e", "u"}   live samples of the running pass
  watcher   {"dropped", "forgotten"}                the watcher's own losses grew
where head is {"key", "robot", "arm", "alive", "state", "run", "iteration", "reason", "time",
"alerts", "joints", "command_mode", "alert_count", "error_count", "clock_skew"}, "time" the
robot's wall clock (s since the epoch) at its newest status, "joints" the current run's joints as
its descriptor has them ([{"name", "kind", "units"}], null until its run message came),
"command_mode" its "torque" or "velocity", "clock_skew" the robot's clock minus this machine's in
s when beyond ordering.SKEW_WARNING (else null), and an arm in a snapshot adds "passes" (the
current run's newest, at most "pass_window") and "trace" (the running pass's t, q, e and u so far:
LIVE_FIELDS, at most TRACE_POINTS, thinned evenly when longer; null beyond the TRACES arms sampled
most recently). A pass is {"iteration", "status", "reason", "max", "rms", "peak_u", "saturated"}
(per joint: max |e|, RMS e, peak |u| after limits, samples at the limit). "dropped" counts the
messages the watcher's inbox dropped (more came than it could apply), "forgotten" the arms it
dropped for room (MAX_ARMS). The snapshot is bounded: past SNAPSHOT_BYTES, arms come with their
newest SHORT_PASSES passes and no trace. All strings were made printable by MonitorState.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator
from typing import Any

from railc_hil.telemetry.fleet_monitor import order
from railc_hil.telemetry.monitor import PASS_WINDOW, ArmView, Feed, printable

LIVE_FIELDS = ("q", "e", "u")  # what the pages draw of each live sample: position, error, command after limits
TRACE_POINTS = 1000  # live samples kept per arm for the running pass (thinned evenly beyond)
TRACES = 32  # arms whose running pass's trace is kept: those sampled most recently
PAGE_QUEUE = 64  # chunks (batches) queued per page before it is cut off (a few seconds of a flood)
BATCH_EVENTS = 512  # events applied per batch at most
BATCH_SECONDS = 0.05  # s a batch gathers events for at most
SNAPSHOT_BYTES = 2 * 1024 * 1024  # a snapshot's arms in full up to this size, then short
SHORT_PASSES = 10  # passes per arm in a snapshot past SNAPSHOT_BYTES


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
    """The running pass's trace with ``samples`` (samples_json) appended; past TRACE_POINTS every
    other point is dropped, so the whole pass stays, ever coarser, in bounded memory at a cost
    per sample that does not grow with the trace."""
    for name, values in samples.items():
        trace[name].extend(values)
    if len(trace["t"]) > TRACE_POINTS:
        for name in samples:
            trace[name] = trace[name][::2]


def head_json(view: ArmView) -> dict:
    s = view.status or {}
    return {"key": view.name, "robot": view.robot, "arm": view.arm, "alive": view.alive, "state": s.get("state"),
            "run": view.run_id, "iteration": s.get("iteration"), "reason": s.get("reason"), "time": s.get("time"),
            "alerts": view.alerts[-5:], "alert_count": view.alert_count, "error_count": view.errors,
            "clock_skew": view.clock_skew, **run_json(view)}


def sse(messages: list[dict]) -> bytes:
    """Messages as one chunk of server-sent events, encoded once: every page's queue and every
    write blocked on a page that does not read hold the same bytes, never a copy each."""
    return "".join(f"data: {json.dumps(m, allow_nan=False)}\n\n" for m in messages).encode()


class Page:
    """One connected page: the chunks for it; ``cut`` once it fell too far behind."""

    def __init__(self) -> None:
        self.queue: queue.Queue[bytes] = queue.Queue(PAGE_QUEUE)
        self.cut = threading.Event()

    def send(self, chunk: bytes) -> None:
        try:
            self.queue.put_nowait(chunk)
        except queue.Full:
            self.cut.set()


class Hub:
    """The arms as pages show them; ``run`` applies a Feed until ``stop`` is set."""

    def __init__(self, feed: Feed) -> None:
        self.feed = feed
        self.lock = threading.Lock()
        self.pages: set[Page] = set()
        self.traces: OrderedDict[str, dict] = OrderedDict()  # key -> {"run", "iteration", "t", "q", "e", "u"}
        self.heads: dict[str, dict] = {}  # key -> the head last sent
        self.losses = (0, 0)  # (dropped, forgotten) last sent
        self.stop = threading.Event()

    # -- pages -------------------------------------------------------------------------------

    def snapshot(self) -> dict:
        """The snapshot message, arms in the fleet's order (alerts first), bounded by
        SNAPSHOT_BYTES of JSON (then arms with SHORT_PASSES passes and no trace) and the state's
        bounds."""
        state, size, arms = self.feed.state, 0, []
        for view in sorted(state.views.values(), key=order):
            arm = head_json(view)
            passes = sorted(view.summaries)
            full = size < SNAPSHOT_BYTES
            arm["passes"] = [pass_json(view.summaries[i]) for i in (passes if full else passes[-SHORT_PASSES:])]
            arm["trace"] = self.traces.get(view.name) if full else None
            if full:
                size += len(json.dumps(arm, allow_nan=False))
            arms.append(arm)
        return {"type": "snapshot", "dropped": state.dropped, "forgotten": state.forgotten, "pass_window": PASS_WINDOW,
                "arms": arms}

    def connect(self) -> Page:
        page = Page()
        with self.lock:
            page.send(sse([self.snapshot()]))
            self.pages.add(page)
        return page

    def disconnect(self, page: Page) -> None:
        with self.lock:
            self.pages.discard(page)

    def _broadcast(self, chunk: bytes) -> None:
        for page in list(self.pages):
            page.send(chunk)
            if page.cut.is_set():  # its stream ends, the browser reconnects to a fresh snapshot
                self.pages.discard(page)

    # -- the feed ------------------------------------------------------------------------------

    def run(self) -> None:
        while not self.stop.is_set():
            event = self.feed.take(0.25)
            if event is None:
                continue
            with self.lock:  # a page's snapshot never sees the state half-applied
                out = self._batch(event)
                if out:
                    self._broadcast(sse(out))
            self.feed.catch_up()

    def _batch(self, event: tuple) -> list[dict]:
        """Apply ``event`` and what follows it within BATCH_SECONDS (BATCH_EVENTS at most); the
        messages for the pages, with the watcher's losses if they grew."""
        out: list[dict] = []
        end = time.monotonic() + BATCH_SECONDS
        for n in range(1, BATCH_EVENTS + 1):
            out += self.messages(event, bool(self.feed.apply(event)))
            if n == BATCH_EVENTS or time.monotonic() >= end or (event := self.feed.take(0)) is None:
                break
        state = self.feed.state
        if (state.dropped, state.forgotten) != self.losses:
            self.losses = (state.dropped, state.forgotten)
            out.append({"type": "watcher", "dropped": state.dropped, "forgotten": state.forgotten})
        return out

    def messages(self, event: tuple, new: bool) -> Iterator[dict]:
        """What the pages need to know after ``event`` was applied to the feed's state (``new``:
        it changed something: a pass summary seen before, live and from history, is not sent
        twice); an arm's head only when it differs from the one sent last."""
        kind, robot, arm, data = event
        if kind == "error":
            return
        view = self.feed.state.views.get((printable(robot), printable(arm)))
        if view is None:
            return
        if kind == "samples":
            run_id, iteration, records = data
            if not len(records) or run_id != view.run_id:
                return
            samples = samples_json(records)
            trace = self.traces.get(view.name)
            if trace is None or (trace["run"], trace["iteration"]) != (run_id, iteration):
                trace = self.traces[view.name] = {"run": run_id, "iteration": iteration,
                                                  **{name: [] for name in ("t", *LIVE_FIELDS)}}
                while len(self.traces) > TRACES:  # the arms sampled longest ago lose theirs
                    self.traces.popitem(last=False)
            self.traces.move_to_end(view.name)
            extend_trace(trace, samples)
            yield {"type": "samples", "key": view.name, "run": run_id, "iteration": iteration, **samples}
            return
        head = head_json(view)
        if self.heads.get(view.name) != head:
            self.heads[view.name] = head
            if len(self.heads) > 2 * len(self.feed.state.views) + TRACES:  # forgotten arms' heads
                names = {v.name for v in self.feed.state.views.values()}
                self.heads = {k: v for k, v in self.heads.items() if k in names}
            yield {"type": "arm", "arm": head}
        if kind == "iteration" and new and data.get("run_id") == view.run_id:
            i = data.get("summary", {}).get("iteration")
            if i in view.summaries:
                yield {"type": "pass", "key": view.name, "run": view.run_id, "pass": pass_json(view.summaries[i])}

    @staticmethod
    def stream(page: Page, heartbeat: float = 15.0) -> Iterator[bytes]:
        """A page's chunks as they come (an empty one each ``heartbeat`` s); ends when the page
        was cut off."""
        while not page.cut.is_set():
            try:
                yield page.queue.get(timeout=heartbeat)
            except queue.Empty:
                yield b""
