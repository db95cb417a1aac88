"""The per-cycle PDO path of the CAN driver against canopen's own PDO machinery, in one run.

    .venv/bin/python bench/bench_can_pdo_paths.py [--cycles 10000] [--blocks 10]

Both paths run the same bare cycle against the same plant emulator (lockstep, virtual bus, in
this process): SYNC out, the 3 TPDOs in, 3 RPDOs out, no law. "driver" is drivers/cia402's
cycle / read / write (struct-decoded TPDOs on the receive thread, one Event per cycle);
"canopen" is what the library offers: Network.sync.transmit, PdoMap receive conditions, the
values through PdoVariable.raw, PdoMap.transmit. The two alternate in blocks so that the
machine's noise falls on both; printed are both distributions and the ratio of the medians.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import can
import numpy as np

from drivers.canopen.cia402 import Cia402Axes
from drivers.canopen.options import parse_options
from railc_hil.app.assemble import emulator_info, hardware_info
from railc_hil.app.config import load_config
from sim_backend.canopen.drives import create_emulator

COMMAND = (1.0, -2.0, 25.0)


def driver_cycles(axes: Cia402Axes, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        axes.cycle()
        state = axes.read()
        axes.write(COMMAND)
        out.append(time.perf_counter() - t0)
        assert state.fresh
    return out


class CanopenPath:
    """The same cycle through canopen's PdoMap objects of the driver's own nodes."""

    def __init__(self, axes: Cia402Axes) -> None:
        self.network = axes.network
        self.tpdos = [d.node.tpdo[1] for d in axes.drives]
        self.rpdos = [d.node.rpdo[1] for d in axes.drives]
        self.scales = axes.scales
        self.fast = {p.cob_id: list(self.network.subscribers[p.cob_id]) for p in self.tpdos}

    def __enter__(self) -> CanopenPath:
        for p in self.tpdos:  # canopen's handler instead of the driver's
            self.network.subscribers[p.cob_id] = [p.on_message]
        return self

    def __exit__(self, *exc: object) -> None:
        for cob_id, handlers in self.fast.items():
            self.network.subscribers[cob_id] = handlers

    def cycles(self, n: int) -> list[float]:
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            for p in self.tpdos:
                p.is_received = False
            self.network.sync.transmit()
            q = []
            for p, s in zip(self.tpdos, self.scales):
                with p.receive_condition:
                    while not p.is_received:
                        if not p.receive_condition.wait(0.1):
                            raise RuntimeError("no TPDO within 0.1 s")
                q.append((p["Position actual value"].raw * s.si_per_increment,
                          p["Velocity actual value"].raw * s.si_per_increment))
            for p, s, u in zip(self.rpdos, self.scales, COMMAND):
                p["Controlword"].raw = 0x0F
                p["Target torque"].raw = round(u / s.si_per_permille)
                p.transmit()
            out.append(time.perf_counter() - t0)
        return out


def describe(label: str, seconds: list[float]) -> str:
    us = 1e6 * np.asarray(seconds)
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    return f"{label:<8} median {p50:6.1f} us  p90 {p90:6.1f}  p99 {p99:7.1f}  max {us.max():8.1f}  (n = {us.size})"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", type=Path, default=Path("configs/can.toml"))
    parser.add_argument("--cycles", type=int, default=10000)
    parser.add_argument("--blocks", type=int, default=10)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    config = load_config(args.config)
    bus = can.Bus(interface="virtual", channel=config.backend.options["channel"])
    emulator = create_emulator(emulator_info(config), bus).start()
    axes = Cia402Axes(hardware_info(config), parse_options(hardware_info(config)))
    axes.open()
    ours: list[float] = []
    theirs: list[float] = []
    try:
        axes.enable()
        emulator.place((0.0, 1.0, 0.0), (0.0, 0.0, 0.0))  # the ideal reset, as the session makes it
        axes.cycle()
        axes.read()
        canopen_path = CanopenPath(axes)
        per_block = max(1, args.cycles // args.blocks)
        for _ in range(args.blocks):
            ours += driver_cycles(axes, per_block)
            with canopen_path:
                theirs += canopen_path.cycles(per_block)
            axes.cycle()  # the driver's own bookkeeping resumes with a SYNC of its own
            axes.read()
    finally:
        axes.close()
        emulator.stop()
    print(describe("driver", ours))
    print(describe("canopen", theirs))
    print(f"median ratio canopen / driver: {np.median(theirs) / np.median(ours):.2f}")


if __name__ == "__main__":
    main()
