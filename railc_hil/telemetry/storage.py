"""The latest-state storage of ``railc-hil router``: the latest sample of every key under the
storages' key expressions, answered to queries on them, as zenohd's storage-manager plugin does
with a memory volume. A watcher that starts after a robot stopped asks ``.../status`` (then the
run's ``run/<r>``, ``run/<r>/iteration/*`` and ``run/<r>/alert/*``) and gets the robot's last
state from here, with the same selectors it uses against zenohd, the robot or its history server.

It is built here because the eclipse-zenoh Python package loads no plugins: its router accepts
a ``plugins: {storage_manager: ...}`` section and ignores it (eclipse-zenoh 1.10.2: a put under
a configured storage is answered by nobody afterwards). So the storages are read from that same
section of the router's config (memory volumes only) and run in the router's own session.

Bounded, unlike zenohd's memory volume: at most ``max_keys`` keys (the least recently written is
dropped for a new one) and payloads of at most ``max_payload`` bytes (a larger one is not kept);
the first of each is logged, and ``dropped`` / ``refused`` count them.
"""

from __future__ import annotations

import json
import logging
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from railc_hil.telemetry.errors import TelemetryError

log = logging.getLogger(__name__)

MAX_KEYS = 100_000  # a pass summary is ~0.6 kB: ~60 MB for 100 000 passes, statuses and alerts
MAX_PAYLOAD = 65_536  # B: a status, a run's descriptor, a summary or an alert is far smaller


@dataclass(frozen=True)
class Kept:
    """One key's latest sample, as it is replied."""

    payload: bytes
    encoding: zenoh.Encoding
    attachment: bytes | None
    timestamp: zenoh.Timestamp | None


def storage_key_exprs(config: zenoh.Config) -> dict[str, str]:
    """The key expression of each storage of the config's ``plugins/storage_manager/storages``
    (zenohd's format), by name; TelemetryError for a storage on another volume than ``memory``
    or without a key expression."""
    plugins = json.loads(config.get_json("plugins") or "null") or {}
    storages = (plugins.get("storage_manager") or {}).get("storages") or {}
    exprs = {}
    for name, storage in storages.items():
        volume = storage.get("volume") if isinstance(storage, dict) else None
        volume = volume.get("id") if isinstance(volume, dict) else volume
        if volume != "memory":
            raise TelemetryError(f"plugins/storage_manager/storages/{name}: volume {volume!r}: railc-hil router keeps "
                                 "memory storages only (a persistent volume needs zenohd with its backend)")
        key_expr = storage.get("key_expr")
        try:
            exprs[name] = str(zenoh.KeyExpr(key_expr))
        except (zenoh.ZError, TypeError) as exc:
            raise TelemetryError(f"plugins/storage_manager/storages/{name}/key_expr: {key_expr!r} is not a key "
                                 "expression") from exc
    return exprs


class LatestStorage:
    """The storages of ``key_exprs`` on ``session`` until ``close``: a subscriber keeps each key's
    latest sample, a queryable per key expression answers with every kept key the query selects."""

    def __init__(self, session: zenoh.Session, key_exprs: list[str], max_keys: int = MAX_KEYS,
                 max_payload: int = MAX_PAYLOAD) -> None:
        self.max_keys, self.max_payload = max_keys, max_payload
        self.dropped = 0  # keys dropped, oldest first, to keep at most max_keys
        self.refused = 0  # samples not kept, larger than max_payload
        self._lock = threading.Lock()
        self._kept: OrderedDict[str, Kept] = OrderedDict()
        self._handles: list = []
        for key_expr in key_exprs:
            self._handles.append(session.declare_subscriber(key_expr, self._store))
            self._handles.append(session.declare_queryable(key_expr, self._answerer(zenoh.KeyExpr(key_expr))))

    def __len__(self) -> int:
        return len(self._kept)

    def _store(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.DELETE:
            with self._lock:
                self._kept.pop(key, None)
            return
        payload = sample.payload.to_bytes()
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        size = len(payload) + len(attachment or b"")
        with self._lock:
            if size > self.max_payload:
                self.refused += 1
                if self.refused == 1:
                    log.warning("router storage: %s: %d bytes are more than the %d kept per key; not kept (further "
                                "such samples not logged)", key, size, self.max_payload)
                return
            self._kept[key] = Kept(payload, sample.encoding, attachment, sample.timestamp)
            self._kept.move_to_end(key)
            while len(self._kept) > self.max_keys:
                oldest, _ = self._kept.popitem(last=False)
                self.dropped += 1
                if self.dropped == 1:
                    log.warning("router storage: %d keys kept at most: dropped the least recently written, %s (further "
                                "drops not logged)", self.max_keys, oldest)

    def _answerer(self, own: zenoh.KeyExpr) -> Callable[[zenoh.Query], None]:
        """The queryable of the storage of ``own``: the kept keys of ``own`` that a query selects
        (a query selecting several storages gets each key once, from its own storage)."""

        def answer(query: zenoh.Query) -> None:
            wanted = query.key_expr
            with self._lock:
                selected = [(key, kept) for key, kept in self._kept.items()
                            if own.intersects(key) and wanted.intersects(key)]
            for key, kept in selected:
                query.reply(key, kept.payload, encoding=kept.encoding, attachment=kept.attachment,
                            timestamp=kept.timestamp)

        return answer

    def close(self) -> None:
        for handle in self._handles:
            handle.undeclare()
        self._handles = []
