"""A stored run as MCAP, with Foxglove's well-known protobuf schemas, for Foxglove and PlotJuggler.

One topic per stored signal, each message a ``foxglove.JointStates`` at one sample (joints named
as the run's descriptor names them), the value in the field that matches what it is:

    /railc/q     position  measured q (rad / m)        /railc/qdot  velocity  measured qdot (rad/s / m/s)
    /railc/q_d   position  the reference q_d           /railc/e     position  tracking error q_d - q
    /railc/tau   effort    command applied (N·m / N)   /railc/H     effort    feed-forward H of the pass

(``tau`` and ``H`` are in the command's units: a velocity in velocity mode, still in ``effort``.)
``/railc/log`` has a ``foxglove.Log`` at each pass's end (its status, reason and max |e|, known then), which
Foxglove's Log panel lists. The passes are laid end to end from the run's creation time, each
``n_samples * Ts`` long (the store keeps no wall time of a pass; the resets between them are not
shown). Pass boundaries are MCAP metadata records ``railc-hil.pass`` (iteration, status, reason,
start_ns, end_ns, gains, max |e|), the run's own is ``railc-hil.run`` (with its joints, their
units and the whole descriptor as JSON), its config is the attachment ``config.toml`` and its
descriptor the attachment ``descriptor.json``. Needs the ``export`` extra (mcap, foxglove-schemas-protobuf).
"""

from __future__ import annotations

import json
from datetime import datetime
from typing import BinaryIO

from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from railc_hil.data.export import EXPORT_FORMAT, Progress, StoredRun
from railc_hil.data.states import PassStatus

TOPIC = "/railc/{}"
FIELDS = {"q": "position", "qdot": "velocity", "q_d": "position", "e": "position", "tau": "effort", "H": "effort"}
NS = 1_000_000_000


def _schema(writer: Writer, message: type) -> int:
    return writer.register_schema(name=message.DESCRIPTOR.full_name, encoding="protobuf",
                                  data=build_file_descriptor_set(message).SerializeToString())


def write_mcap(f: BinaryIO, run: StoredRun, progress: Progress | None = None) -> None:
    info = run.info
    writer = Writer(f, compression=CompressionType.ZSTD)
    writer.start(profile="", library="railc-hil")
    joint_states, log = _schema(writer, JointStates), _schema(writer, Log)
    channels = {name: writer.register_channel(topic=TOPIC.format(name), message_encoding="protobuf",
                                              schema_id=joint_states) for name in FIELDS}
    log_channel = writer.register_channel(topic=TOPIC.format("log"), message_encoding="protobuf", schema_id=log)
    t0 = int(datetime.fromisoformat(info.created_at).timestamp() * NS)
    step = round(info.sample_time * NS)
    span = info.n_samples * step
    d = info.descriptor
    writer.add_attachment(create_time=t0, log_time=t0, name="config.toml", media_type="application/toml",
                          data=run.config_toml.encode())
    writer.add_attachment(create_time=t0, log_time=t0, name="descriptor.json", media_type="application/json",
                          data=run.descriptor_json.encode())
    writer.add_metadata("railc-hil.run", {
        "format": EXPORT_FORMAT, "run_id": str(info.id), "law": info.law, "backend": info.backend,
        "n_axes": str(info.n_axes), "sample_time": repr(info.sample_time), "n_samples": str(info.n_samples),
        "status": info.status, "reason": info.reason or "", "created_at": info.created_at,
        "timeline": "passes end to end from created_at, n_samples * sample_time each",
        "joints": json.dumps(d.joint_names), "position_units": json.dumps(d.position_units),
        "command_mode": d.command_mode or "", "command_units": json.dumps(d.command_units),
        "descriptor": run.descriptor_json,
    })
    names = list(d.joint_names)
    sequence = 0
    for k, summary in enumerate(run.summaries):
        start = t0 + k * span
        signals = run.signals(summary.iteration)
        n = len(next(iter(signals.values()))) if signals else 0
        writer.add_metadata("railc-hil.pass", {
            "iteration": str(summary.iteration), "status": summary.status, "reason": summary.reason or "",
            "start_ns": str(start), "end_ns": str(start + n * step), "samples": str(n),
            "kp": json.dumps(summary.kp), "kd": json.dumps(summary.kd),
            "max_abs_error": json.dumps(summary.max_abs_error),
        })
        failed = summary.status != PassStatus.COMPLETED
        entry = Log(level=Log.ERROR if failed else Log.INFO, name="railc-hil",
                    message=f"pass {summary.iteration} {summary.status}"
                            + (f": {summary.reason}" if summary.reason else "")
                            + f"; max |e| {summary.max_abs_error}")
        ended = start + n * step  # what the record says is known when the pass ends (an abort: at its last sample)
        entry.timestamp.FromNanoseconds(ended)
        writer.add_message(channel_id=log_channel, log_time=ended, publish_time=ended, sequence=k,
                           data=entry.SerializeToString())
        for name, array in signals.items():
            if name not in FIELDS:
                continue
            message = JointStates()
            joints = [message.joints.add(name=j) for j in names]
            field, channel = FIELDS[name], channels[name]
            for i, row in enumerate(array.tolist()):
                t = start + i * step
                message.timestamp.seconds, message.timestamp.nanos = divmod(t, NS)
                for joint, value in zip(joints, row):
                    setattr(joint, field, value)
                writer.add_message(channel_id=channel, log_time=t, publish_time=t, sequence=sequence,
                                   data=message.SerializeToString())
                sequence += 1
        if progress is not None:
            progress.pass_done(k)
    writer.finish()
