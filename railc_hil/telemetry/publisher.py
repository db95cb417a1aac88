"""Zenoh telemetry: one arm's status, pass summaries, learned profiles and live samples, and a
history queryable served from the SQLite store. Wire formats: docs/telemetry.md.

The control loop never waits on the network. The session's hooks only append to bounded
queues that drop their oldest entry when full (and count it); a publisher thread of its own
encodes and puts. Zenoh puts release the GIL, so even a put held up by a subscriber that stopped
reading (congestion control BLOCK, until Zenoh closes that link) costs the loop nothing.

Publish-only: nothing received over Zenoh reaches the loop. The queryables answer from the
store and from the last status sent, and never write.
"""

from __future__ import annotations

import json
import logging
import math
import re
import sqlite3
import struct
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from railc_hil.control.laws import LearningLaw
from railc_hil.data.checksum import array_checksum
from railc_hil.data.descriptor import DescriptorError, RunDescriptor
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.profile_file import FORMAT as PROFILE_FORMAT
from railc_hil.data.signals import PassSignals
from railc_hil.data.states import LoopState
from railc_hil.data.store import RunInfo, Store, StoredProfile, StoreError
from railc_hil.runtime.session import SessionHooks
from railc_hil.telemetry.alerts import Alert
from railc_hil.telemetry.errors import TelemetryError, Unreachable
from railc_hil.telemetry.history_limits import MAX_REPLY_BYTES, LimitExceeded, ReplyBudget, bounded
from railc_hil.telemetry.off import TelemetryOff as TelemetryOff  # re-exported: start_telemetry's other result
from railc_hil.telemetry.settings import TelemetryConfig, TelemetrySection

log = logging.getLogger(__name__)

ROOT = "railc/@v1"  # '@v1' is a verbatim chunk: 'railc/**' does not match it, 'railc/@v1/**' does
LOCAL_ENDPOINT = "tcp/127.0.0.1:7447"
# The built-in Zenoh config when telemetry.zenoh_config is unset; configs/zenoh-local.json5 is
# the same as a file (tests/test_telemetry.py keeps them equal).
LOCAL_ZENOH_CONFIG = (
    '{mode: "peer", scouting: {multicast: {enabled: false}}, '
    f'listen: {{endpoints: ["{LOCAL_ENDPOINT}"]}}, connect: {{endpoints: []}}, '
    "transport: {link: {tx: {queue: {congestion_control: {block: {wait_before_close: 1000000}}}}}}}"
)
STATES = tuple(LoopState)
PROFILE_ENCODING = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(PROFILE_FORMAT)
SAMPLES_SCHEMA = "railc-hil-samples/1"
SAMPLES_ENCODING = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(SAMPLES_SCHEMA)
JSON = zenoh.Encoding.APPLICATION_JSON
SAMPLES_HEADER = struct.Struct("<IIII")  # run_id, iteration, n_axes, count
FLUSH_INTERVAL = 0.02  # s: how often the publisher thread sends the samples queued meanwhile
MAX_PROFILES_PER_QUERY = 64  # ~150 kB each at 1 kHz: a wider query is refused with a hint
ALERTS_KEPT = 256  # newest alerts the robot answers run/<r>/alert/* with (a router's storage keeps all)


def arm_prefix(robot: str, arm: str) -> str:
    return f"{ROOT}/{robot}/{arm}"


def pass_key(prefix: str, kind: str, run_id: int, iteration: int) -> str:
    """The per-pass key of a summary (``kind`` "iteration") or a profile ("profile"):
    ``<prefix>/run/<run>/<kind>/<i>``. One key per pass, so a Zenoh storage (which keeps the
    latest value per key) keeps every pass, and answers the same selectors as the history."""
    return f"{prefix}/run/{run_id}/{kind}/{iteration}"


def zenoh_message(exc: BaseException) -> str:
    """A ZError's text without the Rust source location Zenoh appends (' at /root/.cargo/...')."""
    return re.sub(r" at /\S+:\d+\.?", "", str(exc)).strip()


# -- encodings ------------------------------------------------------------------------------


def _finite(value: Any) -> Any:
    """JSON that every parser reads: NaN and infinities become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def encode_json(value: Any) -> bytes:
    return json.dumps(_finite(value), separators=(",", ":"), allow_nan=False).encode()


def decode_json(payload: bytes, what: str) -> Any:
    try:
        return json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TelemetryError(f"{what}: not JSON ({exc})") from exc


def run_payload(run: RunInfo, store: str | None = None) -> bytes:
    """The ``run/<r>`` message, identical live (when the run starts) and from history: the run's
    info with its descriptor (its joints and their units, the law, the model) and the store's UUID."""
    return encode_json({**run.to_json(), "store": store})


def decode_run(payload: bytes) -> tuple[int, RunDescriptor, str | None]:
    """(run id, descriptor, store UUID) of a ``run/<r>`` message; TelemetryError if it is not one."""
    data = decode_json(payload, "run message")
    try:
        store = data.get("store")
        return int(data["id"]), RunDescriptor.from_json(data["descriptor"]), store if isinstance(store, str) else None
    except (AttributeError, KeyError, TypeError, ValueError, DescriptorError) as exc:
        raise TelemetryError(f"run message is malformed: {exc}") from exc


def iteration_payload(run_id: int, summary: IterationSummary, store: str | None = None) -> bytes:
    """The ``iteration`` message, identical live and from history: {"run_id", "store", "summary"}
    (``store``: the store's UUID, so runs of two stores never mix)."""
    return encode_json({"run_id": run_id, "store": store, "summary": summary.to_json()})


def status_payload(state: str, run_id: int | None, iteration: int, reason: str | None, dropped: int,
                   wall_time: float, store: str | None = None) -> bytes:
    return encode_json({"state": state, "run_id": run_id, "store": store, "iteration": iteration, "reason": reason,
                        "dropped": dropped, "time": wall_time})


def order_attachment(session: str, seq: int) -> bytes:
    """The attachment of every live message but the profile (whose attachment is its metadata,
    byte-identical to the history's): the publishing session's id and the message's number in it
    (0, 1, 2, ... across the kinds that carry it, in the order they were put). Watchers order by
    these, never by the robot's clock (docs/fleet.md, *Ordering*); payloads stay byte-identical
    to the history's."""
    return encode_json({"session": session, "seq": seq})


def decode_order(attachment: bytes | None) -> tuple[str, int] | None:
    """(session, seq) of a message's attachment (order_attachment's); None when it carries none
    (a publisher from before them, a history server's reply, a storage that keeps no attachments)."""
    if not attachment or len(attachment) > 64 * 1024:
        return None
    try:
        data = json.loads(attachment)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict):
        return None
    session, seq = data.get("session"), data.get("seq")
    if not isinstance(session, str) or not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < 2**63:
        return None
    return session[:64], seq


def alert_payload(alert: Alert, store: str | None) -> bytes:
    """The ``alert`` message: the alert's JSON (railc_hil/telemetry/alerts.py) and the store's UUID."""
    return encode_json({**alert.to_json(), "store": store})


def profile_message(profile: StoredProfile, descriptor: RunDescriptor, store: str | None = None
                    ) -> tuple[bytes, bytes]:
    """(payload, attachment): the raw little-endian float64 bytes of H in C order, and JSON
    metadata with what a reader needs to rebuild and verify it, the learning gain the next pass
    starts with and the run's descriptor (H's columns are its joints, in the command's units)."""
    ff = np.ascontiguousarray(profile.feedforward, dtype="<f8")
    meta = {
        "format": PROFILE_FORMAT,
        "run_id": profile.run_id,
        "iteration": profile.iteration,
        "dtype": ff.dtype.str,
        "shape": list(ff.shape),
        "order": "C",
        "sample_time": profile.sample_time,
        "kp": [float(x) for x in profile.kp],
        "kd": [float(x) for x in profile.kd],
        "learning_gain": profile.learning_gain,
        "sha256": array_checksum(ff),
        "descriptor": descriptor.to_json(),
        "store": store,
    }
    return ff.tobytes(), encode_json(meta)


def decode_profile(payload: bytes, attachment: bytes | None) -> tuple[StoredProfile, RunDescriptor | None]:
    """The profile of a ``profile`` message or history reply, its checksum verified, with its
    run's descriptor (None from a publisher that sends none)."""
    if attachment is None:
        raise TelemetryError("profile message has no attachment (its dtype, shape and checksum)")
    meta = decode_json(attachment, "profile attachment")
    try:
        if meta["format"] != PROFILE_FORMAT:
            raise TelemetryError(f"profile format is {meta['format']!r}, expected {PROFILE_FORMAT!r}")
        dtype, shape = np.dtype(meta["dtype"]), tuple(int(x) for x in meta["shape"])
        array = np.frombuffer(payload, dtype=dtype).reshape(shape)
        gain = meta.get("learning_gain")
        profile = StoredProfile(int(meta["run_id"]), int(meta["iteration"]), tuple(meta["kp"]), tuple(meta["kd"]),
                                float(meta["sample_time"]), array.copy(), None if gain is None else float(gain))
        expected = meta["sha256"]
        descriptor = RunDescriptor.from_json(meta["descriptor"]) if meta.get("descriptor") is not None else None
    except (KeyError, TypeError, ValueError, DescriptorError) as exc:
        raise TelemetryError(f"profile message is malformed: {exc!r}") from exc
    if array_checksum(profile.feedforward) != expected:
        raise TelemetryError(f"profile of run {profile.run_id} iteration {profile.iteration} fails its checksum")
    if descriptor is not None and descriptor.n_joints != array.shape[1]:
        raise TelemetryError(f"profile of run {profile.run_id}: {array.shape[1]} columns, its descriptor "
                             f"{descriptor.n_joints} joints")
    return profile, descriptor


def samples_dtype(n_axes: int) -> np.dtype:
    """One live-sample record: tick, time, then q, qdot, e, u with one float64 per axis."""
    return np.dtype([("k", "<u8"), ("t", "<f8"), ("q", "<f8", (n_axes,)), ("qdot", "<f8", (n_axes,)),
                     ("e", "<f8", (n_axes,)), ("u", "<f8", (n_axes,))])


def samples_payload(run_id: int, iteration: int, rows: Sequence[tuple]) -> bytes:
    """A batch of queued samples (k, t, q, qdot, e, u) of one pass, after a 16-byte header."""
    n = len(rows[0][2])
    record = struct.Struct(f"<Qd{4 * n}d")
    body = b"".join(record.pack(k, t, *q, *v, *e, *u) for k, t, q, v, e, u in rows)
    return SAMPLES_HEADER.pack(run_id, iteration, n, len(rows)) + body


def decode_samples(payload: bytes) -> tuple[int, int, np.ndarray]:
    """(run_id, iteration, records) of a ``samples`` message; records has samples_dtype fields."""
    if len(payload) < SAMPLES_HEADER.size:
        raise TelemetryError(f"samples message of {len(payload)} bytes is shorter than its header")
    run_id, iteration, n, count = SAMPLES_HEADER.unpack_from(payload)
    dtype = samples_dtype(n)
    if len(payload) != SAMPLES_HEADER.size + count * dtype.itemsize:
        raise TelemetryError(f"samples message: {len(payload)} bytes do not hold {count} records of {n} axes")
    return run_id, iteration, np.frombuffer(payload, dtype=dtype, offset=SAMPLES_HEADER.size, count=count)


# -- the queue between the loop and the publisher thread --------------------------------------


class DropOldestQueue:
    """Bounded FIFO for one producer thread and one consumer thread that never makes the
    producer wait: appending to a full queue drops its oldest item and counts it.

    deque append / popleft are atomic under the GIL, so there is no lock the loop could wait
    on. The drop count may be one too high when the consumer pops from a full queue between
    the producer's length check and its append (only ever in a queue that was full)."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"queue size must be >= 1, got {size}")
        self._items: deque = deque(maxlen=size)
        self.size = size
        self.dropped = 0  # written by the producer only

    def put(self, item: object) -> None:
        if len(self._items) == self.size:
            self.dropped += 1
        self._items.append(item)

    def pop(self) -> Any | None:
        try:
            return self._items.popleft()
        except IndexError:
            return None

    def __len__(self) -> int:
        return len(self._items)


# -- the session's hooks ---------------------------------------------------------------------


class SampleTap:
    """The loop's ``on_sample`` (railc_hil.runtime.loop.SampleHook): every ``every``-th tick, one append.
    The loop's values are kept as they are (it never changes them after the tick)."""

    def __init__(self, queue: DropOldestQueue, every: int, run_id: int) -> None:
        self.queue, self.every, self.run_id = queue, every, run_id
        self.iteration = 0  # set by the status hook when a pass starts

    def __call__(self, k: int, t: float, q: Sequence[float], qdot: Sequence[float], e: Sequence[float],
                 u: Sequence[float]) -> None:
        self.queue.put((self.run_id, self.iteration, k, t, q, qdot, e, u))


def sample_every(sample_rate: float, sample_time: float) -> int:
    """Ticks between live samples for ``sample_rate`` Hz at ``sample_time`` s; 0 for none."""
    return max(1, round(1.0 / (sample_rate * sample_time))) if sample_rate > 0 else 0


# -- history ---------------------------------------------------------------------------------


class HistoryQueryError(ValueError):
    """A history query this server cannot answer; the querier gets the message as an error reply."""


def _int_parameter(parameters: zenoh.Parameters, name: str) -> int | None:
    text = parameters.get(name)
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        raise HistoryQueryError(f"parameter {name}: expected an integer, got {text!r}") from None


Reply = tuple[str, bytes, zenoh.Encoding, bytes | None]


def _reply_size(reply: Reply) -> int:
    key, payload, _, attachment = reply
    return len(key) + len(payload) + len(attachment or b"")


class HistoryServer:
    """A queryable on what the store holds, as keys a late joiner can ask for, under ``base``
    (``<prefix>/history``, or ``<prefix>`` itself for the per-pass keys the publisher puts):

        <base>/run/<run>                      run info (JSON)
        <base>/run/<run>/iteration/<i>        the pass summary, as the live ``iteration`` message
        <base>/run/<run>/profile/<i>          the profile learned from pass i, as ``profile``
        <base>/latest/profile[?run=R]         the newest stored profile (of run R); only if ``latest``

    Wildcards select several; ``?from=A;to=B`` limits iterations and profiles to A <= i <= B.
    The store is opened read-only per query (the store's one way in for readers: identified
    first, SQLite's mode=ro, so SQLite's data_version does not move for a query and a missing
    file is an error, never created) in the replying thread (sqlite3 connections stay in theirs)
    and read in one snapshot."""

    def __init__(self, store_path: Path, base: str, *, latest: bool = True, budget: ReplyBudget | None = None) -> None:
        self.store_path, self.base, self.latest_key = Path(store_path), base, latest
        # bounded in size per query and in rate overall (railc_hil/telemetry/history_limits.py)
        self.budget, self.max_reply_bytes = budget or ReplyBudget(), MAX_REPLY_BYTES

    def __call__(self, query: zenoh.Query) -> None:
        try:
            self.budget.admit()
            with Store(self.store_path, read_only=True) as store, store.snapshot():
                replies = bounded(self.replies(store, query.key_expr, query.parameters), _reply_size,
                                  self.max_reply_bytes)
            self.budget.spend(sum(map(_reply_size, replies)))
        except (HistoryQueryError, LimitExceeded, StoreError, sqlite3.Error) as exc:
            query.reply_err(encode_json({"error": str(exc)}))
            return
        except Exception as exc:  # a bug here must not leave the querier waiting for its timeout
            log.exception("telemetry: history query %s failed", query.selector)
            query.reply_err(encode_json({"error": f"internal error: {exc!r}"}))
            return
        if not replies and "*" not in str(query.key_expr):  # one named entry: say it is not there
            query.reply_err(encode_json({"error": f"{self.store_path}: nothing stored under {query.key_expr}"}))
        for key, payload, encoding, attachment in replies:
            query.reply(key, payload, encoding=encoding, attachment=attachment)

    def replies(self, store: Store, wanted: zenoh.KeyExpr, parameters: zenoh.Parameters) -> Iterator[Reply]:
        lo, hi = _int_parameter(parameters, "from"), _int_parameter(parameters, "to")

        def in_range(i: int) -> bool:
            return (lo is None or i >= lo) and (hi is None or i <= hi)

        profiles: list[tuple[str, int, int]] = []
        descriptors = {}
        for run in store.runs():
            descriptors[run.id] = run.descriptor
            run_key = f"{self.base}/run/{run.id}"
            if wanted.intersects(run_key):
                yield run_key, run_payload(run, store.uuid), JSON, None
            want_iterations = wanted.intersects(f"{run_key}/iteration/*")
            want_profiles = wanted.intersects(f"{run_key}/profile/*")
            if not (want_iterations or want_profiles):
                continue
            for summary in store.summaries(run.id):
                i = summary.iteration
                if not in_range(i):
                    continue
                if want_iterations and wanted.intersects(key := f"{run_key}/iteration/{i}"):
                    yield key, iteration_payload(run.id, summary, store.uuid), JSON, None
                if want_profiles and summary.status == "completed" and wanted.intersects(
                        key := f"{run_key}/profile/{i}"):
                    profiles.append((key, run.id, i))
        if len(profiles) > MAX_PROFILES_PER_QUERY:
            raise HistoryQueryError(
                f"the query matches {len(profiles)} profiles, more than {MAX_PROFILES_PER_QUERY}: name a run and"
                " an iteration (history/run/<run>/profile/<i>), limit them with ?from=;to=, or ask for"
                " history/latest/profile"
            )
        for key, run_id, i in profiles:
            payload, attachment = profile_message(store.profile(run_id, i), descriptors[run_id], store.uuid)
            yield key, payload, PROFILE_ENCODING, attachment
        latest = f"{self.base}/latest/profile"
        if self.latest_key and wanted.intersects(latest):
            profile = self.latest(store, _int_parameter(parameters, "run"))
            payload, attachment = profile_message(profile, store.run_info(profile.run_id).descriptor, store.uuid)
            yield latest, payload, PROFILE_ENCODING, attachment

    @staticmethod
    def latest(store: Store, run_id: int | None) -> StoredProfile:
        if run_id is not None:
            return store.profile(run_id)
        for run in reversed(store.runs()):
            try:
                return store.profile(run.id)
            except StoreError:
                continue
        raise HistoryQueryError(f"{store.path}: no run has a stored profile yet")


def declare_history(session: zenoh.Session, prefix: str, store_path: Path) -> list[zenoh.Queryable]:
    """The two history queryables of one arm: ``<prefix>/history/**`` and ``<prefix>/run/**``
    (the per-pass keys, as a router's storage has them), sharing one reply budget. Keep the
    returned handles."""
    budget = ReplyBudget()
    return [session.declare_queryable(f"{prefix}/history/**", HistoryServer(
                store_path, f"{prefix}/history", budget=budget)),
            session.declare_queryable(f"{prefix}/run/**", HistoryServer(
                store_path, prefix, latest=False, budget=budget))]


# -- the publisher ---------------------------------------------------------------------------


class Telemetry:
    """One arm's telemetry on an open Zenoh session; ``close`` (or ``with``) ends it."""

    def __init__(self, session: zenoh.Session, section: TelemetrySection, store_path: Path | None) -> None:
        self.session, self.section = session, section
        self.prefix = arm_prefix(section.robot, section.arm)
        self.events = DropOldestQueue(section.queue_size)  # status, iteration, profile, alert
        self.samples = DropOldestQueue(section.queue_size)
        self._wake = threading.Event()
        self._stopping = False
        self._closed = False
        self._last_status: tuple | None = None
        self.store: str | None = None  # the UUID of the store of the run being published (session_hooks)
        # the last status sent and its attachment, replaced as one (the status queryable reads it)
        self._status_reply: tuple[bytes, bytes | None] = (status_payload("idle", None, 0, None, 0, time.time()), None)
        self.session_id = uuid.uuid4().hex  # this session's messages are numbered from 0 (order_attachment)
        self._seq = 0  # the next message's number; written by the publisher thread only
        self._failures: set[str] = set()
        self._alerts: deque[tuple[str, bytes]] = deque(maxlen=ALERTS_KEPT)  # (per-alert key, payload) sent
        self._alert_counts: dict[int, int] = {}  # per run: alerts queued so far, the next one's number
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK}
        self._publishers = {
            "status": session.declare_publisher(f"{self.prefix}/status", encoding=JSON, **reliable),
            "iteration": session.declare_publisher(f"{self.prefix}/iteration", encoding=JSON, **reliable),
            "profile": session.declare_publisher(f"{self.prefix}/profile", encoding=PROFILE_ENCODING, **reliable),
            "alert": session.declare_publisher(f"{self.prefix}/alert", encoding=JSON, **reliable),
            "samples": session.declare_publisher(f"{self.prefix}/samples", encoding=SAMPLES_ENCODING,
                                                 congestion_control=zenoh.CongestionControl.DROP,
                                                 priority=zenoh.Priority.DATA_LOW),
        }
        self._declared: list = [  # kept: a dropped liveliness token would be withdrawn
            session.declare_queryable(f"{self.prefix}/status", self._reply_status),
            session.declare_queryable(f"{self.prefix}/run/*/alert/*", self._reply_alerts),
            session.liveliness().declare_token(f"{self.prefix}/alive"),
        ]
        if store_path is not None:
            self._declared += declare_history(session, self.prefix, store_path)
        self._thread = threading.Thread(target=self._run, name="railc-telemetry", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """Messages dropped because a queue was full (the publisher could not keep up)."""
        return self.events.dropped + self.samples.dropped

    @property
    def subscribed(self) -> bool:
        """Whether a subscriber matches the ``iteration`` key now (tests and benchmarks wait for one)."""
        return self._publishers["iteration"].matching_status

    # -- producer side: the session thread ------------------------------------------------------

    def session_hooks(self, run: RunInfo, law: LearningLaw, store: str | None = None) -> SessionHooks:
        """Hooks for one run of the store with UUID ``store``, which is announced first (``run/<r>``,
        with its descriptor): a status on each change, the summary after each pass and the profile
        the session committed after a completed one, live samples at telemetry.sample_rate. Every
        message but the samples carries ``store``."""
        self.store = store
        run_id, descriptor = run.id, run.descriptor
        every = sample_every(self.section.sample_rate, descriptor.sample_time)
        tap = SampleTap(self.samples, every, run_id) if every else None

        def on_status(state: str, iteration: int, reason: str | None) -> None:
            if tap is not None:
                tap.iteration = iteration
            self.status(state, run_id, iteration, reason)

        def on_pass(summary: IterationSummary, signals: PassSignals | None) -> None:
            self._event(("iteration", run_id, summary))

        def on_profile(profile: StoredProfile) -> None:
            self._event(("profile", profile, descriptor))

        self._event(("run", run))
        on_status("idle", law.iteration, None)
        return SessionHooks(on_pass=on_pass, on_status=on_status, on_sample=tap, on_profile=on_profile)

    def status(self, state: str, run_id: int | None, iteration: int, reason: str | None = None) -> None:
        """Publish the session state if it changed."""
        if state not in STATES:
            raise ValueError(f"telemetry status must be one of {', '.join(STATES)}, got {state!r}")
        current = (state, run_id, iteration, reason)
        if current != self._last_status:
            self._last_status = current
            self._event(("status", *current, time.time()))

    def alert(self, alert: Alert) -> None:
        """Publish one of the robot's alerts (an AlertSink), on ``alert`` and on its own key
        ``run/<r>/alert/<n>`` (n counts the run's alerts from 0), for storages and late watchers."""
        n = self._alert_counts.get(alert.run, 0)
        self._alert_counts[alert.run] = n + 1
        self._event(("alert", f"{self.prefix}/run/{alert.run}/alert/{n}", alert_payload(alert, self.store)))

    def _event(self, item: tuple) -> None:
        self.events.put(item)
        self._wake.set()

    # -- consumer side: the publisher thread ------------------------------------------------------

    def _run(self) -> None:
        while True:
            self._wake.wait(FLUSH_INTERVAL)
            self._wake.clear()
            stopping = self._stopping
            self._drain()
            if stopping:
                return

    def _drain(self) -> None:
        """Events first, then the samples queued since, batched per pass (256 at most)."""
        while (item := self.events.pop()) is not None:
            self._send(item[0], self._publish_event, item)
        batch: list[tuple] = []
        while (row := self.samples.pop()) is not None:
            if batch and (row[:2] != batch[0][:2] or len(batch) >= 256):
                self._send("samples", self._publish_samples, batch)
                batch = []
            batch.append(row)
        if batch:
            self._send("samples", self._publish_samples, batch)

    def _order(self) -> tuple[str, int]:
        """(session, seq) for the next message put (publisher thread only)."""
        seq, self._seq = self._seq, self._seq + 1
        return self.session_id, seq

    def _publish_event(self, item: tuple) -> None:
        kind = item[0]
        if kind == "profile":
            profile, descriptor = item[1:]
            payload, attachment = profile_message(profile, descriptor, self.store)
            self._publishers["profile"].put(payload, attachment=attachment)
            self.session.put(pass_key(self.prefix, "profile", profile.run_id, profile.iteration), payload,
                             encoding=PROFILE_ENCODING, attachment=attachment,
                             congestion_control=zenoh.CongestionControl.BLOCK)
            return
        order = order_attachment(*self._order())
        if kind == "status":
            _, state, run_id, iteration, reason, wall_time = item
            payload = status_payload(state, run_id, iteration, reason, self.dropped, wall_time, self.store)
            self._status_reply = (payload, order)
            self._publishers["status"].put(payload, attachment=order)
        elif kind == "run":
            run = item[1]
            self.session.put(f"{self.prefix}/run/{run.id}", run_payload(run, self.store), encoding=JSON,
                             attachment=order, congestion_control=zenoh.CongestionControl.BLOCK)
        elif kind == "iteration":
            run_id, summary = item[1:]
            payload = iteration_payload(run_id, summary, self.store)
            self._publishers["iteration"].put(payload, attachment=order)
            self.session.put(pass_key(self.prefix, "iteration", run_id, summary.iteration), payload, encoding=JSON,
                             attachment=order, congestion_control=zenoh.CongestionControl.BLOCK)
        else:
            key, payload = item[1:]
            self._publishers["alert"].put(payload, attachment=order)
            self.session.put(key, payload, encoding=JSON, attachment=order,
                             congestion_control=zenoh.CongestionControl.BLOCK)
            self._alerts.append((key, payload))

    def _publish_samples(self, batch: list[tuple]) -> None:
        run_id, iteration = batch[0][:2]
        self._publishers["samples"].put(samples_payload(run_id, iteration, [row[2:] for row in batch]),
                                        attachment=order_attachment(*self._order()))

    def _send(self, kind: str, publish: Callable[[Any], None], what: Any) -> None:
        """Publish; a failure is logged once per kind and never ends the thread."""
        try:
            publish(what)
        except (zenoh.ZError, TelemetryError, ValueError) as exc:
            if kind not in self._failures:
                self._failures.add(kind)
                log.warning("telemetry: publishing %s failed: %s (further failures of this kind not logged)",
                            kind, zenoh_message(exc))

    def _reply_status(self, query: zenoh.Query) -> None:
        payload, order = self._status_reply
        query.reply(f"{self.prefix}/status", payload, encoding=JSON, attachment=order)

    def _reply_alerts(self, query: zenoh.Query) -> None:
        """The newest ALERTS_KEPT alerts sent by this session whose keys the query selects."""
        for key, payload in list(self._alerts):
            if query.key_expr.intersects(key):
                query.reply(key, payload, encoding=JSON)

    # -- shutdown ------------------------------------------------------------------------------

    def close(self, timeout: float = 2.0) -> None:
        """Send what is queued (for up to ``timeout`` s), then close the Zenoh session, which
        withdraws the ``alive`` token. A publisher thread held up by a subscriber that stopped
        reading is left behind (it is a daemon thread); Zenoh's own block timeout
        (transport.link.tx.queue.congestion_control.block.wait_before_close) bounds the close."""
        if self._closed:
            return
        self._closed = True
        self._stopping = True
        self._wake.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("telemetry: %d queued messages not sent within %g s (a subscriber not reading?)",
                        len(self.events) + len(self.samples), timeout)
        if self.dropped:
            log.warning("telemetry: %d messages were dropped (queue full: the publisher could not keep up)",
                        self.dropped)
        try:
            self.session.close()
        except zenoh.ZError as exc:
            log.warning("telemetry: closing the Zenoh session: %s", zenoh_message(exc))

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- starting ---------------------------------------------------------------------------------


def publisher_config(section: TelemetrySection) -> zenoh.Config:
    """The Zenoh config of the publishing side: the file, passed through, or the local defaults."""
    if section.zenoh_config is None:
        return zenoh.Config.from_json5(LOCAL_ZENOH_CONFIG)
    try:
        config = zenoh.Config.from_file(str(section.zenoh_config))
    except zenoh.ZError as exc:
        raise TelemetryError(f"telemetry.zenoh_config: {section.zenoh_config}: {zenoh_message(exc)}") from exc
    if config.get_json("scouting/multicast/enabled") != "false":
        log.warning("telemetry: %s leaves multicast scouting on (Zenoh's default): this session announces itself "
                    "on the local network", section.zenoh_config)
    return config


def start_telemetry(config: TelemetryConfig) -> Telemetry | TelemetryOff:
    """Telemetry as configured. A failure to start (bad Zenoh config, port taken) is a warning
    and telemetry stays off, unless telemetry.required: then TelemetryError, before any motion.
    A name that is alive already is NameTaken, before any motion, unless telemetry.unique_name
    is false (then a second session shares the name)."""
    section = config.telemetry
    if not section.enabled:
        return TelemetryOff()
    try:
        session = zenoh.open(publisher_config(section))
    except (TelemetryError, zenoh.ZError) as exc:
        problem = str(exc) if isinstance(exc, TelemetryError) else zenoh_message(exc)
        if section.required:
            raise TelemetryError(f"telemetry could not start: {problem} (telemetry.required = true)") from exc
        log.warning("telemetry could not start: %s; the run goes on without telemetry", problem)
        return TelemetryOff()
    try:
        if section.unique_name:
            check_name_free(session, section)
        return Telemetry(session, section, config.store.path)
    except NameTaken:
        session.close()
        raise
    except zenoh.ZError as exc:
        session.close()
        if section.required:
            raise TelemetryError(f"telemetry could not start: {zenoh_message(exc)}") from exc
        log.warning("telemetry could not start: %s; the run goes on without telemetry", zenoh_message(exc))
        return TelemetryOff()


class NameTaken(TelemetryError):
    """Another session holds this robot/arm's ``alive`` token: two robots would mix under one name."""


LIVELINESS_WAIT = 2.0  # s at most for the network's answer about who is alive


def check_name_free(session: zenoh.Session, section: TelemetrySection, wait: float = LIVELINESS_WAIT) -> None:
    """NameTaken if a session reachable from ``session`` holds ``<prefix>/alive``: a second robot
    left at the same name, or the same robot's daemon running twice."""
    prefix = arm_prefix(section.robot, section.arm)
    holders = [r for r in session.liveliness().get(f"{prefix}/alive", timeout=wait) if r.ok is not None]
    if holders:
        raise NameTaken(f"telemetry: {section.robot}/{section.arm} is alive on the network already (another robot "
                        "or run publishes under this name): give this one its own [telemetry] robot or arm, or set "
                        "[telemetry] unique_name = false")


def subscriber_config(connect: str | None, zenoh_config: Path | None) -> zenoh.Config:
    """The monitor's and fetch-profile's Zenoh config: client mode to ``connect`` (default
    tcp/127.0.0.1:7447) with scouting off, or the given Zenoh file (TLS, user/password) with
    ``connect`` replacing its endpoints. Never listens unless the file says so."""
    if zenoh_config is None:
        config = zenoh.Config.from_json5('{mode: "client", scouting: {multicast: {enabled: false}}}')
    else:
        try:
            config = zenoh.Config.from_file(str(zenoh_config))
        except zenoh.ZError as exc:
            raise TelemetryError(f"{zenoh_config}: {zenoh_message(exc)}") from exc
    if connect is not None or zenoh_config is None:
        try:
            config.insert_json5("connect/endpoints", json.dumps([connect or LOCAL_ENDPOINT]))
        except zenoh.ZError as exc:
            raise TelemetryError(f"--connect {connect}: {zenoh_message(exc)}") from exc
    return config


def open_subscriber(connect: str | None, zenoh_config: Path | None) -> zenoh.Session:
    """A session as subscriber_config has it; Unreachable when it cannot connect."""
    config = subscriber_config(connect, zenoh_config)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = connect or (str(zenoh_config) if zenoh_config else LOCAL_ENDPOINT)
        raise Unreachable(f"cannot open a Zenoh session to {where}: {zenoh_message(exc)}") from exc
