"""``[backend.options]`` of the CAN backend: its own pydantic model, unknown keys refused, every
error reported with its TOML path (``backend.options.<key>: ...``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from railc_hil.hal.description import HardwareInfo
from railc_hil.hal.devices import device_file
from railc_hil.hal.registry import BackendError, validated_options

EDS = device_file("dcs303.eds")
NodeId = Annotated[int, Field(ge=1, le=127)]
Seconds = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class CanOptions(BaseModel):
    """Unset ``interface`` / ``channel`` / ``bitrate`` are taken from python-can's own
    configuration (``~/.canrc``, ``can.ini``, the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
    ``CAN_BITRATE`` variables), as any python-can program does."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    interface: str | None = None
    channel: str | int | None = None
    bitrate: Annotated[int, Field(gt=0)] | None = None
    eds: Path = EDS  # a relative path in a config is taken from the config file's folder
    node_ids: list[NodeId] = [1, 2, 3]  # q1, q2, d3
    heartbeat_period: Seconds = 0.1  # producer time written to each drive's 0x1017
    heartbeat_timeout: Seconds = 0.3  # no heartbeat for this long: a communication fault
    # loss of master (docs/can.md): our own heartbeat, COB-ID 0x700 + master_node_id, sent every
    # master_heartbeat_period by python-can's periodic send of this process; each drive's 0x1016
    # consumer times out after master_heartbeat_timeout without it and reacts by 0x6007
    master_node_id: NodeId = 0x7F
    master_heartbeat_period: Seconds = 0.02
    # 0.5 s: on SocketCAN the kernel's broadcast manager sends the heartbeat on time, but on the
    # virtual and udp interfaces it is a Python thread that a loaded 2-core host stalls for
    # 100 ms and more, which tripped healthy runs at 0.1 s
    master_heartbeat_timeout: Seconds = 0.5
    abort_connection_option: Literal[1, 2, 3] = 2  # 0x6007: 1 fault, 2 disable voltage, 3 quick stop
    # all SYNC TPDOs must be in this long after the SYNC; unset: 0.8 of the sample time with a
    # real-time clock (SYNC leaves at the end of a tick, the TPDOs are needed at the start of the
    # next one, and 7 frames of a 1 kHz cycle alone take up to 0.75 ms of a 1 Mbit/s bus), 0.5 s
    # with a stepped clock (lockstep: the emulator's answer, not the bus, paces the loop, and on a
    # loaded two-core machine a collection or the scheduler can hold it past 0.1 s)
    feedback_deadline: Seconds | None = None
    sdo_timeout: Seconds = 0.3
    boot_timeout: Seconds = 2.0  # boot-up message after NMT reset communication
    state_timeout: Seconds = 0.5  # each CiA 402 state change and the switch to mode 10
    # duplicate SYNC TPDOs and foreign SYNCs tolerated per pass; one more aborts the pass, whose
    # feedback can then no longer be trusted (drivers/canopen/integrity.py)
    suspect_frames: Annotated[int, Field(ge=0)] = 3
    # the run's traffic, both directions, into this file through python-can's can.Logger (format by
    # extension: .blf, .asc, .log, ...), "{run}" replaced by the run id, pass boundaries as markers
    capture: Path | None = None

    @model_validator(mode="after")
    def _check(self) -> CanOptions:
        if len(set(self.node_ids)) != len(self.node_ids):
            raise ValueError(f"node_ids: must be distinct, got {self.node_ids}")
        if self.heartbeat_timeout <= self.heartbeat_period:
            raise ValueError(f"heartbeat_timeout: {self.heartbeat_timeout:g} s must exceed heartbeat_period "
                             f"{self.heartbeat_period:g} s")
        if round(self.heartbeat_period * 1000) < 1 or self.heartbeat_period > 65.535:
            raise ValueError(f"heartbeat_period: {self.heartbeat_period:g} s does not fit 0x1017 (1..65535 ms)")
        if self.master_node_id in self.node_ids:
            raise ValueError(f"master_node_id: {self.master_node_id} is also a drive's node id {self.node_ids}")
        if self.master_heartbeat_timeout <= self.master_heartbeat_period:
            raise ValueError(f"master_heartbeat_timeout: {self.master_heartbeat_timeout:g} s must exceed "
                             f"master_heartbeat_period {self.master_heartbeat_period:g} s")
        if round(self.master_heartbeat_period * 1000) < 1:
            raise ValueError(f"master_heartbeat_period: {self.master_heartbeat_period:g} s is below 1 ms")
        if not 1 <= round(self.master_heartbeat_timeout * 1000) <= 0xFFFF:
            raise ValueError(f"master_heartbeat_timeout: {self.master_heartbeat_timeout:g} s does not fit 0x1016 "
                             "(1..65535 ms)")
        return self

    def consumer_heartbeat(self) -> int:
        """0x1016.1 for the drives: the master's node id in bits 16-23, the timeout in ms below."""
        return self.master_node_id << 16 | round(self.master_heartbeat_timeout * 1000)

    def deadline(self, info: HardwareInfo) -> float:
        if self.feedback_deadline is not None:
            return self.feedback_deadline
        return 0.8 * info.sample_time if info.free_running else 0.5


def parse_options(info: HardwareInfo) -> CanOptions:
    options = validated_options(CanOptions, info)
    if len(options.node_ids) != info.n_joints:
        raise BackendError(f"backend.options.node_ids: expected {info.n_joints} node ids (one per joint), "
                           f"got {len(options.node_ids)}")
    if not options.eds.is_file():
        raise BackendError(f"backend.options.eds: no object dictionary at {options.eds}")
    return options
