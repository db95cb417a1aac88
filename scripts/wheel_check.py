"""What scripts/wheel-check runs inside the fresh venv, from a folder outside the checkout: the
installed wheel (not the checkout) must have everything it reads at run time."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from importlib.metadata import version
from pathlib import Path

import can

import railc_hil
from drivers.canopen.options import EDS
from drivers.modbus.map import load_register_map
from drivers.modbus.rtu import ModbusOptions
from railc_hil import compiled
from railc_hil.app.assemble import emulator_info, make_law, make_reference, make_session
from railc_hil.app.config import parse_config
from sim_backend.canopen.drives import create_emulator
from sim_backend.dmc2610.host import build_library
from sim_backend.modbus.slave import SlaveOptions

SHORT = "[timing]\nduration = 0.3\n"


def check(what: str, ok: bool, why: str = "") -> None:
    print(f"wheel-check: {what}: {'ok' if ok else 'FAILED'}", flush=True)
    if not ok:
        print(why, file=sys.stderr)
        sys.exit(1)


def check_compiled_build(venv: Path) -> None:
    """The wheel carries the compiled tick path and a run uses it: every module of the list is
    the wheel's extension, and a process that asks for the interpreted build gets the sources."""
    found = compiled.build()
    check(f"compiled tick path ({found.reason or 'built with the wheel'})", found.compiled)
    import railc_hil.runtime.loop  # noqa: F401  (the list, imported: what a run imports)
    import sim_backend.native_plant  # noqa: F401

    files = compiled.loaded()
    check("every module of the tick path is the wheel's compiled extension", set(files) == set(compiled.COMPILED)
          and all(f.endswith(".so") and Path(f).is_relative_to(venv) for f in files.values()), str(files))
    code = "from railc_hil import compiled; import railc_hil.runtime.loop; print(compiled.loaded())"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, compiled.INTERPRETED_ENV: "1"})
    check("RAILC_HIL_INTERPRETED=1 runs the sources", done.returncode == 0 and ".so" not in done.stdout, done.stderr)


def main() -> int:
    venv = Path(sys.prefix)
    check(f"railc_hil imported from the venv ({railc_hil.__file__})", Path(railc_hil.__file__).is_relative_to(venv))
    check_compiled_build(venv)
    cli = [str(venv / "bin" / "railc-hil")]
    done = subprocess.run([*cli, "--version"], capture_output=True, text=True)
    check("railc-hil --version", done.stdout.strip() == f"railc-hil {version('railc-hil')}")
    Path("robot.toml").write_text(SHORT)
    done = subprocess.run([*cli, "run", "--config", "robot.toml", "--iterations", "2", "--json"], capture_output=True,
                          text=True)
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    completed = [r["status"] for r in rows] == ["completed"] * 2
    check("railc-hil run (sim, store, plots)", done.returncode == 0 and completed, done.stderr)
    listed = subprocess.run([*cli, "runs", "--config", "robot.toml"], capture_output=True)
    check("railc-hil runs", listed.returncode == 0)

    check(f"default EDS inside the venv ({EDS})", EDS.is_file() and EDS.is_relative_to(venv))
    for options in (ModbusOptions(ports=["x"] * 3), SlaveOptions()):
        regmap = load_register_map(options.map)
        check(f"default register map of {type(options).__name__}", len(regmap.axes) == 3
              and options.map.is_relative_to(venv))
    with tempfile.TemporaryDirectory() as build:
        check("emulated DMC2610 built from the installed C source", build_library(Path(build)).is_file())

    socket = Path(tempfile.mkdtemp()) / "emulator.sock"
    config = parse_config(SHORT + '[backend]\nname = "can"\n[backend.options]\ninterface = "virtual"\n'
                          f'channel = "wheel-check"\n[emulator]\ncontrol = "{socket}"\n')
    bus = can.Bus(interface="virtual", channel="wheel-check")
    emulator = create_emulator(emulator_info(config), bus).start()
    try:
        reference = make_reference(config)
        (summary,) = make_session(config, reference, make_law(config, reference.n_samples)).run(1)
    finally:
        emulator.stop()
    check("a CAN pass against the emulated drives (default EDS on both sides)", summary.status == "completed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
