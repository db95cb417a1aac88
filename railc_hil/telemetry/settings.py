"""The [telemetry] section, owned here and composed into the config by railc_hil.app.config, so
telemetry depends on no layer above it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Protocol

from pydantic import BaseModel, ConfigDict, Field, PositiveInt

KeyChunk = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")]  # one Zenoh key chunk, no wildcards


class TelemetrySection(BaseModel):
    """Zenoh telemetry (railc_hil/telemetry/publisher.py, docs/telemetry.md), publish-only. ``zenoh_config``
    (relative to this file's folder) goes to zenoh.Config.from_file as it is: TLS, user/password
    and access control are Zenoh's own. Unset: peer mode, no multicast scouting, listening on
    tcp/127.0.0.1:7447 only. A failure to start is a warning unless ``required``; a name another
    session holds alive already is refused unless ``unique_name`` is false."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: bool = False
    robot: KeyChunk = "deicer"  # key space railc/@v1/<robot>/<arm>/...
    arm: KeyChunk = "arm"
    zenoh_config: Path | None = None
    sample_rate: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 50.0  # Hz of live samples; 0: none
    queue_size: PositiveInt = 4096  # per queue (events, samples); full: the oldest is dropped and counted
    required: bool = False
    unique_name: bool = True  # refuse to start while another session holds railc/@v1/<robot>/<arm>/alive


class _StorePath(Protocol):
    @property
    def path(self) -> Path: ...


class TelemetryConfig(Protocol):
    """What starting telemetry reads of the config: its section and the store the history is served from."""

    @property
    def telemetry(self) -> TelemetrySection: ...

    @property
    def store(self) -> _StorePath: ...
