"""`railc-hil foxglove`: a robot through a router, bridged to Foxglove's WebSocket protocol;
a WebSocket client (as Foxglove is) subscribes to the arm's topics and decodes every message
with the schemas the server advertised: q, e and the command are the loop's values, H the
learned profile's bytes, the pass summaries the robot's own JSON."""

from __future__ import annotations

import base64
import json
import struct
import threading

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

from railc_hil.app import cli
from railc_hil.data.store import Store
from railc_hil.telemetry import publisher as tm
from railc_hil.web.foxglove import PASS_SCHEMA, serve
from tests.fleet_rig import robot_config, router, watcher
from tests.test_telemetry_zenoh import run_passes, wait_for

TOPICS = ("q", "e", "command", "H", "pass", "log")
MESSAGE_DATA = struct.Struct("<BIQ")  # opcode 0x01, subscription id, receive time (ns)


def decoder(channel: dict):
    """A function payload -> message for an advertised channel (protobuf from its descriptor set)."""
    if channel["encoding"] == "json":
        return json.loads
    assert channel["encoding"] == "protobuf"
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return cls.FromString


@pytest.mark.parametrize(("arm", "joints"), [("sim.toml", ["q1", "q2", "d3"]),
                                             ("scara-4joint.toml", ["shoulder", "elbow", "quill", "wrist"])])
def test_a_websocket_client_subscribes_and_decodes_every_topic(tmp_path, arm, joints) -> None:
    """Every topic of the de-icing arm and of a four-joint SCARA, each joint named as its run's
    descriptor names it, in JointStates and in H's Grid fields."""
    with router() as endpoint, watcher(endpoint) as session:
        stop, ports = threading.Event(), []
        bridge = threading.Thread(target=serve, args=(session, "127.0.0.1", 0, stop, ports.append), daemon=True)
        bridge.start()
        config = robot_config(tmp_path, "r1", endpoint, config=arm, sample_rate=100.0)
        telemetry = tm.start_telemetry(config)
        try:
            assert wait_for(lambda: bool(ports))
            with connect(f"ws://127.0.0.1:{ports[0]}", subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
                assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
                channels: dict[str, dict] = {}
                while len([t for t in channels if t.startswith("/r1/arm/")]) < len(TOPICS):
                    message = ws.recv(timeout=10)
                    if isinstance(message, str) and json.loads(message)["op"] == "advertise":
                        channels.update({c["topic"]: c for c in json.loads(message)["channels"]})
                wanted = {f"/r1/arm/{t}": channels[f"/r1/arm/{t}"] for t in TOPICS}
                pass_channel = wanted.pop("/r1/arm/pass")
                assert {t: c["schemaName"] for t, c in wanted.items()} == {
                    "/r1/arm/q": "foxglove.JointStates", "/r1/arm/e": "foxglove.JointStates",
                    "/r1/arm/command": "foxglove.JointStates", "/r1/arm/H": "foxglove.Grid",
                    "/r1/arm/log": "foxglove.Log"}
                assert (pass_channel["encoding"], pass_channel["schemaEncoding"]) == ("json", "jsonschema")
                assert json.loads(pass_channel["schema"]) == PASS_SCHEMA
                wanted["/r1/arm/pass"] = pass_channel
                subscriptions = {k: topic for k, topic in enumerate(wanted)}
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": k, "channelId": wanted[topic]["id"]} for k, topic in subscriptions.items()]}))
                decoders = {k: decoder(wanted[topic]) for k, topic in subscriptions.items()}
                got: dict[str, list] = {topic: [] for topic in wanted}
                assert wait_for(lambda: telemetry.subscribed)
                runner = threading.Thread(target=lambda: got.setdefault("run", run_passes(config, telemetry, 2)))
                runner.start()
                while len(got["/r1/arm/pass"]) < 2 or len(got["/r1/arm/H"]) < 2:
                    message = ws.recv(timeout=20)
                    if isinstance(message, bytes) and message[0] == 1:
                        _, sub, _ = MESSAGE_DATA.unpack_from(message)
                        got[subscriptions[sub]].append(decoders[sub](message[MESSAGE_DATA.size:]))
                runner.join(30)
                while True:  # the last samples after the last summary
                    try:
                        message = ws.recv(timeout=1)
                    except TimeoutError:
                        break
                    if isinstance(message, bytes) and message[0] == 1:
                        _, sub, _ = MESSAGE_DATA.unpack_from(message)
                        got[subscriptions[sub]].append(decoders[sub](message[MESSAGE_DATA.size:]))
        finally:
            telemetry.close()
            stop.set()
            bridge.join(10)
    run = got["run"]
    with Store(config.store.path) as store:
        signals = [store.signals(run.run_id, i) for i in range(2)]
        profiles = store.profiles(run.run_id)
        uuid = store.uuid
    every = 10  # 100 Hz at Ts = 1 ms
    expected = {name: np.concatenate([s[name][::every] for s in signals]) for name in ("q", "qdot", "e", "tau")}
    for topic, fields in (("q", (("position", "q"), ("velocity", "qdot"))), ("e", (("position", "e"),)),
                          ("command", (("effort", "tau"),))):
        messages = got[f"/r1/arm/{topic}"]
        assert len(messages) == len(expected["q"]), topic  # every sample, nothing lost on loopback
        assert [j.name for j in messages[0].joints] == joints  # the run's joints, by name
        for attribute, signal in fields:
            values = np.array([[getattr(j, attribute) for j in m.joints] for m in messages])
            assert np.array_equal(values, expected[signal]), (topic, attribute)
        stamps = [m.timestamp.seconds + m.timestamp.nanos * 1e-9 for m in messages[:len(messages) // 2]]
        assert np.allclose(np.diff(stamps), every * 1e-3, atol=2e-6)  # pass start + t: the samples' own rate
    grids = got["/r1/arm/H"]
    for grid, profile in zip(grids, profiles):
        assert grid.data == profile.feedforward.astype("<f8").tobytes()  # the profile's bytes, unchanged
        assert grid.column_count == 500 and grid.cell_stride == 8 * len(joints) and abs(grid.cell_size.x - 1e-3) < 1e-15
        assert [f.name for f in grid.fields] == joints
        assert [f.offset for f in grid.fields] == [8 * j for j in range(len(joints))]
    assert [json.dumps(m, separators=(",", ":")).encode() for m in got["/r1/arm/pass"]] == [
        tm.iteration_payload(run.run_id, s, uuid) for s in run.summaries]
    logs = [m.message for m in got["/r1/arm/log"]]
    assert "r1/arm: running run 1 pass 0" in logs and "r1/arm: stopped run 1 pass 2" in logs


def test_a_taken_port_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    import socket

    with socket.socket() as taken, router() as endpoint:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert cli.main(["foxglove", "--listen", f"127.0.0.1:{port}", "--connect", endpoint]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: foxglove --listen 127.0.0.1:{port}: ") and "in use" in err[0]


@pytest.mark.parametrize("listen", ["8765", "host:port", ":1"])
def test_a_bad_listen_address_is_refused(listen, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main(["foxglove", "--listen", listen])
    assert exit_.value.code == 2 and "is not HOST:PORT" in capsys.readouterr().err
