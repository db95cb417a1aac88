"""`railc-hil foxglove`: the fleet's telemetry, bridged from Zenoh to Foxglove's WebSocket
protocol with the foxglove-sdk package, so Foxglove opens it live (Open connection ->
ws://HOST:8765). Per arm, topics are created when the arm is first seen:

    /<robot>/<arm>/q        foxglove.JointStates   per joint: position q (rad, m), velocity qdot
    /<robot>/<arm>/e        foxglove.JointStates   per joint: position e = q_d - q (rad, m)
    /<robot>/<arm>/command  foxglove.JointStates   per joint: effort u, the command after limits (N·m, N;
                                                   rad/s, m/s in velocity mode)
    /<robot>/<arm>/H        foxglove.Grid          the learned feed-forward: one row, a cell per
                                                   sample (cell_size.x = Ts), a float64 field per joint;
                                                   data is the profile's raw bytes, unchanged
    /<robot>/<arm>/pass     JSON (JSON Schema)     each pass summary, the Zenoh iteration message
    /<robot>/<arm>/log      foxglove.Log           state changes, the robot's alerts (ERROR, WARNING)

Joints are named as the run's descriptor names them (its ``run/<r>`` message, or the profile's
attachment); j1..jn until it came. A pass summary has no well-known schema: it is sent as the
JSON the robot publishes, with a JSON Schema of its fields, which Foxglove's Plot and Raw
Messages panels read. Sample times are the pass start's wall time (the ``running`` status, or
the first sample's arrival when the samples come first) plus the sample's t, so a pass plots at
its own rate whatever the batching.
Read-only: nothing reaches a robot.
"""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import foxglove
import numpy as np
import zenoh
from foxglove.channels import GridChannel, JointStatesChannel, LogChannel
from foxglove.messages import (
    Grid,
    JointState,
    JointStates,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Timestamp,
    Vector2,
)

from railc_hil.data.store import StoredProfile
from railc_hil.telemetry.monitor import Feed, generic_joints, open_waiting, printable, split_key
from railc_hil.telemetry.publisher import TelemetryError, arm_prefix, decode_profile

NUMBERS = {"type": "array", "items": {"type": ["number", "null"]}}
PASS_SCHEMA = {
    "type": "object", "title": "railc-hil pass summary (docs/telemetry.md, iteration)",
    "properties": {"run_id": {"type": "integer"}, "summary": {"type": "object", "properties": {
        "iteration": {"type": "integer"}, "law": {"type": "string"}, "status": {"type": "string"},
        "reason": {"type": ["string", "null"]}, "max_abs_error": NUMBERS, "rms_error": NUMBERS,
        "peak_torque": NUMBERS, "saturated_samples": NUMBERS, "kp": NUMBERS, "kd": NUMBERS,
        "reset_error": NUMBERS, "timing": {"type": ["object", "null"]}}}},
}


def stamp(seconds: float) -> Timestamp:
    return Timestamp.from_epoch_secs(seconds)


@dataclass
class ArmTopics:
    """One arm's Foxglove channels and the wall time its running pass started."""

    q: JointStatesChannel
    e: JointStatesChannel
    command: JointStatesChannel
    H: GridChannel  # noqa: N815 (the profile's name in the paper and the docs)
    passes: foxglove.Channel
    log: LogChannel
    pass_start: dict[tuple[int, int], float] = field(default_factory=dict)


class Bridge:
    """Zenoh -> Foxglove for the arms under ``robot``/``arm`` (wildcards allowed), into
    ``context`` (the server's). ``run`` applies the feed until ``stop`` is set."""

    def __init__(self, session: zenoh.Session, context: foxglove.Context, robot: str = "*", arm: str = "*") -> None:
        self.context = context
        self.lock = threading.Lock()
        self.arms: dict[str, ArmTopics] = {}
        self.stop = threading.Event()
        self.feed = Feed(session, robot, arm)
        self._profiles = session.declare_subscriber(f"{arm_prefix(robot, arm)}/profile", self._on_profile)

    def topics(self, robot: str, arm: str) -> ArmTopics:
        name = f"{printable(robot)}/{printable(arm)}"
        with self.lock:
            if name not in self.arms:
                base, ctx = f"/{name}", self.context
                self.arms[name] = ArmTopics(
                    q=JointStatesChannel(f"{base}/q", context=ctx), e=JointStatesChannel(f"{base}/e", context=ctx),
                    command=JointStatesChannel(f"{base}/command", context=ctx),
                    H=GridChannel(f"{base}/H", context=ctx),
                    passes=foxglove.Channel(f"{base}/pass", schema=PASS_SCHEMA, context=ctx),
                    log=LogChannel(f"{base}/log", context=ctx))
            return self.arms[name]

    def run(self) -> None:
        while not self.stop.is_set():
            event, lines = self.feed.next(0.25)
            if event is not None and event[0] != "error":
                self.publish(event, lines)

    def publish(self, event: tuple, lines: list[str]) -> None:
        kind, robot, arm, data = event
        topics = self.topics(robot, arm)
        now = time.time()
        if kind == "samples":
            view = self.feed.state.views.get((printable(robot), printable(arm)))
            names = view.joint_names(data[2]["q"].shape[1]) if view is not None and len(data[2]) else []
            self._samples(topics, *data, names)
        elif kind == "iteration":
            topics.passes.log(data, log_time=time.time_ns())
        elif kind == "status" and data.get("state") == "running":
            # setdefault: samples that outran this status have anchored the pass already
            topics.pass_start.setdefault((data.get("run_id"), data.get("iteration")), float(data.get("time") or now))
        for line in lines:
            level = LogLevel.Error if line.startswith("ALERT") else (
                LogLevel.Warning if line.startswith("WARNING") else LogLevel.Info)
            topics.log.log(Log(timestamp=stamp(now), level=level, message=printable(line),
                               name=f"railc-hil/{printable(robot)}/{printable(arm)}"), log_time=int(now * 1e9))

    @staticmethod
    def _samples(topics: ArmTopics, run_id: int, iteration: int, records: np.ndarray, names: list[str]) -> None:
        if len(records) == 0:
            return
        # status and samples travel on keys of their own: when the samples come first, the pass
        # is anchored at the first sample's arrival, so a pass keeps its samples' own spacing
        start = topics.pass_start.setdefault((run_id, iteration), time.time() - float(records[0]["t"]))
        n = records["q"].shape[1]
        for rec in records:
            at = start + float(rec["t"])
            when, ns = stamp(at), int(at * 1e9)
            q, qdot, e, u = (rec[f].tolist() for f in ("q", "qdot", "e", "u"))
            topics.q.log(JointStates(timestamp=when, joints=[
                JointState(name=names[j], position=q[j], velocity=qdot[j]) for j in range(n)]), log_time=ns)
            topics.e.log(JointStates(timestamp=when, joints=[
                JointState(name=names[j], position=e[j]) for j in range(n)]), log_time=ns)
            topics.command.log(JointStates(timestamp=when, joints=[
                JointState(name=names[j], effort=u[j]) for j in range(n)]), log_time=ns)

    def _on_profile(self, sample: zenoh.Sample) -> None:
        """A Zenoh thread: the learned profile as a Grid (channel logging is thread-safe)."""
        try:
            robot, arm, _ = split_key(str(sample.key_expr))
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            profile, descriptor = decode_profile(sample.payload.to_bytes(), attachment)
        except TelemetryError:
            return  # a malformed or unverifiable profile is not shown
        n = profile.feedforward.shape[1]
        names = [printable(name) for name in descriptor.joint_names] if descriptor is not None else generic_joints(n)
        self.topics(robot, arm).H.log(profile_grid(profile, f"{printable(robot)}/{printable(arm)}", names),
                                      log_time=time.time_ns())

    def close(self) -> None:
        self.stop.set()
        self._profiles.undeclare()
        self.feed.close()


def profile_grid(profile: StoredProfile, frame: str, names: list[str]) -> Grid:
    """H (samples x axes, float64) as a one-row Grid, bytes unchanged: cell k is t = k·Ts, a
    field per joint named ``names[j]``."""
    h = np.ascontiguousarray(profile.feedforward, dtype="<f8")
    n_samples, n_axes = h.shape
    fields = [PackedElementField(name=names[j], offset=8 * j, type=PackedElementFieldNumericType.Float64)
              for j in range(n_axes)]
    return Grid(timestamp=stamp(time.time()), frame_id=frame, column_count=n_samples,
                cell_size=Vector2(x=profile.sample_time, y=1.0), row_stride=8 * n_axes * n_samples,
                cell_stride=8 * n_axes, fields=fields, data=h.tobytes())


def serve(session: zenoh.Session, host: str, port: int, stop: threading.Event,
          ready: Any = None) -> None:
    """The Foxglove server on host:port bridging ``session`` until ``stop`` is set;
    ``ready(port)`` is called once it listens (port 0: any free port)."""
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name="railc-hil", host=host, port=port, context=context)
    except RuntimeError as exc:  # FoxgloveError: the port is taken, the address is not ours
        raise TelemetryError(f"foxglove --listen {host}:{port}: {exc}") from exc
    bridge = Bridge(session, context)
    worker = threading.Thread(target=bridge.run, name="railc-foxglove", daemon=True)
    worker.start()
    try:
        if ready is not None:
            ready(server.port)
        stop.wait()
    finally:
        bridge.close()
        worker.join(5)
        server.stop()


def cmd_foxglove(args: argparse.Namespace) -> int:
    session = open_waiting(args.connect, args.zenoh_config, None)
    stop = threading.Event()
    try:
        host, port = args.listen
        serve(session, host, port, stop, ready=lambda p: print(f"foxglove: ws://{host}:{p} (Ctrl-C quits)", flush=True))
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return 0
