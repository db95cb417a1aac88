"""Modbus RTU over the emulator's pseudo-terminals: the driver's own framing against pymodbus, and
the achieved loop rate against the computed line limit at 115200 baud.

A pty has no baud rate, so for the line-paced runs the emulator holds every reply back until the
wire time of request and reply plus the 3.5-character gap has passed (emulator.line_timing) and
the driver keeps the gap before each request (enforce_gaps), as on a real line; what remains is
the software's overhead on top of the line's own time. The machine is shared and noisy (2 cores):
the figures are distributions from one run, compare them within a run.

    .venv/bin/python bench/bench_modbus.py [--cycles 400]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from pymodbus.client import ModbusSerialClient

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.modbus.map import load_register_map  # noqa: E402
from drivers.modbus.rtu import ModbusAxes, create  # noqa: E402
from drivers.modbus.timing import cycle_budget  # noqa: E402
from railc_hil.app.config import Config, effective_toml, load_config, parse_config  # noqa: E402
from railc_hil.runtime.loop import RealTimeClock  # noqa: E402
from sim_backend.modbus.process import SerialPlantProcess, config_variant  # noqa: E402

SERIAL = ROOT / "configs" / "serial.toml"
DEFAULT_MAP = ROOT / "configs" / "dcs303-modbus.toml"


def shared_line_map(folder: Path) -> Path:
    """The default map with all three drives on line 0 (slaves 1, 2, 3)."""
    text = DEFAULT_MAP.read_text()
    for name, line, slave in (("q2", 1, 2), ("d3", 2, 3)):
        text = text.replace(f'name = "{name}"\nline = {line}\nslave = 1', f'name = "{name}"\nline = 0\nslave = {slave}')
    path = folder / "shared-line.toml"
    path.write_text(text)
    return path


def experiment(folder: Path, regmap: Path, line_timing: bool) -> tuple[Path, Config]:
    """serial.toml with the given map, the emulator's line timing and the driver's gaps set, and the
    sample time raised to the map's line limit where that is slower."""
    period = cycle_budget(load_register_map(regmap)).period
    base = load_config(SERIAL)
    options = dict(base.backend.options, map=str(regmap), enforce_gaps=line_timing, reply_timeout=0.5)
    text = config_variant(effective_toml(load_config(SERIAL)), options, dict(base.emulator, line_timing=line_timing),
                          sample_time=max(base.timing.sample_time, round(period + 1e-4, 4)))
    path = folder / f"bench-{regmap.stem}-{line_timing}.toml"
    path.write_text(text)
    return path, parse_config(text, str(path))


def spread(name: str, seconds: list[float]) -> str:
    ms = np.asarray(seconds) * 1e3
    p10, p50, p90, p99 = np.percentile(ms, [10, 50, 90, 99])
    return f"{name:<44} median {p50:7.3f} ms  p10 {p10:7.3f}  p90 {p90:7.3f}  p99 {p99:7.3f}  max {ms.max():7.3f}"


def driver_cycles(axes: ModbusAxes, cycles: int) -> list[float]:
    """Back-to-back read / zero command / cycle, as fast as the line lets it."""
    times, zero = [], (0.0,) * axes.n_axes
    for _ in range(cycles):
        t0 = time.perf_counter()
        axes.read()
        axes.write(zero)
        axes.cycle()
        times.append(time.perf_counter() - t0)
    return times


def driver_realtime(axes: ModbusAxes, sample_time: float, ticks: int) -> str:
    clock = RealTimeClock(sample_time, max_consecutive_overruns=ticks)
    zero = (0.0,) * axes.n_axes
    clock.start()
    for _ in range(ticks):
        clock.wait()
        axes.read()
        axes.write(zero)
        axes.cycle()
    s = clock.stats()
    return (f"real-time loop at Ts = {sample_time * 1e3:g} ms, {ticks} ticks: overruns {s.overruns}, wake-up "
            f"lateness median {s.lateness_median * 1e6:.0f} us, p99 {s.lateness_p99 * 1e6:.0f} us, "
            f"max {s.lateness_max * 1e6:.0f} us")


def pymodbus_clients(config: Config, ports: list[str]) -> list[ModbusSerialClient]:
    line = load_register_map(Path(config.backend.options["map"])).line
    clients = [ModbusSerialClient(p, baudrate=line.baudrate, parity=line.parity, stopbits=line.stopbits, timeout=0.5,
                                  retries=0) for p in ports]
    for c in clients:
        if not c.connect():
            raise RuntimeError(f"pymodbus cannot open {c}")
    return clients


def pymodbus_exchange(client: ModbusSerialClient, slave: int, toggle: int) -> None:
    r = client.read_holding_registers(0, count=4, device_id=slave)
    w = client.write_registers(16, [0, 1 | toggle << 8], device_id=slave)
    if r.isError() or w.isError():
        raise RuntimeError(f"pymodbus: {r} {w}")


def pymodbus_cycles(config: Config, ports: list[str], cycles: int, threaded: bool) -> list[float]:
    regmap = load_register_map(Path(config.backend.options["map"]))
    clients = pymodbus_clients(config, ports)
    jobs = [(clients[ax.line], ax.slave) for ax in regmap.axes]
    times = []
    pool = ThreadPoolExecutor(len(clients)) if threaded else None
    try:
        for k in range(cycles):
            t0 = time.perf_counter()
            if pool is None:
                for client, slave in jobs:
                    pymodbus_exchange(client, slave, k & 1)
            else:
                list(pool.map(pymodbus_exchange, *zip(*jobs), [k & 1] * len(jobs)))
            times.append(time.perf_counter() - t0)
    finally:
        if pool is not None:
            pool.shutdown()
        for c in clients:
            c.close()
    return times


def per_transaction(config: Config, ports: list[str], n: int) -> tuple[list[float], list[float]]:
    """FC03 round trips on line 0 with no line timing: pure software cost, own framing vs pymodbus."""
    axes = create(config)
    axes.open()
    own = []
    try:
        job = axes._read_job(0)
        for _ in range(n):
            t0 = time.perf_counter()
            axes._exchange([job])
            own.append(time.perf_counter() - t0)
    finally:
        axes.close()
    (client,) = pymodbus_clients(config, ports[:1])
    theirs = []
    try:
        for _ in range(max(1, n // 4)):
            t0 = time.perf_counter()
            if client.read_holding_registers(0, count=4, device_id=1).isError():
                raise RuntimeError("pymodbus read failed")
            theirs.append(time.perf_counter() - t0)
    finally:
        client.close()
    return own, theirs


def with_ports(config: Config, ports: list[str]) -> Config:
    update = config.model_dump()
    update["backend"]["options"]["ports"] = ports
    return Config.model_validate(update)


def paced(folder: Path, regmap: Path, cycles: int) -> None:
    path, config = experiment(folder, regmap, line_timing=True)
    layout = load_register_map(regmap)
    budget, lines = cycle_budget(layout), layout.n_lines
    print(f"\n== {regmap.name}: {lines} line(s), line-paced at 115200 baud ==")
    print(f"computed line limit: {budget.period * 1e3:.3f} ms per cycle = {budget.rate:.2f} Hz")
    with SerialPlantProcess(path, lines) as plant:
        config = with_ports(config, plant.paths)
        axes = create(config)
        axes.open()
        axes.enable()
        try:
            before = axes.stats.requests
            t0 = time.perf_counter()
            times = driver_cycles(axes, cycles)
            elapsed = time.perf_counter() - t0
            requests = axes.stats.requests - before
            print(spread("own framing, cycles back to back", times))
            rate = 1 / statistics.median(times)
            print(f"  achieved {rate:.2f} Hz (median cycle) = {rate / budget.rate:.1%} of the limit; "
                  f"{cycles / elapsed:.2f} Hz over the run = {cycles / elapsed / budget.rate:.1%}; "
                  f"{requests / elapsed:.0f} transactions/s over {lines} line(s) "
                  f"(limit {2 * len(layout.axes) / budget.period:.0f}/s)")
            print("  " + driver_realtime(axes, config.timing.sample_time, cycles))
            sustained = math.ceil(float(np.percentile(times, 99)) * 1e4) / 1e4  # p99, up to 0.1 ms
            print("  " + driver_realtime(axes, sustained, cycles) + " (Ts = p99 of the cycles above)")
        finally:
            axes.close()
        for threaded in (False, True):
            times = pymodbus_cycles(config, plant.paths, max(20, cycles // 4), threaded)
            rate = 1 / statistics.median(times)
            label = "pymodbus, one thread per line" if threaded else "pymodbus, one axis after another"
            print(spread(label, times))
            print(f"  achieved {rate:.2f} Hz = {rate / budget.rate:.1%} of the limit")
        plant.stop()


def unpaced(folder: Path, n: int) -> None:
    path, config = experiment(folder, DEFAULT_MAP, line_timing=False)
    print("== software cost per FC03 transaction (no line timing, pty) ==")
    with SerialPlantProcess(path, 3) as plant:
        config = with_ports(config, plant.paths)
        own, theirs = per_transaction(config, plant.paths, n)
        print(spread("own framing on pyserial", own))
        print(spread("pymodbus 3 ModbusSerialClient", theirs))
        print(f"  pymodbus / own, median: {statistics.median(theirs) / statistics.median(own):.1f}x")
        plant.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=400)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        unpaced(folder, 2000)
        paced(folder, DEFAULT_MAP, args.cycles)
        paced(folder, shared_line_map(folder), max(60, args.cycles // 3))


if __name__ == "__main__":
    main()
