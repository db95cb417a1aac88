"""What scripts/wheel-check runs inside the fresh venv, from a folder outside the checkout: the
installed wheel (not the checkout) must have everything it reads at run time."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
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
from railc_hil.web.server import STATIC, static_file
from sim_backend.canopen.drives import create_emulator
from sim_backend.dmc2610.host import build_library
from sim_backend.modbus.slave import SlaveOptions

SHORT = "[timing]\nduration = 0.3\n"
CHECKOUT = Path(__file__).resolve().parent.parent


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


def check_router(cli: list[str], venv: Path) -> None:
    """`railc-hil router` with its built-in config (the package's router.json5, its storages),
    moved to a free port, listens and ends with 0 on SIGTERM."""
    builtin = Path(railc_hil.__file__).parent / "app" / "router.json5"
    check(f"the built-in router config inside the venv ({builtin})", builtin.is_file() and builtin.is_relative_to(venv))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    router = subprocess.Popen([*cli, "router", "--listen", endpoint], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    line = router.stdout.readline()
    router.send_signal(signal.SIGTERM)
    code = router.wait(30)
    check("railc-hil router: listens with the built-in config's storages, SIGTERM ends it with 0",
          line.startswith(f"router: listening on {endpoint}; storages railc-alerts,") and code == 0,
          line + router.stderr.read())


def main() -> int:
    venv = Path(sys.prefix)
    check(f"railc_hil imported from the venv ({railc_hil.__file__})", Path(railc_hil.__file__).is_relative_to(venv))
    check_compiled_build(venv)
    cli = [str(venv / "bin" / "railc-hil")]
    done = subprocess.run([*cli, "--version"], capture_output=True, text=True)
    check("railc-hil --version", done.stdout.strip() == f"railc-hil {version('railc-hil')}")
    here = Path.cwd()
    state = here.parent / "state"  # scripts/wheel-check's folder, removed with it
    os.environ["STATE_DIRECTORY"] = str(state)  # what systemd's StateDirectory= sets; inherited below

    default = Path(railc_hil.__file__).parent / "app" / "default.toml"
    check(f"the built-in default config inside the venv ({default})",
          default.is_file() and default.is_relative_to(venv))
    linked = CHECKOUT / "configs" / "sim.toml"
    check("configs/sim.toml of the checkout is a link to it (one file, not two copies)",
          linked.is_symlink() and linked.resolve() == CHECKOUT / "railc_hil" / "app" / "default.toml"
          and linked.read_bytes() == default.read_bytes())
    shown = subprocess.run([*cli, "config", "show"], capture_output=True, text=True)
    of_checkout = subprocess.run([*cli, "config", "show", "--config", str(linked)], capture_output=True, text=True)
    check("railc-hil config show (no --config) prints the checkout's configs/sim.toml, in full",
          shown.returncode == 0 and shown.stdout == of_checkout.stdout
          and f'"{state}/railc-hil.sqlite"' in shown.stdout, shown.stderr + of_checkout.stderr)
    done = subprocess.run([*cli, "run", "--iterations", "1", "--json", "--wait-for-plots"], capture_output=True,
                          text=True)
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    check("railc-hil run with no --config: the default, its store and plots in $STATE_DIRECTORY",
          done.returncode == 0 and [r["status"] for r in rows] == ["completed"]
          and (state / "railc-hil.sqlite").is_file() and len(list(state.glob("plots/railc-hil-*/run-1/*.png"))) == 5
          and list(here.iterdir()) == [], done.stderr)

    made = subprocess.run([*cli, "config", "init", "robot.toml"], capture_output=True, text=True)
    check("railc-hil config init robot.toml: the commented default", made.returncode == 0
          and Path("robot.toml").read_text() == default.read_text(), made.stderr)
    Path("robot.toml").write_text(SHORT)
    done = subprocess.run([*cli, "run", "--config", "robot.toml", "--iterations", "2", "--json"], capture_output=True,
                          text=True)
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    completed = [r["status"] for r in rows] == ["completed"] * 2
    check("railc-hil run --config robot.toml (sim, store, plots)", done.returncode == 0 and completed, done.stderr)
    listed = subprocess.run([*cli, "runs"], capture_output=True, text=True)
    check("railc-hil runs lists both runs of the state directory's store",
          listed.returncode == 0 and [line.split()[0] for line in listed.stdout.splitlines()[1::2]] == ["1", "2"],
          listed.stderr)
    bound = subprocess.run([*cli, "gain-bound"], capture_output=True, text=True)
    check("railc-hil gain-bound with no --config: the default's gains are stable",
          bound.returncode == 0 and "(stable)" in bound.stdout, bound.stderr)
    check("railc-hil config show prints the default plant's disturbance from pass 5",
          "[plant.disturbance]\nstart_iteration = 5\nenabled = true\n" in shown.stdout
          and "#   passes 5 on: q1: 5 sin(5 t)" in shown.stdout)

    robot = here.parent / "etc" / "robot.toml"  # a copy elsewhere: its relative store path is its folder's
    robot.parent.mkdir()
    robot.write_text(SHORT + '[store]\npath = "robot.sqlite"\n')
    done = subprocess.run([*cli, "run", "--config", str(robot), "--iterations", "1", "-q", "--wait-for-plots"],
                          capture_output=True, text=True)
    listed = subprocess.run([*cli, "runs", "--config", str(robot)], capture_output=True, text=True, cwd="/")
    check("a config in another folder keeps its store and plots beside it, found from any folder",
          done.returncode == 0 and (robot.parent / "robot.sqlite").is_file()
          and len(list(robot.parent.glob("plots/robot-*/run-1/*.png"))) == 5
          and listed.returncode == 0 and listed.stdout.splitlines()[1].split()[0] == "1"
          and all(len(line) <= 80 for line in listed.stdout.splitlines()), done.stderr + listed.stderr)
    robot.write_text('[learning]\nalpha = "0.8"\n')
    refused = subprocess.run([*cli, "run", "--config", str(robot)], capture_output=True, text=True)
    check('alpha = "0.8" refused in one line, exit 2', refused.returncode == 2
          and refused.stderr.count("\n") == 1 and "learning.alpha: expected a number" in refused.stderr,
          refused.stderr)

    web = Path(railc_hil.__file__).parent / "web" / "static"
    shipped = {line.split()[1]: line.split()[0] for line in static_file("uPlot.sha256").decode().splitlines()[1:]}
    check(f"the web view's pages and uPlot inside the venv ({web}), as scripts/vendor-web recorded them",
          web.is_relative_to(venv) and all((web / name).is_file() for name in [*STATIC, *shipped])
          and all(hashlib.sha256(static_file(name)).hexdigest() == digest for name, digest in shipped.items()))
    check_router(cli, venv)

    check(f"default EDS inside the venv ({EDS})", EDS.is_file() and EDS.is_relative_to(venv))
    for options in (ModbusOptions(ports=["x"] * 3), SlaveOptions()):
        regmap = load_register_map(options.map)
        check(f"default register map of {type(options).__name__}", len(regmap.axes) == 3
              and options.map.is_relative_to(venv))
    with tempfile.TemporaryDirectory() as build:
        check("emulated DMC2610 built from the installed C source", build_library(Path(build)).is_file())

    control = Path(tempfile.mkdtemp()) / "emulator.sock"
    config = parse_config(SHORT + '[backend]\nname = "can"\n[backend.options]\ninterface = "virtual"\n'
                          f'channel = "wheel-check"\n[emulator]\ncontrol = "{control}"\n')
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
