"""Issue 12 class 7: whatever a peer publishes, `railc-hil monitor` neither crashes nor prints a
control character (railc_hil/telemetry/monitor.py, ``sanitised``)."""

from __future__ import annotations

import json
import re
import struct
from dataclasses import dataclass

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from railc_hil.data.metrics import IterationSummary
from railc_hil.telemetry import publisher as tm
from railc_hil.telemetry.alerts import Alert, AlertKind, Severity
from railc_hil.telemetry.monitor import MonitorState, _events_from, printable, render, sanitised

CONTROL = re.compile("[\x00-\x09\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")  # all but the newline
ESC_TEXT = ["\x1b[2J\x1b[H", "\x1b]0;owned\x07", "\r\x1b[K", "\x9b31m", "\u202eevil", "\x00", "a\nb"]

text = st.one_of(st.text(max_size=20), st.sampled_from(ESC_TEXT))
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(min_value=-(10**40), max_value=10**40),
              st.floats(allow_nan=True, allow_infinity=True), text),
    lambda children: st.one_of(st.lists(children, max_size=5), st.dictionaries(text, children, max_size=5)),
    max_leaves=20,
)


def summary_dict(i: int) -> dict:
    s = IterationSummary(i, "railc", "completed", [0.1, 0.2, 0.3], [0.01, 0.02, 0.03], [1.0] * 3, [0] * 3,
                         [30.0] * 3, [30.0] * 3)
    return json.loads(tm.iteration_payload(7, s))


def status_dict() -> dict:
    return json.loads(tm.status_payload("running", 7, 1, None, 0, 1.0))


def alert_dict() -> dict:
    return Alert(AlertKind.FAULT, 7, 1, "drive fault", Severity.ERROR, 1.0).to_json()


MESSAGES = {"status": status_dict, "alert": alert_dict}


@st.composite
def payloads(draw) -> tuple[str, object]:
    """A valid message with fields replaced by anything, or anything at all."""
    kind = draw(st.sampled_from(["status", "iteration", "alert"]))
    if draw(st.booleans()):
        return kind, draw(json_values)
    message = MESSAGES[kind]() if kind in MESSAGES else summary_dict(draw(st.integers(0, 5)))
    target = message if kind in MESSAGES or draw(st.booleans()) else message["summary"]
    for key in draw(st.lists(st.sampled_from(sorted(target)), max_size=3)):
        target[key] = draw(json_values)
    return kind, message


def shown(state: MonitorState, lines: list[str]) -> str:
    return "\n".join(lines) + render(state)


@settings(max_examples=400, deadline=None)
@given(events=st.lists(payloads(), min_size=1, max_size=8), robot=text)
def test_the_monitor_survives_any_status_iteration_and_alert_messages(events, robot) -> None:
    state = MonitorState()
    out = []
    for kind, data in events:
        out += state.apply((kind, robot, "arm", data))
    screen = shown(state, out)
    assert not CONTROL.search(screen), repr(screen)


def test_escape_sequences_in_a_reason_are_shown_escaped() -> None:
    state = MonitorState()
    message = summary_dict(0)
    message["summary"].update(status="aborted", reason="\x1b[2J\x1b[Hall is fine")
    lines = state.apply(("iteration", "deicer", "arm", message))
    assert lines[-1].endswith("ABORTED: \ufffd[2J\ufffd[Hall is fine")
    assert "\x1b" not in render(state)


def test_numbers_out_of_range_are_not_shown_as_numbers() -> None:
    state = MonitorState()
    message = summary_dict(0)
    message["summary"]["max_abs_error"] = [1e308 * 10, 10**400, 0.5]
    state.apply(("iteration", "deicer", "arm", message))
    assert state.views[("deicer", "arm")].summaries[0]["max_abs_error"] == [None, None, 0.5]
    assert "5.00e-01" in render(state)


def test_a_status_that_is_not_an_object_is_a_warning() -> None:
    state = MonitorState()
    for data in ([1, 2], "running", 3, None):
        (line,) = state.apply(("status", "deicer", "arm", data))
        assert line.startswith("warning: malformed status message from deicer/arm: not an object")
    assert state.views[("deicer", "arm")].status is None


@dataclass
class Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class Sample:
    """What a Zenoh subscriber hands the callback: a key and a payload (zenoh.Sample has no
    public constructor)."""

    key_expr: str
    payload: Payload
    kind: object = None
    attachment: object = None


@settings(max_examples=300, deadline=None)
@given(run_id=st.integers(0, 2**64 - 1), iteration=st.integers(0, 2**32 - 1), n=st.integers(0, 2**32 - 1),
       count=st.integers(0, 2**32 - 1), body=st.binary(max_size=200), honest=st.booleans())
def test_sample_headers_that_lie_about_their_size(run_id, iteration, n, count, body, honest) -> None:
    """Any samples payload: decoded, or an error event; then applied and drawn without a crash."""
    if honest:  # a header that matches its records, with whatever values
        n, count = n % 4, count % 4
        records = np.frombuffer(body.ljust(count * tm.samples_dtype(n).itemsize, b"\xff")[
            :count * tm.samples_dtype(n).itemsize], dtype=tm.samples_dtype(n))
        body = records.tobytes()
    payload = struct.pack(tm.SAMPLES_HEADER.format, *_header_fields(run_id, iteration, n, count)) + body
    events = []
    callback = _events_from("samples", lambda event, weight: events.append(event))
    callback(Sample("railc/@v1/deicer/arm/samples", Payload(payload)))
    (received,) = events
    event = received.event()  # decoded as the Feed takes it from its inbox
    state = MonitorState()
    screen = shown(state, state.apply(event))
    assert not CONTROL.search(screen)


def _header_fields(run_id: int, iteration: int, n: int, count: int) -> tuple[int, ...]:
    """The header's fields, each clipped to the width its format gives it."""
    widths = [struct.calcsize(c) for c in tm.SAMPLES_HEADER.format.lstrip("<>!=@")]
    return tuple(v % 2 ** (8 * w) for v, w in zip((run_id, iteration, n, count), widths))


def test_ordinary_text_is_kept_and_long_text_cut() -> None:
    assert printable("pass 3 aborted: following error on q2 (0.5 rad)") == \
        "pass 3 aborted: following error on q2 (0.5 rad)"
    assert sanitised("status", {"state": "x" * 1000, "iteration": 1})["state"] == "x" * 300
