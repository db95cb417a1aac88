"""Telemetry over real Zenoh sessions on tcp/127.0.0.1 (distinct free ports, multicast scouting
off everywhere): live messages byte-exact and in order, history for a late joiner, a blocked
subscriber, user/password authentication, start failures, clean shutdown, and the commands."""

from __future__ import annotations

import json
import logging
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import tomli_w
import zenoh

from railc_hil.app import cli
from railc_hil.app.assemble import create_backend, make_law, make_reference, make_session
from railc_hil.app.config import Config, parse_config
from railc_hil.app.run_descriptor import describe_run
from railc_hil.app.run_sequence import alert_joints
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.profile_file import read_profile
from railc_hil.data.store import Store, StoredProfile
from railc_hil.hal.axes import CommandMode
from railc_hil.telemetry import publisher as tm
from railc_hil.telemetry.alerts import AlertWatch
from tests.conftest import CONFIGS, shipped, var_beside
from tests.descriptors import descriptor, run_info

PREFIX = "railc/@v1/deicer/arm"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_file(path: Path, mode: str = "peer", listen: list[str] = (), connect: list[str] = (),
               **extra: object) -> Path:
    """A Zenoh config file (JSON is JSON5) with multicast scouting off."""
    config = {"mode": mode, "scouting": {"multicast": {"enabled": False}}, "listen": {"endpoints": list(listen)},
              "connect": {"endpoints": list(connect)}, **extra}
    path.write_text(json.dumps(config))
    return path


def block_timeout(microseconds: int) -> dict:
    """Zenoh's limit on how long a BLOCK put waits for a stuck link before closing it."""
    return {"transport": {"link": {"tx": {"queue": {"congestion_control": {"block": {
        "wait_before_close": microseconds}}}}}}}


def experiment(tmp_path: Path, zenoh_config: Path | None, duration: float = 0.5, extra: str = "",
               config: str = "sim.toml", **telemetry: object) -> Config:
    """Shipped ``config`` (effective, so copies elsewhere need not find what it extends) with
    telemetry on, passes of ``duration`` s, its store in ``tmp_path`` and ``extra`` TOML merged in."""
    data = tomllib.loads(shipped(config))
    data["timing"]["duration"] = duration
    data["store"]["path"] = str(tmp_path / "store.sqlite")
    data["telemetry"] = {**data["telemetry"], "enabled": True, **telemetry}
    if zenoh_config is not None:
        data["telemetry"]["zenoh_config"] = str(zenoh_config)
    for section, table in tomllib.loads(extra).items():
        data[section] = {**data.get(section, {}), **table}
    return parse_config(tomli_w.dumps(data), "test.toml", tmp_path)


def wait_for(condition: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@dataclass
class Received:
    """Everything a subscriber got, in arrival order."""

    messages: list[tuple[str, bytes, bytes | None]] = field(default_factory=list)

    def __call__(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        self.messages.append((str(sample.key_expr), sample.payload.to_bytes(), attachment))

    def on(self, leaf: str) -> list[tuple[bytes, bytes | None]]:
        return [(p, a) for k, p, a in list(self.messages) if k == f"{PREFIX}/{leaf}"]

    def states(self, run_id: int | None = None) -> list[tuple[str, int]]:
        statuses = (json.loads(p) for p, _ in self.on("status"))
        return [(s["state"], s["iteration"]) for s in statuses if run_id is None or s["run_id"] == run_id]


@dataclass
class Run:
    run_id: int
    summaries: list[IterationSummary]
    learned: dict[int, bytes]  # law.feedforward after each completed pass, as the law had it


def run_passes(config: Config, telemetry: tm.Telemetry | tm.TelemetryOff, iterations: int) -> Run:
    """A recorded run as `railc-hil run` wires it to telemetry (its descriptor, the session's
    hooks); ``learned`` is the law's own profile after each completed pass."""
    reference = make_reference(config)
    law = make_law(config, reference.n_samples)
    with Store(config.store.path) as store:
        axes = create_backend(config)
        run_id = store.create_run(describe_run(config, reference, law, axes.command_mode), "")
        hooks = telemetry.session_hooks(store.run_info(run_id), law, store.uuid)
        watch = AlertWatch(run_id, alert_joints(config, CommandMode.TORQUE), [telemetry.alert])  # as execute_run's
        learned: dict[int, bytes] = {}

        def on_pass(summary: IterationSummary, signals) -> None:
            if summary.status == "completed":
                learned[summary.iteration] = np.ascontiguousarray(law.feedforward).tobytes()
            hooks.on_pass(summary, signals)
            watch.on_pass(summary, signals)

        def on_status(state, iteration: int, reason: str | None) -> None:
            if hooks.on_status is not None:
                hooks.on_status(state, iteration, reason)
            watch.on_status(state, iteration, reason)

        session = make_session(config, reference, law, store, run_id, on_pass, on_sample=hooks.on_sample,
                               on_status=on_status, axes=axes, on_profile=hooks.on_profile)
        return Run(run_id, session.run(iterations), learned)


# -- one run watched live, then asked about by a late joiner ---------------------------------


@dataclass
class Watched:
    config: Config
    run: Run
    live: Received
    telemetry: tm.Telemetry
    endpoint: str


FAULT = '[emulator]\nfaults = [{kind = "drive-fault", iteration = 2, sample = 120, axis = 1}]\n'


@pytest.fixture(scope="module")
def watched(tmp_path_factory) -> Watched:
    tmp = tmp_path_factory.mktemp("watched")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    config = experiment(tmp, zenoh_file(tmp / "z.json5", listen=[endpoint]), extra=FAULT, sample_rate=100.0)
    telemetry = tm.start_telemetry(config)
    assert isinstance(telemetry, tm.Telemetry)
    subscriber = None
    try:  # every session is closed: Zenoh's callback threads would keep the interpreter from exiting
        subscriber = tm.open_subscriber(endpoint, None)
        live = Received()
        subscriber.declare_subscriber(f"{PREFIX}/*", live)
        assert wait_for(lambda: telemetry.subscribed)
        run = run_passes(config, telemetry, 3)  # passes 0, 1 complete; the drive fault aborts pass 2
        assert wait_for(lambda: live.states()[-1:] == [("aborted", 2)] and len(live.on("iteration")) == 3)
        yield Watched(config, run, live, telemetry, endpoint)
    finally:
        if subscriber is not None:
            subscriber.close()
        telemetry.close()


def test_the_run_itself(watched) -> None:
    assert [s.status for s in watched.run.summaries] == ["completed", "completed", "aborted"]


def test_summaries_and_profiles_arrive_byte_exact_and_in_order(watched) -> None:
    with Store(watched.config.store.path) as store:
        stored = store.summaries(watched.run.run_id)
        profiles = {p.iteration: p for p in store.profiles(watched.run.run_id)}
    messages = [json.loads(p) for p, _ in watched.live.on("iteration")]
    assert [m["run_id"] for m in messages] == [watched.run.run_id] * 3
    assert [m["summary"] for m in messages] == [s.to_json() for s in stored]  # floats survive JSON exactly
    assert messages[2]["summary"]["reason"] == stored[2].reason and "fault" in stored[2].reason
    received = watched.live.on("profile")
    assert len(received) == 2  # nothing is learned from the aborted pass
    for i, (payload, attachment) in enumerate(received):
        meta = json.loads(attachment)
        assert meta["iteration"] == i and meta["run_id"] == watched.run.run_id
        assert payload == watched.run.learned[i] == profiles[i].feedforward.tobytes()
        assert meta["shape"] == [500, 3] and meta["sample_time"] == 1e-3
        assert meta["kp"] == list(profiles[i].kp) and meta["kd"] == list(profiles[i].kd)
        back, run = tm.decode_profile(payload, attachment)
        assert back.feedforward.tobytes() == payload  # what the store keeps, the learning gain too:
        assert (back.kp, back.kd, back.learning_gain) == (profiles[i].kp, profiles[i].kd, profiles[i].learning_gain)
        assert run.joint_names == ("q1", "q2", "d3") and meta["learning_gain"] == profiles[i].learning_gain


def test_status_is_published_on_each_change(watched) -> None:
    passes = [[("resetting", i), ("running", i)] for i in range(3)]
    expected = [("idle", 0), *passes[0], ("idle", 1), *passes[1], ("idle", 2), *passes[2], ("aborted", 2)]
    assert watched.live.states() == expected
    last = json.loads(watched.live.on("status")[-1][0])
    assert "fault" in last["reason"] and last["dropped"] == 0


def test_live_samples_are_the_loop_values(watched) -> None:
    every = 10  # 100 Hz at 1 ms
    seen: dict[int, list] = {}
    for payload, _ in watched.live.on("samples"):
        run_id, iteration, records = tm.decode_samples(payload)
        assert run_id == watched.run.run_id
        seen.setdefault(iteration, []).append(records)
    assert sorted(seen) == [0, 1, 2]
    with Store(watched.config.store.path) as store:
        for iteration, batches in seen.items():
            records = np.concatenate(batches)
            signals = store.signals(watched.run.run_id, iteration)
            done = signals["q"].shape[0]
            assert records["k"].tolist() == list(range(0, done, every))  # 120 ticks before the trip in pass 2
            k = records["k"].astype(int)
            for field_name, signal_name in (("q", "q"), ("qdot", "qdot"), ("e", "e"), ("u", "tau")):
                assert np.array_equal(records[field_name], signals[signal_name][k]), (iteration, field_name)
            assert np.allclose(records["t"], k * 1e-3)


def test_a_late_joiner_gets_the_history(watched) -> None:
    late = tm.open_subscriber(watched.endpoint, None)
    try:
        def get(selector: str) -> list[zenoh.Reply]:
            return list(late.get(selector, timeout=5, consolidation=zenoh.ConsolidationMode.NONE))

        live = [p for p, _ in watched.live.on("iteration")]
        run = watched.run.run_id
        replies = get(f"{PREFIX}/history/run/{run}/iteration/*?from=1;to=2")
        assert sorted(str(r.ok.key_expr) for r in replies) == [f"{PREFIX}/history/run/{run}/iteration/{i}"
                                                              for i in (1, 2)]
        by_key = {str(r.ok.key_expr): r.ok.payload.to_bytes() for r in replies}
        assert by_key[f"{PREFIX}/history/run/{run}/iteration/1"] == live[1]  # the same bytes as live
        assert by_key[f"{PREFIX}/history/run/{run}/iteration/2"] == live[2]

        (one,) = get(f"{PREFIX}/history/run/{run}/profile/0")
        assert one.ok.payload.to_bytes() == watched.run.learned[0]
        assert one.ok.attachment.to_bytes() == watched.live.on("profile")[0][1]
        (latest,) = get(f"{PREFIX}/history/latest/profile")
        assert str(latest.ok.key_expr) == f"{PREFIX}/history/latest/profile"
        assert tm.decode_profile(latest.ok.payload.to_bytes(), latest.ok.attachment.to_bytes())[0].iteration == 1

        (info,) = get(f"{PREFIX}/history/run/*")
        assert json.loads(info.ok.payload.to_bytes())["iterations"] == 3

        everything = get(f"{PREFIX}/history/**")
        keys = sorted(str(r.ok.key_expr) for r in everything)
        assert len(keys) == 1 + 3 + 2 + 1  # run info, 3 summaries, 2 profiles, the latest profile

        (status,) = get(f"{PREFIX}/status")
        assert json.loads(status.ok.payload.to_bytes())["state"] == "aborted"

        (bad,) = get(f"{PREFIX}/history/run/{run}/iteration/*?from=one")
        assert "parameter from: expected an integer, got 'one'" in bad.err.payload.to_string()
        (missing,) = get(f"{PREFIX}/history/latest/profile?run=99")
        assert "run 99 has no stored profile" in missing.err.payload.to_string()
    finally:
        late.close()


def test_a_query_for_too_many_profiles_is_refused_with_a_hint(watched, monkeypatch) -> None:
    monkeypatch.setattr(tm, "MAX_PROFILES_PER_QUERY", 1)
    late = tm.open_subscriber(watched.endpoint, None)
    try:
        (reply,) = list(late.get(f"{PREFIX}/history/run/*/profile/*", timeout=5))
        assert "matches 2 profiles, more than 1" in reply.err.payload.to_string()
    finally:
        late.close()


def test_the_monitor_shows_history_first_then_nothing_twice(watched) -> None:
    from io import StringIO

    from railc_hil.telemetry.monitor import monitor

    session = tm.open_subscriber(watched.endpoint, None)
    out = StringIO()
    try:
        state = monitor(session, "*", "*", out, duration=0.5, screen=False)
    finally:
        session.close()
    view = state.view("deicer", "arm")
    assert sorted(view.summaries) == [0, 1, 2] and view.alive is True
    text = out.getvalue()
    assert f"deicer/arm: aborted run {watched.run.run_id} pass 2: " in text
    assert f"ALERT deicer/arm fault, run {watched.run.run_id} pass 2: drive fault" in text
    assert text.count("ALERT") == 1


def test_fetch_profile_gets_a_verified_profile_or_says_why_not(watched) -> None:
    from railc_hil.telemetry.monitor import fetch_profile

    session = tm.open_subscriber(watched.endpoint, None)
    try:
        run = watched.run.run_id
        assert fetch_profile(session, "deicer", "arm", run, 0).feedforward.tobytes() == watched.run.learned[0]
        newest = fetch_profile(session, "deicer", "arm")
        assert (newest.run_id, newest.iteration) == (run, 1)
        assert newest.feedforward.tobytes() == watched.run.learned[1]
        with pytest.raises(tm.TelemetryError, match="nothing stored under .*/history/run/1/profile/2"):
            fetch_profile(session, "deicer", "arm", run, 2)  # the aborted pass learned nothing
        with pytest.raises(tm.TelemetryError, match=r"no reply to railc/@v1/deicer/other/history/latest/profile"):
            fetch_profile(session, "deicer", "other", timeout=0.5)
        with pytest.raises(tm.TelemetryError, match="--iteration needs --run"):
            fetch_profile(session, "deicer", "arm", None, 1)
    finally:
        session.close()


def test_the_monitor_waits_for_an_unreachable_robot_but_not_for_a_bad_file(tmp_path) -> None:
    from railc_hil.telemetry.monitor import open_waiting

    nobody = f"tcp/127.0.0.1:{free_port()}"
    assert open_waiting(nobody, None, time.monotonic() + 0.3) is None
    bad = tmp_path / "bad.json5"
    bad.write_text("{mode: 'client', bogus: 1}")
    with pytest.raises(tm.TelemetryError, match="bad.json5: .*unknown field `bogus`"):
        open_waiting(nobody, bad, None)  # would wait forever if it retried


# -- a subscriber that stops reading -----------------------------------------------------------


class StallingRelay:
    """A TCP relay on loopback between one subscriber and the publisher that can stop reading
    from the publisher, as the link of a subscriber whose process or machine stalls does."""

    def __init__(self, upstream_port: int) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.reading = threading.Event()
        self.reading.set()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._serve, args=(upstream_port,), daemon=True)
        self.thread.start()

    def _serve(self, upstream_port: int) -> None:
        self.listener.settimeout(10)
        with self.listener, socket.socket() as up:
            down, _ = self.listener.accept()
            up.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a stall shows after kilobytes
            up.connect(("127.0.0.1", upstream_port))
            with down:
                while not self.done.is_set():
                    ready, _, _ = select.select([down, up] if self.reading.is_set() else [down], [], [], 0.02)
                    for src in ready:
                        try:
                            data = src.recv(65536)
                            if data:
                                (down if src is up else up).sendall(data)
                        except OSError:  # Zenoh closed the link
                            data = b""
                        if not data:
                            return

    def close(self) -> None:
        self.reading.set()
        self.done.set()
        self.thread.join(5)


SMALL_SEND_BUFFER = "#so_sndbuf=4096"  # the publisher's side of a stalled link fills after ~130 kB, not MBs


class BigLaw:
    """What the hooks read of a law, with a 480 kB profile: more than a stalled link takes."""

    iteration, kp, kd = 0, (1.0,) * 3, (1.0,) * 3
    feedforward = np.ones((20_000, 3))


def completed(i: int) -> IterationSummary:
    return IterationSummary(i, "railc", "completed", [0.0] * 3, [0.0] * 3, [0.0] * 3, [0] * 3, [1.0] * 3, [1.0] * 3)


def stall_publisher(telemetry: tm.Telemetry, relay: StallingRelay) -> int:
    """Stop the relay and send big profiles of an earlier run (99) until the publisher thread is
    held in Zenoh (Zenoh sometimes takes a few into buffers of its own first); the number of
    events left queued behind the one in flight."""
    relay.reading.clear()
    law = BigLaw()
    hooks = telemetry.session_hooks(run_info(99, descriptor(n_samples=law.feedforward.shape[0])), law)
    for i in range(20):
        hooks.on_pass(completed(i), None)
        hooks.on_profile(StoredProfile(99, i, law.kp, law.kd, 1e-3, law.feedforward))
        time.sleep(0.2)
        left = len(telemetry.events)
        if left:
            time.sleep(0.3)
            assert len(telemetry.events) == left  # no progress: held up, not slow
            return left
    raise AssertionError("20 profiles of 480 kB went out over a link that nobody reads")


def test_a_blocked_subscriber_changes_nothing_in_the_run(tmp_path) -> None:
    port = free_port()
    # a BLOCK put waits up to a minute for the stuck link: a loop that waited on Zenoh would hang
    zfile = zenoh_file(tmp_path / "z.json5", listen=[f"tcp/127.0.0.1:{port}{SMALL_SEND_BUFFER}"],
                       **block_timeout(60_000_000))
    config = experiment(tmp_path, zfile, duration=2.0, sample_rate=1000.0, queue_size=64)
    baseline = run_passes(experiment(tmp_path / "b", None, duration=2.0, enabled=False), tm.TelemetryOff(), 2)

    telemetry = tm.start_telemetry(config)
    relay = StallingRelay(port)
    subscriber = None
    try:
        subscriber = tm.open_subscriber(f"tcp/127.0.0.1:{relay.port}", None)
        got = Received()
        subscriber.declare_subscriber(f"{PREFIX}/*", got)
        assert wait_for(lambda: telemetry.subscribed)
        left = stall_publisher(telemetry, relay)
        result: list[Run] = []
        worker = threading.Thread(target=lambda: result.append(run_passes(config, telemetry, 2)), daemon=True)
        worker.start()
        worker.join(30)
        assert not worker.is_alive(), "the run waited on a subscriber that stopped reading"
        (run,) = result
        assert [s.to_json() for s in run.summaries] == [s.to_json() for s in baseline.summaries]  # timing too
        assert run.learned == baseline.learned
        # the run, idle, 2 x (resetting, running, summary, profile, idle), stopped: queued, none sent, none lost
        time.sleep(0.3)
        assert len(telemetry.events) == left + 13 and telemetry.events.dropped == 0
        assert telemetry.samples.dropped == 2 * 2000 - 64  # the loop's samples: the newest 64 kept

        relay.reading.set()  # reading again: the backlog arrives, summaries and profiles complete
        assert wait_for(lambda: got.states(run.run_id)[-1:] == [("stopped", 2)])
        ours = [m for m in (json.loads(p) for p, _ in got.on("iteration")) if m["run_id"] == run.run_id]
        assert [m["summary"] for m in ours] == [s.to_json() for s in run.summaries]
        assert [p for p, a in got.on("profile") if json.loads(a)["run_id"] == run.run_id] == [run.learned[0],
                                                                                               run.learned[1]]
        assert wait_for(lambda: len(got.on("samples")) > 0)
        _, iteration, records = tm.decode_samples(got.on("samples")[-1][0])
        assert iteration == 1 and records["k"][-1] == 1999
    finally:
        relay.reading.set()
        if subscriber is not None:
            subscriber.close()
        telemetry.close()
        relay.close()


def test_close_does_not_hang_on_a_stalled_subscriber(tmp_path) -> None:
    port = free_port()
    # Zenoh closes a link that blocks a put for 1 s (as configs/zenoh-local.json5 has it): that
    # bounds close() on top of its own timeout
    zfile = zenoh_file(tmp_path / "z.json5", listen=[f"tcp/127.0.0.1:{port}{SMALL_SEND_BUFFER}"],
                       **block_timeout(1_000_000))
    telemetry = tm.start_telemetry(experiment(tmp_path, zfile))
    relay = StallingRelay(port)
    subscriber = None
    try:
        subscriber = tm.open_subscriber(f"tcp/127.0.0.1:{relay.port}", None)
        subscriber.declare_subscriber(f"{PREFIX}/*", lambda sample: None)
        assert wait_for(lambda: telemetry.subscribed)
        stall_publisher(telemetry, relay)
        closer = threading.Thread(target=lambda: telemetry.close(timeout=0.5), daemon=True)
        closer.start()
        closer.join(20)
        assert not closer.is_alive(), "Telemetry.close hung on a subscriber that stopped reading"
        assert telemetry.session.is_closed()
    finally:
        relay.reading.set()
        if subscriber is not None:
            subscriber.close()
        telemetry.close()
        relay.close()


def test_closing_withdraws_the_alive_token(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    telemetry = tm.start_telemetry(experiment(tmp_path, zenoh_file(tmp_path / "z.json5", listen=[endpoint])))
    watcher = None
    try:
        watcher = tm.open_subscriber(endpoint, None)
        events: list[zenoh.SampleKind] = []
        watcher.liveliness().declare_subscriber(f"{PREFIX}/alive", lambda s: events.append(s.kind), history=True)
        assert wait_for(lambda: events == [zenoh.SampleKind.PUT])
        telemetry.close()
        assert wait_for(lambda: events == [zenoh.SampleKind.PUT, zenoh.SampleKind.DELETE])
    finally:
        telemetry.close()
        if watcher is not None:
            watcher.close()


# -- authentication ----------------------------------------------------------------------------


def test_wrong_credentials_receive_nothing(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    (tmp_path / "users").write_text("monitor:right-password\n")
    auth = {"user": "railc", "password": "publisher-password", "dictionary_file": str(tmp_path / "users")}
    zfile = zenoh_file(tmp_path / "pub.json5", listen=[endpoint], transport={"auth": {"usrpwd": auth}})
    config = experiment(tmp_path, zfile)

    def credentials(name: str, mode: str, password: str | None) -> Path:
        extra = {} if password is None else {"transport": {"auth": {"usrpwd": {"user": "monitor",
                                                                                "password": password}}}}
        return zenoh_file(tmp_path / f"{name}.json5", mode=mode, connect=[endpoint], **extra)

    telemetry = tm.start_telemetry(config)
    sessions: dict[str, zenoh.Session] = {}
    got = {name: Received() for name in ("right", "wrong", "none")}
    try:
        for name, password in (("right", "right-password"), ("wrong", "guess"), ("none", None)):
            sessions[name] = tm.open_subscriber(None, credentials(name, "peer", password))  # peers open anyway
            sessions[name].declare_subscriber(f"{PREFIX}/*", got[name])
        with pytest.raises(tm.TelemetryError, match="cannot open a Zenoh session"):  # a client cannot connect
            tm.open_subscriber(None, credentials("wrong-client", "client", "guess"))
        assert wait_for(lambda: telemetry.subscribed)
        run_passes(config, telemetry, 2)
        assert wait_for(lambda: got["right"].states()[-1:] == [("stopped", 2)])
        assert len(got["right"].on("iteration")) == 2 and len(got["right"].on("profile")) == 2
        for name in ("wrong", "none"):
            replies = list(sessions[name].get(f"{PREFIX}/history/**", timeout=1))
            assert got[name].messages == [] and replies == [], name
    finally:
        for session in sessions.values():
            session.close()
        telemetry.close()


# -- starting, from the command line -------------------------------------------------------------


def cli_config(tmp_path: Path, port: int, required: bool) -> Path:
    text = var_beside((CONFIGS / "sim.toml").read_text()).replace("duration = 6.283185307179586", "duration = 0.5")
    zfile = zenoh_file(tmp_path / "z.json5", listen=[f"tcp/127.0.0.1:{port}"])
    path = tmp_path / "c.toml"
    text = text.replace('plots_dir = "var/plots"', 'plots_dir = "var/plots"\nplots = false')
    path.write_text(text + f'\n[telemetry]\nenabled = true\nzenoh_config = "{zfile.name}"\n'
                    f"required = {'true' if required else 'false'}\n")
    return path


@pytest.fixture
def taken_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def test_a_taken_port_is_a_warning_and_the_run_goes_on(tmp_path, monkeypatch, taken_port, caplog) -> None:
    monkeypatch.chdir(tmp_path)
    with caplog.at_level(logging.WARNING, logger="railc_hil.telemetry.publisher"):
        assert cli.main(["run", "--config", str(cli_config(tmp_path, taken_port, False)), "--iterations", "2"]) == 0
    (warning,) = [r.getMessage() for r in caplog.records if r.name == "railc_hil.telemetry.publisher"]
    assert f"127.0.0.1:{taken_port}: Address already in use" in warning and "goes on without telemetry" in warning
    with Store(tmp_path / "var/railc-hil.sqlite") as store:
        assert [r.status for r in store.runs()] == ["completed"]


def test_required_telemetry_that_cannot_start_stops_before_any_motion(tmp_path, monkeypatch, taken_port,
                                                                       capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", "--config", str(cli_config(tmp_path, taken_port, True))]) == 2
    err = capsys.readouterr().err
    assert "error: telemetry could not start:" in err and "Address already in use" in err
    assert "(telemetry.required = true)" in err
    assert not (tmp_path / "var").exists()  # no store opened, no backend created, nothing moved


def test_daemon_monitor_fetch_profile_and_resume(tmp_path) -> None:
    """The commands as processes: `monitor` started before the daemon waits for it and follows
    it, `fetch-profile` saves a profile that `run --profile` continues from; the daemon runs until
    stopped (so fetch-profile, however slow to start on a loaded machine, finds it up) and exits on
    SIGTERM, the monitor on Ctrl-C, both with status 0."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    config = cli_config(tmp_path, port, True)
    config.write_text(config.read_text() + "[service]\npasses = 0\nperiod = 0.8\n")

    def railc(*args: str) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", *args], cwd=tmp_path, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    mon = railc("monitor", "--connect", endpoint, "--robot", "deicer")
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(mon.stdout), daemon=True)
    reader.start()
    daemon = railc("daemon", "--config", str(config))
    procs = [mon, daemon]
    watcher: list[zenoh.Session] = []
    try:

        def reachable() -> bool:
            try:
                watcher.append(tm.open_subscriber(endpoint, None))
                return True
            except tm.TelemetryError:
                return False

        assert wait_for(reachable, 30), daemon.stderr.read() if daemon.poll() is not None else "daemon not up"
        first = Received()
        watcher[0].declare_subscriber(f"{PREFIX}/iteration", first)
        assert wait_for(lambda: len(first.messages) >= 1, 20)
        fetched = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "fetch-profile", "--connect", endpoint,
                                  "-o", "learned.npz"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert fetched.returncode == 0, fetched.stderr
        assert "learned.npz: profile of run 1 iteration" in fetched.stdout
        assert wait_for(lambda: any("deicer/arm run 1:    2  " in line for line in lines), 30), "".join(lines)
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(timeout=30) == 0, daemon.stderr.read()
        assert wait_for(lambda: any("GONE" in line for line in lines), 10), "".join(lines)
        mon.send_signal(signal.SIGINT)
        assert mon.wait(timeout=10) == 0, mon.stderr.read()
    finally:
        for session in watcher:
            session.close()
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    reader.join(5)
    out = "".join(lines)
    with Store(tmp_path / "var/railc-hil.sqlite") as store:
        passes = len(store.summaries(1))
    assert passes >= 3
    for i in range(passes):
        assert f"deicer/arm run 1: {i:4d}  " in out
    assert out.count("deicer/arm run 1: joints q1 [rad], q2 [rad], d3 [m]; law railc") == 1  # its descriptor
    assert out.count("deicer/arm run 1: ") == passes + 1  # and live or from history, each pass once
    assert "deicer/arm: stopped run 1 pass " in out and "deicer/arm: GONE" in out and "ALERT" not in out

    profile = read_profile(tmp_path / "learned.npz")
    with Store(tmp_path / "var/railc-hil.sqlite") as store:
        stored: StoredProfile = store.profile(1, profile.iteration)
    assert profile.feedforward.tobytes() == stored.feedforward.tobytes() and profile.run_id == 1
    resumed = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(config), "--profile",
                              "learned.npz", "--iterations", str(profile.iteration + 2)],
                             cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert resumed.returncode == 0, resumed.stderr
    assert f"continuing at iteration {profile.iteration + 1}" in resumed.stdout


def test_fetch_profile_then_run_profile_keeps_the_guards_reduced_gain(tmp_path, monkeypatch) -> None:
    """The profile leaves the session once: when the divergence guard halves alpha, the profile
    the session commits carries the halved gain, telemetry's history serves that very profile,
    `fetch-profile` saves it and `run --profile` starts from it at the reduced gain, not at the
    config's alpha = 3 (a profile rebuilt from the law for telemetry lost it)."""
    monkeypatch.chdir(tmp_path)
    port = free_port()
    zfile = zenoh_file(tmp_path / "z.json5", listen=[f"tcp/127.0.0.1:{port}"])
    data = tomllib.loads(shipped("guard-demo.toml"))  # with room to diverge, as test_guard's: growth trips it
    data["timing"]["duration"] = 1.0
    data["safety"].update(position_min=[-50.0] * 3, position_max=[50.0] * 3, following_error_max=[50.0] * 3,
                          velocity_max=[500.0] * 3)
    data["limits"]["command"] = [1e4] * 3
    data["learning"]["guard"]["recover_aborts"] = False
    data["output"]["plots"] = False
    data["telemetry"] = {**data["telemetry"], "enabled": True, "zenoh_config": zfile.name}
    path = tmp_path / "guard.toml"
    path.write_text(tomli_w.dumps(data))
    config = parse_config(path.read_text(), str(path), tmp_path)
    telemetry = tm.start_telemetry(config)
    try:
        assert isinstance(telemetry, tm.Telemetry)
        run = run_passes(config, telemetry, 4)
        assert any("alpha 3 -> 1.5" in (s.guard or "") for s in run.summaries), [s.guard for s in run.summaries]
        assert cli.main(["fetch-profile", "--connect", f"tcp/127.0.0.1:{port}", "-o", "learned.npz"]) == 0
    finally:
        telemetry.close()
    fetched = read_profile(tmp_path / "learned.npz")
    with Store(config.store.path) as store:
        committed = store.profile(run.run_id, fetched.iteration)
        assert fetched.iteration == store.last_completed(run.run_id).iteration == 3
    assert fetched.feedforward.tobytes() == committed.feedforward.tobytes()
    assert fetched.learning_gain == committed.learning_gain == 1.5
    assert cli.main(["run", "--config", str(path), "--profile", "learned.npz", "--iterations", "5"]) == 0
    with Store(config.store.path) as store:
        (resumed,) = [r for r in store.runs() if r.id != run.run_id]
        assert resumed.descriptor.law.learning_gain == 1.5  # the law started at the fetched gain
        assert store.profile(resumed.id, 4).learning_gain == 1.5
