"""`railc-hil monitor` and `railc-hil fetch-profile`: a remote view of arms' telemetry.

The monitor subscribes first and, whenever an arm's ``alive`` token appears (at start, or when
a robot starts or restarts later), asks that arm's queryables for its status and its current
run's summaries, so a pass that ends in between is not lost (duplicates are dropped by run and
iteration). It only reads: nothing it does reaches a robot. On a terminal it redraws a screen per arm (status,
the per-iteration error table, a trend of the max error, the robot's alerts), or with
``--fleet`` one line per arm (railc_hil/telemetry/fleet_monitor.py); on a pipe it prints one line per event.

Every string that comes from a peer (key chunks, reasons, states) is made printable when its
event is applied, so nothing a robot or an impostor sends can move the cursor, retitle the
terminal or clear it. The web view and the Foxglove bridge share ``Feed`` and ``MonitorState``.
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import math
import os
import shutil
import sys
import time
import unicodedata
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import zenoh

from railc_hil.data.descriptor import RunDescriptor
from railc_hil.data.profile_file import write_profile
from railc_hil.data.store import StoredProfile
from railc_hil.telemetry.inbox import Inbox
from railc_hil.telemetry.ordering import SKEW_WARNING, ArmOrder, Event, Origin, clock_skew, origin_of
from railc_hil.telemetry.pass_row import SUMMARY_FIELDS as SUMMARY_FIELDS  # re-exported: what a view keeps
from railc_hil.telemetry.pass_row import PassRow
from railc_hil.telemetry.publisher import (
    ROOT,
    TelemetryError,
    Unreachable,
    arm_prefix,
    decode_json,
    decode_order,
    decode_profile,
    decode_run,
    decode_samples,
    open_subscriber,
    subscriber_config,
)

SPARKS = "▁▂▃▄▅▆▇█"
TABLE_ROWS = 16  # newest iterations shown per arm
REDRAW = 0.25  # s between screen redraws at most
# What a watcher keeps, whatever peers send (docs/fleet.md, *Bounds*): memory stays bounded under a flood.
MAX_ARMS = 300  # arms kept; beyond, the least recently heard of goes, gone ones first
PASS_WINDOW = 100  # newest passes kept of an arm's current run (older runs are not kept at all)
ALERT_LINES = 32  # newest alert lines kept per arm (alert_count counts them all)
ALERT_KEYS = 256  # newest alerts per arm remembered to show each once (live and from history)
MAX_JSON = 64 * 1024  # bytes of a JSON message (a summary is about 0.6 kB, a run message 2 kB)
MAX_SAMPLES = 512 * 1024  # bytes of a samples batch (256 records of 3 axes: 28 kB)


def printable(text: str) -> str:
    """``text`` with every control, format (bidi overrides, zero-width), surrogate or unassigned
    character replaced by U+FFFD: what a peer sends can never drive a terminal. (Printable ASCII,
    nearly every string a robot sends, is returned as it is without a look at each character:
    in ASCII only the controls are of category C, and those are what isprintable refuses.)"""
    if text.isascii() and text.isprintable():
        return text
    return "".join("\ufffd" if unicodedata.category(c)[0] == "C" else c for c in text)


def clean(value: Any) -> Any:
    """Decoded JSON (or an event) with every string made printable, keys included."""
    if isinstance(value, str):
        return printable(value)
    if isinstance(value, dict):
        return {clean(k): clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(clean(v) for v in value)
    return value


def split_key(key: str) -> tuple[str, str, str]:
    """(robot, arm, leaf) of a key railc/@v1/<robot>/<arm>/<leaf...>."""
    parts = str(key).split("/")
    if len(parts) < 5 or "/".join(parts[:2]) != ROOT:
        raise TelemetryError(f"key {key} is not under {ROOT}/<robot>/<arm>/")
    return parts[2], parts[3], "/".join(parts[4:])


def sparkline(values: list[float]) -> str:
    """One character per value on a log scale from the smallest to the largest."""
    logs = [math.log10(v) for v in values if v > 0]
    if not logs:
        return ""
    lo, hi = min(logs), max(logs)
    span = (hi - lo) or 1.0
    return "".join(SPARKS[round((math.log10(v) - lo) / span * (len(SPARKS) - 1))] if v > 0 else " " for v in values)


def _cells(values: list | None, widths: list[int]) -> str:
    values = (values or [])[:len(widths)]
    values = values + [None] * (len(widths) - len(values))
    return " ".join(f"{x:{w}.2e}" if isinstance(x, int | float) else f"{'-':>{w}}" for x, w in zip(values, widths))


def generic_joints(n: int) -> list[str]:
    """Names for the joints of a run whose descriptor has not come (yet): j1..jn."""
    return [f"j{j + 1}" for j in range(n)]


def _widths(names: list[str], label: str) -> list[int]:
    return [max(9, len(label.format(name))) for name in names]


@dataclass
class ArmView:
    """What the monitor knows about one arm: its current run's summaries and its last status."""

    robot: str
    arm: str
    alive: bool | None = None
    status: dict | None = None
    store: str | None = None  # the UUID of the store whose runs are shown (None: a robot that sends none)
    run_id: int | None = None
    summaries: dict[int, PassRow] = field(default_factory=dict)  # the current run's newest PASS_WINDOW
    alerts: list[str] = field(default_factory=list)
    alerted: dict[tuple, None] = field(default_factory=dict)  # (store, run, pass, kind, message) shown, newest last
    live: tuple[int, float, list[float]] | None = None  # (iteration, t, e) of the newest sample
    last_alert: str | None = None  # the newest alert without the arm's name
    descriptor: RunDescriptor | None = None  # the current run's (its run/<r> message), once known
    errors: int = 0  # alerts of severity error among them (the rest are warnings)
    alert_count: int = 0  # every alert shown, of which ``alerts`` keeps the newest ALERT_LINES
    order: ArmOrder = field(default_factory=ArmOrder)  # which status is the newest (ordering.py)
    clock_skew: float | None = None  # s the robot's clock is off from this machine's, when beyond SKEW_WARNING

    @property
    def name(self) -> str:
        return f"{self.robot}/{self.arm}"

    def joint_names(self, n: int | None = None) -> list[str]:
        """The current run's joint names, from its descriptor; until that is known, j1..jn for
        the n values a message carried."""
        if self.descriptor is not None:
            return list(self.descriptor.joint_names)
        return generic_joints(n or 0)

    def follow(self, run_id: int | None, store: str | None, switch: bool = False) -> bool:
        """Whether data of run ``run_id`` of store ``store`` belongs on screen: runs of another
        store than the one shown never mix with its runs (two robots, or a robot with a new store,
        under one name); only a newer status (``switch``) moves the view to another store."""
        if store is not None and store != self.store:
            if self.store is not None and not switch:
                return False
            self.store, self.run_id, self.summaries, self.live = store, None, {}, None
        return self.follow_run(run_id)

    def follow_run(self, run_id: int | None) -> bool:
        """Whether data of ``run_id`` belongs on screen: of the current run, or of a newer one,
        which replaces it (a restarted daemon); None is telemetry before its first run."""
        if run_id is None:
            return True
        if self.run_id is not None and run_id < self.run_id:
            return False
        if run_id != self.run_id:
            self.run_id, self.summaries, self.live, self.descriptor = run_id, {}, None, None
        return True

    def alert(self, alert: dict) -> list[str]:
        """An alert from the robot's ``alert`` key (live, or a reply from history: shown once)."""
        key = (alert.get("store"), alert["run"], alert["pass"], alert["kind"], alert["message"])
        if key in self.alerted:
            return []
        self.alerted[key] = None
        if len(self.alerted) > ALERT_KEYS:
            del self.alerted[next(iter(self.alerted))]
        self.last_alert = f"{alert['kind']}, run {alert['run']} pass {alert['pass']}: {alert['message']}"
        self.errors += alert["severity"] == "error"
        self.alert_count += 1
        line = f"{'ALERT' if alert['severity'] == 'error' else 'WARNING'} {self.name} {self.last_alert}"
        self.alerts.append(line)
        del self.alerts[:-ALERT_LINES]
        return [line]

    def add_summary(self, iteration: int, summary: dict) -> bool:
        """Keep a pass of the current run (False: seen already, or older than the PASS_WINDOW kept)."""
        if iteration in self.summaries or (len(self.summaries) >= PASS_WINDOW and iteration < min(self.summaries)):
            return False
        self.summaries[iteration] = PassRow(summary)
        if len(self.summaries) > PASS_WINDOW:
            del self.summaries[min(self.summaries)]
        return True


MAX_LABEL, RMS_LABEL = "max|e_{}|", "rms e_{}"


def row(iteration: int, summary: dict, names: list[str]) -> str:
    """A pass's max and RMS error per joint, in the columns of ``header(names)``."""
    status = summary.get("status", "?")
    tail = "" if status == "completed" else f"  {status.upper()}: {summary.get('reason')}"
    return (f"{iteration:4d}  {_cells(summary.get('max_abs_error'), _widths(names, MAX_LABEL))}   "
            f"{_cells(summary.get('rms_error'), _widths(names, RMS_LABEL))}{tail}")


def header(names: list[str]) -> str:
    """The table's header, a max and an RMS column per joint, by name."""
    def labels(label: str) -> str:
        return " ".join(f"{label.format(n):>{w}}" for n, w in zip(names, _widths(names, label)))

    return f"{'it':>4}  {labels(MAX_LABEL)}   {labels(RMS_LABEL)}"


def joints_line(descriptor: RunDescriptor) -> str:
    """The joints with their units, and what the law commands: the table's units."""
    joints = ", ".join(f"{n} [{u}]" for n, u in zip(descriptor.joint_names, descriptor.position_units))
    return (f"joints {joints}; law {descriptor.law.name}, {descriptor.command_mode or 'unknown'} mode "
            f"({', '.join(descriptor.command_units)}), backend {descriptor.backend}, Ts {descriptor.sample_time:g} s")


MAX_TEXT = 300  # characters of any string shown
MAX_ITEMS = 64  # elements of any list or object kept (per-axis values: a handful)
MAX_DEPTH = 4
MAX_COUNT = 2**53  # run ids, passes, counters: exact in a float, far beyond any real value


class MalformedPayload(ValueError):
    """A message that is not what docs/telemetry.md says; the monitor warns and goes on."""


def _clean(value: Any, depth: int = 0) -> Any:
    """JSON from a peer reduced to what can be shown safely: strings printable, numbers finite
    and in range (else None), containers bounded in size and depth."""
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int):
        return value if -MAX_COUNT <= value <= MAX_COUNT else None
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, str):
        return printable(value[:MAX_TEXT])
    if depth >= MAX_DEPTH:
        return None
    if isinstance(value, list):
        return [_clean(v, depth + 1) for v in value[:MAX_ITEMS]]
    if isinstance(value, dict):
        return {printable(str(k)): _clean(v, depth + 1) for k, v in list(value.items())[:MAX_ITEMS]}
    return None


def _need(data: dict, key: str, kind: type | tuple[type, ...], optional: bool = False) -> Any:
    value = data.get(key)
    if (value is None and optional) or (isinstance(value, kind) and not isinstance(value, bool)):
        return value
    raise MalformedPayload(f"{key} is {printable(repr(value))[:60]}")


def sanitised(kind: str, data: Any) -> Any:
    """The one gate between what a peer publishes and what the monitor keeps and prints: the
    payload of an event cleaned (``_clean``) and its required fields checked, or
    MalformedPayload. Any peer with access to the key space can publish, so anything may come."""
    if kind == "alive":
        return bool(data)
    if kind == "run":
        run_id, descriptor, store = data
        return _clean(run_id), printable_descriptor(descriptor), _clean(store)
    if kind == "samples":
        run_id, iteration, records = data
        if len(records) == 0 or not {"t", "e"} <= set(records.dtype.names or ()):
            raise MalformedPayload("samples without records of t and e")
        t, e = float(records["t"][-1]), [float(x) for x in records["e"][-1][:MAX_ITEMS]]
        return _clean(run_id), _clean(iteration), (_clean(t), [_clean(x) for x in e])
    if not isinstance(data, dict):
        raise MalformedPayload(f"not an object but {type(data).__name__}")
    data = _clean(data)
    if kind == "alert":
        for key, kinds in (("kind", str), ("message", str), ("severity", str), ("run", int), ("pass", int)):
            _need(data, key, kinds)
        _need(data, "store", str, optional=True)
        return data
    if kind == "status":
        _need(data, "state", str)
        _need(data, "iteration", int)
        _need(data, "run_id", int, optional=True)
        _need(data, "time", (int, float), optional=True)
        _need(data, "store", str, optional=True)
        return data
    _need(data, "run_id", int)
    _need(data, "store", str, optional=True)
    summary = _need(data, "summary", dict)
    _need(summary, "iteration", int)
    summary["status"] = _need(summary, "status", str, optional=True) or "?"
    for key in ("max_abs_error", "rms_error"):
        values = _need(summary, key, list, optional=True) or []
        if not all(isinstance(x, int | float) or x is None for x in values):
            raise MalformedPayload(f"{key} holds more than numbers")
    return data


def printable_descriptor(descriptor: RunDescriptor) -> RunDescriptor:
    """A peer's descriptor with the names the monitor shows made printable."""
    joints = tuple(dataclasses.replace(j, name=printable(j.name)) for j in descriptor.joints)
    law = dataclasses.replace(descriptor.law, name=printable(descriptor.law.name[:MAX_TEXT]))
    return dataclasses.replace(descriptor, joints=joints, law=law, backend=printable(descriptor.backend[:MAX_TEXT]))


GONE_LOOKS = 64  # least recently heard of arms looked at for a gone one to drop first


class MonitorState:
    """Applies decoded telemetry events; returns the lines worth printing for each. Holds at
    most MAX_ARMS arms; ``dropped`` is what the feed's inbox dropped (set by the Feed),
    ``forgotten`` the arms dropped for room."""

    def __init__(self, max_arms: int = MAX_ARMS) -> None:
        self.views: dict[tuple[str, str], ArmView] = {}
        self.max_arms = max_arms
        self._heard: OrderedDict[tuple[str, str], None] = OrderedDict()  # least recently heard of first
        self.dropped = 0
        self.forgotten = 0

    def view(self, robot: str, arm: str) -> ArmView:
        key = (robot, arm)
        view = self.views.get(key)
        if view is None:
            if len(self.views) >= self.max_arms:
                self._forget_one()
            view = self.views[key] = ArmView(robot, arm)
        self._heard[key] = None
        self._heard.move_to_end(key)
        return view

    def _forget_one(self) -> None:
        """Drop the least recently heard of gone arm among the GONE_LOOKS oldest, else the oldest."""
        oldest = list(zip(range(GONE_LOOKS), self._heard))
        key = next((k for _, k in oldest if self.views[k].alive is False), oldest[0][1])
        del self.views[key], self._heard[key]
        self.forgotten += 1

    def apply(self, event: Event) -> list[str]:
        kind, robot, arm, data = event
        robot, arm = printable(robot), printable(arm)
        if kind == "error":
            return [f"warning: {printable(str(data))}"]
        view = self.view(robot, arm)
        try:
            data = sanitised(kind, data)
        except (KeyError, TypeError, ValueError) as exc:  # valid JSON, but not what docs/telemetry.md says
            return [f"warning: malformed {kind} message from {robot}/{arm}: {printable(str(exc))}"]
        origin = origin_of(event)
        if kind != "alive" and view.order.stale(origin):
            return []  # of a session this arm's robot replaced
        return self._apply(view, kind, data, origin)

    def _apply(self, view: ArmView, kind: str, data: Any, origin: Origin | None) -> list[str]:
        if kind == "alive":
            changed = view.alive is not data
            view.alive = data
            return [f"{view.name}: {'alive' if data else 'GONE (telemetry session ended)'}"] if changed else []
        if kind == "status":
            return self._status(view, data, origin)
        if kind == "iteration":
            return self._iteration(view, data)
        if kind == "run":
            return self._run(view, *data)
        if kind == "alert":
            return view.alert(data) if view.follow(data["run"], data.get("store")) else []
        run_id, iteration, (t, e) = data  # samples: the newest record's t and e
        if view.follow_run(run_id):
            view.live = (iteration, t, e)
        return []

    @staticmethod
    def _status(view: ArmView, status: dict, origin: Origin | None) -> list[str]:
        before = view.status
        lines = _skew_lines(view, clock_skew(origin, status)) if origin is not None and origin.live else []
        if not view.order.admit_status(origin, status, before):
            return lines  # a duplicate, overtaken, a history reply live data overtook, a replaced session's
        if not view.follow(status.get("run_id"), status.get("store"), switch=True):
            return lines  # an older run's
        view.status = status
        if before is None or (before.get("state"), before.get("iteration")) != (status["state"], status["iteration"]):
            reason = f": {status['reason']}" if status.get("reason") else ""
            lines.append(f"{view.name}: {status['state']} run {status.get('run_id')} pass {status['iteration']}"
                         f"{reason}")
        return lines

    @staticmethod
    def _run(view: ArmView, run_id: int, descriptor: RunDescriptor, store: str | None) -> list[str]:
        """A run's descriptor (live when it starts, or from history): the current run's names its joints."""
        if not view.follow(run_id, store) or view.descriptor is not None:
            return []
        view.descriptor = descriptor
        return [f"{view.name} run {run_id}: {joints_line(descriptor)}"]

    @staticmethod
    def _iteration(view: ArmView, message: dict) -> list[str]:
        summary = message["summary"]
        i = int(summary["iteration"])
        if not view.follow(message["run_id"], message.get("store")) or not view.add_summary(i, summary):
            return []
        names = view.joint_names(len(summary.get("max_abs_error") or []))
        return [f"{view.name} run {view.run_id}: {row(i, summary, names)}"]


def _skew_lines(view: ArmView, offset: float | None) -> list[str]:
    """Note a live status's clock skew on ``view``; a line when it appears, changes by more than
    the warning threshold or goes."""
    before, view.clock_skew = view.clock_skew, offset
    if offset is None:
        return [] if before is None else [f"{view.name}: its clock agrees with this machine's again"]
    if before is not None and abs(offset - before) <= SKEW_WARNING:
        return []
    return [f"warning: {view.name}: {skew_text(offset)} (statuses are ordered by its sequence numbers, not its clock)"]


def skew_text(offset: float) -> str:
    """'clock 3600 s ahead' / 'behind' of this machine's."""
    return f"clock {abs(offset):.0f} s {'ahead' if offset > 0 else 'behind'}"


def dropped_text(state: MonitorState) -> str:
    """The watcher's own losses, for the title lines."""
    return f"{state.dropped} messages dropped" + (f", {state.forgotten} arms forgotten" if state.forgotten else "")


def render(state: MonitorState, rows: int | None = None) -> str:
    """The whole screen: one block per arm, as many as fill ``rows`` lines (None: all), so a
    redraw costs what a screen shows, not what the state holds."""
    blocks = [f"railc-hil monitor   {time.strftime('%Y-%m-%d %H:%M:%S')}   {dropped_text(state)}   (Ctrl-C quits)"]
    if not state.views:
        blocks.append("no telemetry seen yet")
    used = 1
    for n, view in enumerate(state.views.values()):
        s = view.status or {}
        alive = {True: "alive", False: "GONE", None: "?"}[view.alive]
        head = f"{view.name}  [{alive}]  {s.get('state', '?')}  run {view.run_id}  pass {s.get('iteration', '?')}"
        lines = [head + (f"  drops {s['dropped']}" if s.get("dropped") else "")
                 + (f"  WARNING {skew_text(view.clock_skew)}" if view.clock_skew is not None else "")]
        shown = sorted(view.summaries)[-TABLE_ROWS:]
        widest = max((len(view.summaries[i].get("max_abs_error") or []) for i in shown), default=0)
        names = view.joint_names(len(view.live[2]) if view.live is not None else widest)
        if view.descriptor is not None:
            lines.append("  " + joints_line(view.descriptor))
        if view.live is not None:
            it, t, e = view.live
            lines.append(f"  live: pass {it} t = {t if t is not None else math.nan:7.3f} s   e = "
                         + " ".join(f"{n} {x if x is not None else math.nan:+.2e}" for n, x in zip(names, e)))
        lines.append("  " + header(names))
        lines += ["  " + row(i, view.summaries[i], names) for i in shown]
        done = [view.summaries[i] for i in sorted(view.summaries) if view.summaries[i].get("status") == "completed"]
        peaks = [max((x for x in s.get("max_abs_error") or [] if x is not None), default=0.0) for s in done]
        if peaks:
            lines.append(f"  trend of max_j max|e_j| (log): {sparkline(peaks)}  {peaks[0]:.2e} -> {peaks[-1]:.2e}")
        lines += ["  " + a for a in view.alerts[-5:]]
        if rows is not None and n > 0 and used + len(lines) + 1 + 2 > rows:  # this block, then "+N more"
            blocks.append(f"+{len(state.views) - n} more arms (monitor --fleet shows one line each)")
            break
        blocks.append("\n".join(lines))
        used += len(lines) + 1
    return "\n\n".join(blocks) + "\n"


def terminal_size(out: TextIO | None) -> os.terminal_size | None:
    """The size of the terminal ``out`` writes to (COLUMNS in the environment may be another's);
    None when it is none (a pipe, a StringIO)."""
    try:
        return os.get_terminal_size(out.fileno()) if out is not None else shutil.get_terminal_size()
    except (OSError, AttributeError, ValueError):
        return None


# -- Zenoh side -------------------------------------------------------------------------------


def _decode(kind: str, payload: bytes, key: object) -> Any:
    if len(payload) > (MAX_SAMPLES if kind == "samples" else MAX_JSON):
        raise TelemetryError(f"{kind} message on {key} of {len(payload)} bytes is larger than any the robots send")
    if kind == "samples":
        return decode_samples(payload)
    if kind == "run":
        return decode_run(payload)
    return decode_json(payload, f"{kind} message on {key}")


def _order(attachment: bytes | None) -> tuple[str | None, int | None]:
    found = decode_order(attachment) if attachment is not None else None
    return found if found is not None else (None, None)


def _failed(kind: str, exc: Exception) -> Event:
    return Event("error", "", "", str(exc) if isinstance(exc, TelemetryError) else f"undecodable {kind} message: "
                 f"{type(exc).__name__}: {exc}")


@dataclass(frozen=True, slots=True)
class Received:
    """A live message as Zenoh handed it over, decoded only when taken from the inbox (``event``):
    what a flood makes the inbox drop costs no decoding."""

    kind: str
    key: str
    payload: bytes
    attachment: bytes | None
    received: float  # this machine's clock when it came (Unix s)

    def event(self) -> Event:
        """The decoded event, or an error event saying what was wrong with it."""
        try:
            robot, arm, _ = split_key(self.key)
            origin = Origin(True, *_order(self.attachment), self.received)
            return Event(self.kind, robot, arm, _decode(self.kind, self.payload, self.key), origin)
        except Exception as exc:  # noqa: BLE001 - whatever a peer sends, it is reported and the watcher goes on
            return _failed(self.kind, exc)


def _events_from(kind: str, put: Callable[[Event | Received, int], None]) -> Callable[[zenoh.Sample], None]:
    """A Zenoh callback that hands the message over undecoded (with its payload's size, the
    inbox's weight); it runs in a Zenoh thread and does the same small work for every message."""

    def callback(sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            if kind == "alive":
                robot, arm, _ = split_key(key)
                put(Event("alive", robot, arm, sample.kind == zenoh.SampleKind.PUT, Origin(True)), 0)
                return
            payload = sample.payload.to_bytes()
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            put(Received(kind, key, payload, attachment, time.time()), len(payload))
        except Exception as exc:  # noqa: BLE001 - whatever a peer sends, this thread reports it and goes on
            put(_failed(kind, exc), 0)

    return callback


def _replied(kind: str, robot: str, arm: str, reply: zenoh.Reply, what: str) -> Event:
    """A reply to a query as an event of ``kind`` (not live: ordering.py), or an error event."""
    try:
        if reply.ok is None:
            return Event("error", robot, arm, reply.err.payload.to_string())
        payload = reply.ok.payload.to_bytes()
        attachment = reply.ok.attachment.to_bytes() if reply.ok.attachment is not None else None
        return Event(kind, robot, arm, _decode(kind, payload, reply.ok.key_expr), Origin(False, *_order(attachment)))
    except (TelemetryError, UnicodeDecodeError) as exc:
        return Event("error", robot, arm, f"{what}: {exc}")


def run_events(session: zenoh.Session, robot: str, arm: str, run_id: int, timeout: float) -> list[Event]:
    """Run ``run_id``'s ``run`` message (its descriptor) from whoever answers ``run/<r>``."""
    return [_replied("run", robot, arm, reply, "run reply")
            for reply in session.get(f"{arm_prefix(robot, arm)}/run/{run_id}", timeout=timeout)]


def _newest_passes(replies: list[Event]) -> list[Event]:
    """The PASS_WINDOW newest passes among a run's replies (a storage may hold thousands), kept
    with a heap as they come: memory bounded by the window, not by what the peers hold."""
    kept: list[tuple[int, int, Event]] = []
    for n, event in enumerate(replies):
        data = event[3]
        summary = data.get("summary") if isinstance(data, dict) else None
        i = summary.get("iteration") if isinstance(summary, dict) else None
        item = (i if isinstance(i, int) and not isinstance(i, bool) else -1, n, event)
        if len(kept) < PASS_WINDOW:
            heapq.heappush(kept, item)
        else:
            heapq.heappushpop(kept, item)
    return [event for _, _, event in sorted(kept)]


def history(session: zenoh.Session, base: str, timeout: float) -> list[Event]:
    """The current status of each arm under ``base`` (wildcards allowed) and its current run's
    descriptor, newest PASS_WINDOW summaries and ALERT_LINES alerts, from whoever answers: the
    arm's own queryables, its history server, or a router's storage (which may also hold the last
    status of a robot that is off). Replies of the same pass from several of them are dropped by
    MonitorState as duplicates; replies are never taken for live data (ordering.py)."""
    events: list[Event] = []
    for reply in session.get(f"{base}/status", timeout=timeout):
        if reply.ok is None:
            continue
        try:
            robot, arm, _ = split_key(str(reply.ok.key_expr))
        except TelemetryError as exc:
            events.append(Event("error", "", "", f"status reply: {exc}"))
            continue
        event = _replied("status", robot, arm, reply, "status reply")
        if len(events) < MAX_ARMS:
            events.append(event)
    for _, robot, arm, status in list(events):
        if not isinstance(status, dict) or not isinstance(status.get("run_id"), int):
            continue
        events += run_events(session, robot, arm, status["run_id"], timeout)
        prefix = f"{arm_prefix(robot, arm)}/run/{status['run_id']}"
        passes: list[Event] = []
        alerts: deque[Event] = deque(maxlen=ALERT_LINES)
        for kind, kept in (("iteration", passes), ("alert", alerts)):
            for reply in session.get(f"{prefix}/{kind}/*", timeout=timeout,
                                     consolidation=zenoh.ConsolidationMode.NONE):
                kept.append(_replied(kind, robot, arm, reply, "history reply"))
                if len(passes) > 4 * PASS_WINDOW:
                    passes[:] = _newest_passes(passes)
        events += _newest_passes(passes) + list(alerts)
    return events


ASKS_PER_CATCH_UP = 4  # queries one catch_up makes at most (each may wait up to the timeout)


class Feed:
    """Arms' telemetry under ``robot``/``arm`` (wildcards allowed) as decoded events applied to
    ``state``: subscribed first, then caught up from history once at start (arms that are off
    but stored somewhere) and again whenever an arm's ``alive`` token appears (a robot that
    starts or restarts later), so nothing between history and live data is lost. A run is named
    by its ``run/<r>`` message, live when it starts; an arm whose current run came without one
    (a monitor that joined later) asks for it. Zenoh's threads only enqueue, into a bounded
    drop-oldest ``inbox`` (its losses in ``state.dropped``); history replies wait in a
    ``backlog`` of their own, bounded by what ``history`` keeps, and go first. ``next`` (or
    ``take``, ``apply``, ``catch_up``) applies in the caller's thread. ``close`` undeclares."""

    def __init__(self, session: zenoh.Session, robot: str = "*", arm: str = "*", timeout: float = 3.0,
                 samples: bool = True, inbox: Inbox[Event | Received] | None = None) -> None:
        self.session, self.base, self.timeout = session, arm_prefix(robot, arm), timeout
        self.state = MonitorState()
        self.inbox: Inbox[Event | Received] = inbox if inbox is not None else Inbox()
        self.backlog: deque[Event] = deque()
        self._came_up: deque[tuple[str, str]] = deque(maxlen=ASKS_PER_CATCH_UP * 16)
        self._undescribed: deque[tuple[str, str, int]] = deque(maxlen=ASKS_PER_CATCH_UP * 16)
        self._asked: OrderedDict[tuple[str, str, int], None] = OrderedDict()  # runs asked for, newest last
        kinds = ("status", "iteration", "alert", "run/*", "samples") if samples else ("status", "iteration", "alert",
                                                                                      "run/*")
        self._subscribers = [session.declare_subscriber(f"{self.base}/{kind}",
                                                        _events_from(kind.removesuffix("/*"), self.inbox.put))
                             for kind in kinds]
        self._subscribers.append(session.liveliness().declare_subscriber(
            f"{self.base}/alive", _events_from("alive", self.inbox.put), history=True))
        self.backlog.extend(history(session, self.base, timeout))

    def next(self, wait: float | None) -> tuple[Event | None, list[str]]:
        """The next event (None if none came within ``wait`` s), applied, and its lines."""
        event = self.take(wait)
        if event is None:
            return None, []
        lines = self.apply(event)
        self.catch_up()
        return event, lines

    def take(self, wait: float | None) -> Event | None:
        """The next event: history replies first, then the inbox's oldest."""
        if self.backlog:
            return self.backlog.popleft()
        item = self.inbox.get(wait)
        self.state.dropped = self.inbox.dropped
        return item.event() if isinstance(item, Received) else item

    def apply(self, event: Event) -> list[str]:
        """Apply ``event`` to ``state``; an arm that came up is caught up by the next catch_up
        (subscribed already, so nothing between its history and live data is lost)."""
        kind, robot_name, arm_name, data = event
        if kind == "alive" and data and self.state.views.get((printable(robot_name), printable(arm_name)),
                                                             ArmView("", "")).alive is not True:
            self._came_up.append((robot_name, arm_name))
        lines = self.state.apply(event)
        view = self.state.views.get((printable(robot_name), printable(arm_name)))
        if view is not None and view.run_id is not None and view.descriptor is None:
            wanted = (robot_name, arm_name, view.run_id)
            if wanted not in self._asked:
                self._asked[wanted] = None
                if len(self._asked) > MAX_ARMS * 4:
                    self._asked.popitem(last=False)
                self._undescribed.append(wanted)
        return lines

    def catch_up(self) -> None:
        """Ask the history of arms that came up, and the descriptor of runs seen without one, at
        most ASKS_PER_CATCH_UP of them a call (each blocks up to ``timeout``: call it outside any
        lock a reader of ``state`` takes); under a flood of new names the oldest asks are dropped."""
        for _ in range(ASKS_PER_CATCH_UP):
            if self._came_up:
                self.backlog.extend(history(self.session, arm_prefix(*self._came_up.popleft()), self.timeout))
            elif self._undescribed:
                self.backlog.extend(run_events(self.session, *self._undescribed.popleft(), self.timeout))
            else:
                return

    def close(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()


class Losses:
    """On a pipe, a line when the watcher's own losses grew, at most once per REPORT_EVERY s."""

    REPORT_EVERY = 1.0

    def __init__(self) -> None:
        self.said, self.when = (0, 0), 0.0

    def lines(self, state: MonitorState) -> list[str]:
        now, counts = time.monotonic(), (state.dropped, state.forgotten)
        if counts == self.said or now - self.when < self.REPORT_EVERY:
            return []
        self.said, self.when = counts, now
        return [f"warning: {dropped_text(state)} so far (more came than this monitor could apply)"]


def monitor(session: zenoh.Session, robot: str, arm: str, out: TextIO, duration: float | None = None,
            screen: bool | None = None, timeout: float = 3.0, fleet: bool = False) -> MonitorState:
    """Follow the arms matching ``robot``/``arm`` (wildcards allowed) until ``duration`` s pass
    (None: until Ctrl-C); ``screen`` redraws (default: when ``out`` is a terminal), one block per
    arm or, with ``fleet``, one line per arm with alerts first."""
    screen = out.isatty() if screen is None else screen

    def draw(state: MonitorState) -> str:
        size = terminal_size(out)
        return render(state, size.lines if size is not None else None)

    if fleet:
        from railc_hil.telemetry.fleet_monitor import render_fleet  # imported here: it imports this module

        def draw(state: MonitorState) -> str:  # noqa: F811 - the fleet's screen instead
            return render_fleet(state, out)

    feed = Feed(session, robot, arm, timeout)
    if not screen:
        print(f"following {feed.base}", file=out, flush=True)
    end = None if duration is None else time.monotonic() + duration
    drawn, losses = 0.0, Losses()
    try:
        while end is None or time.monotonic() < end:
            wait = REDRAW if end is None else max(0.0, min(REDRAW, end - time.monotonic()))
            _, lines = feed.next(wait)
            if screen and time.monotonic() - drawn >= REDRAW:  # at most 4 redraws a second, however much comes
                out.write("\033[H\033[2J" + draw(feed.state))
                out.flush()
                drawn = time.monotonic()
            elif not screen and (lines := lines + losses.lines(feed.state)):
                print("\n".join(lines), file=out, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        feed.close()
    return feed.state


def fetch_profile(session: zenoh.Session, robot: str, arm: str, run: int | None = None,
                  iteration: int | None = None, timeout: float = 5.0) -> StoredProfile:
    """A stored profile from the arm's history queryable: the newest, a run's newest, or one
    pass's, as the session committed it (the learning gain included); its checksum verified."""
    base = f"{arm_prefix(robot, arm)}/history"
    if iteration is not None:
        if run is None:
            raise TelemetryError("fetch-profile: --iteration needs --run")
        selector = f"{base}/run/{run}/profile/{iteration}"
    else:
        selector = f"{base}/latest/profile" + (f"?run={run}" if run is not None else "")
    errors = []
    for reply in session.get(selector, timeout=timeout):
        if reply.ok is not None:
            attachment = reply.ok.attachment
            profile, _ = decode_profile(reply.ok.payload.to_bytes(),
                                        None if attachment is None else attachment.to_bytes())
            return profile
        try:
            errors.append(str(decode_json(reply.err.payload.to_bytes(), "error reply")["error"]))
        except (TelemetryError, KeyError, TypeError):
            errors.append(reply.err.payload.to_string())
    if errors:
        raise TelemetryError(f"{selector}: " + "; ".join(errors))
    raise TelemetryError(f"no reply to {selector} (waited up to {timeout:g} s): is railc-hil running there with "
                         "telemetry enabled, and are --robot / --arm right?")


# -- commands (their arguments: railc_hil/telemetry/commands.py) ------------------------------


def open_waiting(connect: str | None, zenoh_config: Path | None, until: float | None) -> zenoh.Session | None:
    """A session to the robot, retried until it is reachable (None if ``until`` passes first);
    a bad Zenoh file is an error at once."""
    subscriber_config(connect, zenoh_config)
    said = False
    while True:
        try:
            return open_subscriber(connect, zenoh_config)
        except Unreachable as exc:
            if not said:
                print(f"waiting: {exc}", file=sys.stderr, flush=True)
                said = True
            if until is not None and time.monotonic() >= until:
                return None
            time.sleep(0.5 if until is None else max(0.0, min(0.5, until - time.monotonic())))


def cmd_monitor(args: argparse.Namespace) -> int:
    until = None if args.duration is None else time.monotonic() + args.duration
    try:
        session = open_waiting(args.connect, args.zenoh_config, until)
    except KeyboardInterrupt:
        return 0
    if session is None:
        return 0
    try:
        left = None if until is None else max(0.0, until - time.monotonic())
        monitor(session, args.robot, args.arm, sys.stdout, left, fleet=args.fleet)
    finally:
        session.close()
    return 0


def cmd_fetch_profile(args: argparse.Namespace) -> int:
    session = open_subscriber(args.connect, args.zenoh_config)
    try:
        profile = fetch_profile(session, args.robot, args.arm, args.run, args.iteration, args.timeout)
    finally:
        session.close()
    write_profile(args.output, profile)
    n, axes = profile.feedforward.shape
    print(f"{args.output}: profile of run {profile.run_id} iteration {profile.iteration} ({n} samples x {axes} axes,"
          f" Ts {profile.sample_time:g} s), for run --profile under a config of that Ts and {n} samples per pass (the "
          "robot's)")
    return 0
