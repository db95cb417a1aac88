"""noilc within the memory budget it declares: the longest pass limits_check allows noilc (its
solution counted, railc_hil/control/noilc.py working_bytes), run by `railc-hil run` for two
passes in a process of its own, against the 2 GiB a pass may take; railc on the same pass beside it.

    .venv/bin/python -m bench.bench_noilc_memory          # about 3 minutes here

Prints each run's peak resident set (the child's ru_maxrss), its share of the budget, and the
bytes per sample noilc adds over railc against the bytes it declares.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from railc_hil.app import limits_check
from railc_hil.app.config import parse_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def peak_of(config: Path, law: str) -> tuple[int, float, int]:
    """(peak resident bytes, wall seconds, exit status) of two passes of ``law`` in a child."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    start = time.monotonic()
    code = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(config), "--law", law,
                           "--iterations", "2", "-q"], stdout=subprocess.DEVNULL).returncode
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if peak <= before:
        raise SystemExit("run railc before noilc: ru_maxrss of children is the largest child's so far")
    return peak * 1024, time.monotonic() - start, code


def main() -> int:
    probe = parse_config('[learning]\nlaw = "noilc"\n')
    per_sample = limits_check.law_bytes(probe)
    samples = limits_check.max_samples(probe.n_joints, per_sample)
    duration = samples * probe.timing.sample_time
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "longest.toml"
        config.write_text(f'extends = "{CONFIGS / "sim.toml"}"\n[timing]\nduration = {duration!r}\n'
                          f'[learning]\ninitial = "inverse-dynamics"\n[store]\npath = "{tmp}/s.sqlite"\n'
                          "[output]\nplots = false\n")
        print(f"the longest noilc pass allowed: {samples} samples ({duration:.1f} s at 1 kHz), noilc declares "
              f"{per_sample} B a sample; budget {limits_check.MEMORY_BUDGET / 2**30:g} GiB")
        rows = {law: peak_of(config, law) for law in ("railc", "noilc")}  # railc first: ru_maxrss only grows
    for law, (peak, wall, code) in rows.items():
        print(f"  {law:<6} peak resident {peak / 2**20:7.0f} MiB = {peak / limits_check.MEMORY_BUDGET:5.1%} of the "
              f"budget, {wall:5.1f} s, exit {code}")
    extra = (rows["noilc"][0] - rows["railc"][0]) / samples
    print(f"  noilc adds {extra:.0f} B a sample over railc (declared {per_sample})")
    return 0 if rows["noilc"][0] <= limits_check.MEMORY_BUDGET and all(r[2] == 0 for r in rows.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
