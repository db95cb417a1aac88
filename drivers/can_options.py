"""``[backend.options]`` of the CAN backend: its own pydantic model, unknown keys refused, every
error reported with its TOML path (``backend.options.<key>: ...``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from railc_hil.backends import BackendError, validated_options
from railc_hil.config import N_AXES, Config

EDS = Path(__file__).resolve().parents[1] / "configs" / "dcs303.eds"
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
    eds: Path = EDS  # relative paths are taken from the working directory
    node_ids: list[NodeId] = [1, 2, 3]  # q1, q2, d3
    heartbeat_period: Seconds = 0.1  # producer time written to each drive's 0x1017
    heartbeat_timeout: Seconds = 0.3  # no heartbeat for this long: a communication fault
    # all SYNC TPDOs must be in this long after the SYNC; unset: 0.8 of the sample time with a
    # real-time clock (SYNC leaves at the end of a tick, the TPDOs are needed at the start of the
    # next one, and 7 frames of a 1 kHz cycle alone take up to 0.75 ms of a 1 Mbit/s bus), 0.1 s
    # with a stepped clock (lockstep: the emulator's answer, not the bus, paces the loop)
    feedback_deadline: Seconds | None = None
    sdo_timeout: Seconds = 0.3
    boot_timeout: Seconds = 2.0  # boot-up message after NMT reset communication
    state_timeout: Seconds = 0.5  # each CiA 402 state change and the switch to mode 10
    # pass index (0x5000) and ideal reset (0x5001) through the plant emulator's own objects;
    # never on real drives, which do not have them (the session then moves to q_d(0))
    emulator_hooks: bool = False
    # settings of the plant emulator on this bus (sim_backend reads them; the driver does not)
    emulator: dict[str, Any] = {}

    @model_validator(mode="after")
    def _check(self) -> CanOptions:
        if len(self.node_ids) != N_AXES:
            raise ValueError(f"node_ids: expected {N_AXES} node ids (one per axis), got {len(self.node_ids)}")
        if len(set(self.node_ids)) != len(self.node_ids):
            raise ValueError(f"node_ids: must be distinct, got {self.node_ids}")
        if self.heartbeat_timeout <= self.heartbeat_period:
            raise ValueError(f"heartbeat_timeout: {self.heartbeat_timeout:g} s must exceed heartbeat_period "
                             f"{self.heartbeat_period:g} s")
        if round(self.heartbeat_period * 1000) < 1 or self.heartbeat_period > 65.535:
            raise ValueError(f"heartbeat_period: {self.heartbeat_period:g} s does not fit 0x1017 (1..65535 ms)")
        return self

    def deadline(self, config: Config) -> float:
        if self.feedback_deadline is not None:
            return self.feedback_deadline
        return 0.8 * config.timing.sample_time if config.clock.kind == "realtime" else 0.1


def parse_options(config: Config) -> CanOptions:
    options = validated_options(CanOptions, config)
    if not options.eds.is_file():
        raise BackendError(f"backend.options.eds: no object dictionary at {options.eds}")
    return options
