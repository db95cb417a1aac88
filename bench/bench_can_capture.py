"""What a CAN capture (backend.options.capture) costs per cycle: the lockstep CAN session of
bench/can_rig.py at 1 kHz, passes without a capture and with BLF, ASC and candump captures,
interleaved (off, blf, asc, log, off, ...) so the shared machine's drift hits all alike.

    .venv/bin/python bench/bench_can_capture.py [--rounds 4] [--duration 1.0]

Per pass: wall time / samples = the mean cycle (SYNC out, 3 TPDOs in, law, 3 RPDOs out, with the
capture: our 4 frames echoed back and all 7 written). Printed: median and worst pass per variant,
the median's ratio to no capture, and the bytes written per cycle.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import uuid
from pathlib import Path

from can_rig import emulated_session

from railc_hil.app.assemble import with_overrides
from railc_hil.app.config import Config, load_config

VARIANTS = ("off", "blf", "asc", "log")


def variant(base: Config, kind: str, folder: Path) -> Config:
    data = base.model_dump()
    options = data["backend"]["options"]
    options["channel"] = f"bench-capture-{uuid.uuid4().hex[:8]}-bus"  # no trailing digits: BLF's channel number
    options["feedback_deadline"] = 1.0  # lockstep on a loaded machine: liveness only
    if kind != "off":
        options["capture"] = str(folder / f"capture.{kind}")
    return Config.model_validate(data)


def one_pass(config: Config) -> tuple[float, int]:
    """Seconds per cycle of one pass, and the capture's size."""
    emulator, session = emulated_session(config)
    try:
        t0 = time.perf_counter()
        (summary,) = session.run(1)
        elapsed = time.perf_counter() - t0
    finally:
        emulator.stop()
    assert summary.status == "completed", summary.reason
    capture = config.backend.options.get("capture")
    return elapsed / session.reference.n_samples, Path(capture).stat().st_size if capture else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/can.toml"))
    parser.add_argument("--rounds", type=int, default=4, help="passes per variant (default: %(default)s)")
    parser.add_argument("--duration", type=float, default=1.0, help="s per pass (default: %(default)s)")
    args = parser.parse_args()
    base = load_config(args.config)
    data = with_overrides(base, iterations=1).model_dump()
    data["timing"]["duration"] = args.duration
    base = Config.model_validate(data)
    cycles: dict[str, list[float]] = {k: [] for k in VARIANTS}
    sizes: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(args.rounds):
            for kind in VARIANTS:
                per_cycle, size = one_pass(variant(base, kind, Path(folder)))
                cycles[kind].append(per_cycle)
                sizes[kind] = size
    n = round(args.duration / base.timing.sample_time)
    off = statistics.median(cycles["off"])
    print(f"{args.rounds} passes of {n} cycles per variant at Ts = {base.timing.sample_time * 1e3:g} ms, lockstep, "
          "virtual bus")
    for kind in VARIANTS:
        median = statistics.median(cycles[kind])
        print(f"{kind:>4}: median {median * 1e6:6.1f} us/cycle, worst pass {max(cycles[kind]) * 1e6:6.1f}, "
              f"x{median / off:.2f} of no capture ({(median - off) * 1e6:+.1f} us), {sizes[kind] / n:5.0f} B/cycle")


if __name__ == "__main__":
    main()
