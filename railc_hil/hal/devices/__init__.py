"""Device descriptions the drivers and the emulators both read, shipped inside the package so
that an installed wheel has them as a checkout does (configs/ links to them):

    dcs303.eds           the DCS303's CiA 402 object dictionary (drivers/canopen, sim_backend/canopen)
    dcs303-modbus.toml   the DCS303's assumed Modbus RTU register map (drivers/modbus, sim_backend/modbus)
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def device_file(name: str) -> Path:
    """The shipped file ``name``, found through importlib.resources (pip installs packages as
    folders, so the resource is a real file with a path)."""
    return Path(str(files(__name__) / name))
