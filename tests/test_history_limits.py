"""Issue 12 class 7: history queries are bounded in size and rate
(railc_hil/telemetry/history_limits.py), on a real Zenoh session over loopback."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from railc_hil.data.metrics import IterationSummary
from railc_hil.data.store import Store
from railc_hil.telemetry.history_limits import QUERY_COST, LimitExceeded, ReplyBudget, bounded
from railc_hil.telemetry.publisher import HistoryServer
from tests.descriptors import descriptor
from tests.test_telemetry_zenoh import free_port

PREFIX = "railc/@v1/deicer/arm"


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_the_bucket_refuses_once_spent_and_refills_at_its_rate() -> None:
    clock = Clock()
    budget = ReplyBudget(rate=1000.0, burst=QUERY_COST * 3, clock=clock)
    for _ in range(3):
        budget.admit()
        budget.spend(0)
    with pytest.raises(LimitExceeded, match=r"retry in 16.4 s"):
        budget.admit()
    clock.now += QUERY_COST / 1000.0
    budget.admit()


def test_a_reply_set_past_the_cap_is_refused_not_cut() -> None:
    assert bounded([(b"x" * 10,)] * 3, lambda r: len(r[0]), 30) == [(b"x" * 10,)] * 3
    with pytest.raises(LimitExceeded, match="more than 29 bytes"):
        bounded([(b"x" * 10,)] * 3, lambda r: len(r[0]), 29)


@pytest.fixture
def served(tmp_path):
    """A store with one run of 300 passes behind a history queryable, and a client of it."""
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        run = store.create_run(descriptor("railc", "sim", 3, 0.001, 10), "")
        for i in range(300):
            summary = IterationSummary(i, "railc", "aborted", [None] * 3, [None] * 3, [None] * 3, [0] * 3, [30.0] * 3,
                                       [30.0] * 3, reason="x" * 200)
            store.commit_iteration(run, summary, None)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "scouting": {"multicast": {"enabled": False}}, "listen": {"endpoints": [endpoint]}})))
    server = HistoryServer(path, f"{PREFIX}/history")
    queryable = robot.declare_queryable(f"{PREFIX}/history/**", server)
    client = zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "client", "scouting": {"multicast": {"enabled": False}}, "connect": {"endpoints": [endpoint]}})))
    try:
        yield server, client
    finally:
        client.close()
        queryable.undeclare()
        robot.close()


def ask(client: zenoh.Session, selector: str) -> tuple[int, list[str]]:
    """(bytes of ok replies, error messages)."""
    size, errors = 0, []
    for reply in client.get(selector, timeout=5, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is not None:
            size += len(reply.ok.payload.to_bytes())
        else:
            errors.append(json.loads(reply.err.payload.to_bytes())["error"])
    return size, errors


def test_one_query_past_the_size_cap_gets_an_error_reply(served) -> None:
    server, client = served
    whole, errors = ask(client, f"{PREFIX}/history/run/1/iteration/*")
    assert errors == [] and whole > 100_000
    server.max_reply_bytes = whole // 2
    size, errors = ask(client, f"{PREFIX}/history/**")
    assert size == 0 and len(errors) == 1 and f"more than {whole // 2} bytes" in errors[0]
    size, errors = ask(client, f"{PREFIX}/history/run/1/iteration/*?from=0;to=9")  # narrowed: served
    assert errors == [] and 0 < size < whole // 10


def test_queries_in_a_burst_are_served_only_at_the_rate(served) -> None:
    server, client = served
    rate, burst = 200_000.0, 400_000.0
    server.budget = ReplyBudget(rate=rate, burst=burst)
    start = time.monotonic()
    served_bytes, refused = 0, 0
    for _ in range(40):
        size, errors = ask(client, f"{PREFIX}/history/run/1/iteration/*?from=0;to=99")
        served_bytes += size
        refused += sum("retry in" in e for e in errors)
    elapsed = time.monotonic() - start
    one_query = 100 * 1000  # about 1 kB per summary
    assert refused > 0
    assert served_bytes <= burst + rate * elapsed + one_query, (served_bytes, elapsed)
