"""What the CAN plant emulator reads from the shared config: the bus wiring of
``[backend.options]`` (node ids, EDS, bit rate) and its own ``[emulator]`` table: mode, each
drive's commissioned parameters, the faults to inject and the path of its control socket
(sim_backend/control.py). The driver never sees the latter.

Its own models, not the driver's: the two sides share the file and the wire, not code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from railc_hil.hal.description import EmulatorInfo, HardwareInfo
from railc_hil.hal.devices import device_file
from railc_hil.hal.registry import BackendError, validated_options, validated_settings

EDS = device_file("dcs303.eds")
Pair = tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]]

FROM_BOOT = ("refuse-enable", "early-pdo", "no-master-monitoring")


class CanFault(BaseModel):
    """A fault of one drive (``axis`` 0..2). Scheduled kinds start at the SYNC that ends sample
    ``sample`` of pass ``iteration`` and last to the end of the run; ``refuse-enable``,
    ``early-pdo`` and ``no-master-monitoring`` hold from boot.

    drop-tpdo: its SYNC TPDOs are not sent; delay-tpdo: sent ``delay`` s late; emcy: one EMCY
    with error ``code``; drive-fault: the 402 state machine goes to Fault (statusword bit 3, no
    EMCY); silent: the node transmits nothing more (reception still works, like a dead
    transmitter); no-heartbeat: only the heartbeat stops; refuse-enable: Switch on disabled
    ignores every command; early-pdo: the node answers each SDO request in pre-operational with
    a stray TPDO as well (PDOs before configuration); no-master-monitoring: firmware without
    0x1016 / 0x6007, whose writes are aborted with "object does not exist".
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    kind: Literal["drop-tpdo", "delay-tpdo", "emcy", "drive-fault", "silent", "no-heartbeat", "refuse-enable",
                  "early-pdo", "no-master-monitoring"]
    axis: Annotated[int, Field(ge=0)] = 0
    iteration: Annotated[int, Field(ge=0)] = 0
    sample: Annotated[int, Field(ge=0)] = 0
    delay: Annotated[float, Field(gt=0, le=10)] = 0.01
    code: Annotated[int, Field(ge=0x1000, le=0xFFFF)] = 0x2310  # continuous over-current


class DriveParameters(BaseModel):
    """Commissioned values of one drive (its RS232 tuning port's job on the real DCS303);
    unset ones keep the EDS default."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    node_id: Annotated[int, Field(ge=1, le=127)]
    encoder_resolution: Pair | None = None  # 0x608F: increments, motor revolutions
    gear_ratio: Pair | None = None  # 0x6091: motor revolutions, shaft revolutions
    feed_constant: Pair | None = None  # 0x6092: micrometres or microradians, shaft revolutions
    rated_torque: Annotated[int, Field(gt=0)] | None = None  # 0x6076, mN·m

    def objects(self) -> dict[tuple[int, int], int]:
        out: dict[tuple[int, int], int] = {}
        for index, pair in ((0x608F, self.encoder_resolution), (0x6091, self.gear_ratio),
                            (0x6092, self.feed_constant)):
            if pair is not None:
                out[(index, 1)], out[(index, 2)] = pair
        if self.rated_torque is not None:
            out[(0x6076, 0)] = self.rated_torque
        return out


class EmulatorOptions(BaseModel):
    """``[emulator]`` of the CAN emulator. ``mode``: lockstep (one plant sample per SYNC) or
    free-running (the plant follows the wall clock); ``auto`` takes lockstep with a stepped clock
    and free-running with a real-time one. ``control``: the Unix socket of the emulator's side
    channel (pass index, ideal reset); unset, the emulator has none and the session resets by a move."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    mode: Literal["auto", "lockstep", "free-running"] = "auto"
    drives: list[DriveParameters] = []
    faults: list[CanFault] = []
    control: Path | None = None

    def lockstep(self, info: HardwareInfo) -> bool:
        return self.mode == "lockstep" or (self.mode == "auto" and not info.free_running)


class BusView(BaseModel):
    """The keys of [backend.options] the emulator shares with the driver; the rest are the driver's."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    node_ids: list[Annotated[int, Field(ge=1, le=127)]] = [1, 2, 3]
    eds: Path = EDS
    bitrate: Annotated[int, Field(gt=0)] | None = None

    @model_validator(mode="after")
    def _check(self) -> BusView:
        if len(set(self.node_ids)) != len(self.node_ids):
            raise ValueError(f"node_ids: expected distinct node ids, got {self.node_ids}")
        return self


def parse_bus_view(info: EmulatorInfo) -> tuple[BusView, EmulatorOptions]:
    """The bus as the driver's options wire it, and the emulator's own settings, checked together."""
    view, settings = validated_options(BusView, info.hardware), validated_settings(EmulatorOptions, info)
    n = info.hardware.n_joints
    if len(view.node_ids) != n:
        raise BackendError(f"backend.options.node_ids: expected {n} node ids (one per joint), got {view.node_ids}")
    if unknown := [d.node_id for d in settings.drives if d.node_id not in view.node_ids]:
        raise BackendError(f"emulator.drives: node ids {unknown} are not in backend.options.node_ids {view.node_ids}")
    if bad := [f.axis for f in settings.faults if f.axis >= n]:
        raise BackendError(f"emulator.faults: axis {bad[0]} does not exist ({n} joints)")
    if not view.eds.is_file():
        raise BackendError(f"backend.options.eds: no object dictionary at {view.eds}")
    return view, settings
