"""Backends are found through the entry-point group ``railc_hil.backends`` (name -> factory),
the way python-can finds its interfaces: the core never imports a driver, and a third party
adds one by installing a package."""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points

from railc_hil.axes import AxisGroup
from railc_hil.config import Config

GROUP = "railc_hil.backends"
BackendFactory = Callable[[Config], AxisGroup]


class BackendError(RuntimeError):
    pass


def available() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=GROUP))


def create_backend(config: Config) -> AxisGroup:
    name = config.backend.name
    found = [ep for ep in entry_points(group=GROUP) if ep.name == name]
    if not found:
        raise BackendError(f"backend.name: no backend {name!r}; installed: {', '.join(available()) or 'none'}")
    factory: BackendFactory = found[0].load()
    return factory(config)
