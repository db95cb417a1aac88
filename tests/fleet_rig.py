"""What the fleet tests and bench/bench_fleet.py share: a Zenoh router (eclipse-zenoh opened in
router mode, standing in for zenohd, which is not installable here) on tcp/127.0.0.1, robots'
telemetry connected to it, and sessions of watchers. Multicast scouting is off everywhere."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import zenoh

from tests.test_telemetry_zenoh import experiment, free_port, zenoh_file

__all__ = ["experiment", "free_port", "robot_config", "router", "router_config", "watcher", "zenoh_file"]


def router_config(port: int, **extra: object) -> zenoh.Config:
    """Router mode, listening on tcp/127.0.0.1:``port`` only, no scouting."""
    return zenoh.Config.from_json5(json.dumps({
        "mode": "router", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "connect": {"endpoints": []}, **extra}))


@contextmanager
def router(port: int | None = None, **extra: object) -> Iterator[str]:
    """A router in this process for the ``with`` block; yields its endpoint."""
    port = port or free_port()
    session = zenoh.open(router_config(port, **extra))
    try:
        yield f"tcp/127.0.0.1:{port}"
    finally:
        session.close()


def robot_config(tmp: Path, name: str, endpoint: str, mode: str = "peer", extra: str = "", config: str = "sim.toml",
                 **telemetry: object):
    """Shipped ``config`` (configs/sim.toml: the de-icing arm) as robot ``name`` whose telemetry
    connects to the router at ``endpoint`` (listening nowhere), with its store in tmp/name/ and
    ``extra`` TOML merged in."""
    folder = tmp / name
    folder.mkdir(parents=True, exist_ok=True)
    zfile = zenoh_file(folder / "z.json5", mode=mode, connect=[endpoint])
    return experiment(folder, zfile, extra=extra, config=config, robot=name, **telemetry)


@contextmanager
def watcher(endpoint: str, zenoh_config: Path | None = None) -> Iterator[zenoh.Session]:
    """A client-mode session to ``endpoint``, closed after the block."""
    from railc_hil.telemetry.publisher import open_subscriber

    session = open_subscriber(endpoint, zenoh_config)
    try:
        yield session
    finally:
        session.close()
