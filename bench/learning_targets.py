"""The model-based learning targets (issue 17), measured; the numbers of docs/learning.md section 4:

    .venv/bin/python -m bench.learning_targets                 # every section, about 8 minutes here
    .venv/bin/python -m bench.learning_targets sim cost        # some of them

Sections (all deterministic; noilc starts from the model's inverse dynamics; "+guard": with the
divergence guard on, which the soak needs, elsewhere off to show the law alone):

  sim       1 kHz configs/sim.toml: noilc (100 passes) beside railc and railc-q (30): per-pass
            max |e_j|, the paper's row by pass 12 and held through 99, every joint <= 5e-6 by 30
  start     pass 0 of each law from H^0 = 0 and from the inverse dynamics, at 1 ms and 10 ms
  coulomb   what the Coulomb handling buys: correction off / on, and the plant without Coulomb
            friction for scale
  paper10   10 ms configs/paper-10ms.toml: the paper's row by pass 20
  mismatch  plant mass_scale corners of [0.7, 1.4]^3 against nominal, and beyond (guard)
  dmc2610   velocity mode on the emulated DMC2610 (1 kHz), in encoder counts
  serial    configs/serial.toml (11.1 ms) over the Modbus RTU emulator on pseudo-terminals
  cost      update time per pass at N = 6283 on one core (and the one-time solve, the cache load)
  soak      200 passes of noilc on configs/sim.toml: last 20 against passes 20-39
"""

from __future__ import annotations

import itertools
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core, before numpy loads
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from railc_hil.app.assemble import make_law, make_reference, make_session  # noqa: E402
from railc_hil.app.config import Config, effective_toml, load_config  # noqa: E402
from railc_hil.control.laws import PassRecord  # noqa: E402
from railc_hil.data.metrics import IterationSummary  # noqa: E402
from railc_hil.data.store import Store  # noqa: E402
from railc_hil.report.table1 import PAPER  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
ROW = np.array(PAPER["railc"][15])  # the paper's RAILC errors at iteration 15
NOILC = {"learning.law": "noilc", "learning.initial": "inverse-dynamics"}
GUARD = {"learning.guard.enabled": True}
MISMATCH_DRAWS = 8  # mass_scale points drawn inside [0.7, 1.4]^3 besides its 8 corners
RAILC_Q = {"learning.law": "railc-q", "learning.alpha": 1.2}  # configs/learning.toml's choice
RAILC_Q_10MS = {**RAILC_Q, "learning.q_cutoff": 20.0}  # below the 50 Hz Nyquist frequency
RAILC = {"learning.law": "railc"}


def variant(config: Config | Path, **updates: Any) -> Config:
    """The config with dotted keys replaced ("learning.noilc.gamma": 0.5), validated."""
    data = (load_config(config) if isinstance(config, Path) else config).model_dump()
    for dotted, value in updates.items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node[key]
        node[leaf] = value
    return Config.model_validate(data)


def run(config: Config, passes: int, law=None) -> list[IterationSummary]:
    reference = make_reference(config)
    law = law or make_law(config, reference.n_samples, reference=reference)
    return make_session(config, reference, law).run(passes)


def errors(summaries: list[IterationSummary]) -> np.ndarray:
    return np.array([[np.nan if x is None else x for x in s.max_abs_error] for s in summaries], dtype=float)


def fmt(values, spec: str = "8.2e") -> str:
    return " ".join(f"{v:{spec}}" for v in values)


def held_from(e: np.ndarray, target: np.ndarray) -> str:
    """The first pass from which every later pass is at or below the target on every joint."""
    ok = np.all(e <= target, axis=1)
    first = next((i for i in range(len(e)) if ok[i:].all()), None)
    return "-" if first is None else str(first)


def first_at(e: np.ndarray, target: np.ndarray) -> str:
    hits = np.flatnonzero(np.all(e <= target, axis=1))
    return "-" if hits.size == 0 else str(hits[0])


def per_pass(runs: dict[str, list[IterationSummary]], shown: list[int]) -> None:
    labels = list(runs)
    print("pass  " + "  ".join(f"{label + ' max|e_j|':<26}" for label in labels))
    for i in shown:
        cells = [fmt(errors(s)[i]) if i < len(s) else " " * 26 for s in runs.values()]
        print(f"{i:4d}  " + "  ".join(cells))


def guard_notes(summaries: list[IterationSummary]) -> None:
    for s in summaries:
        if s.guard:
            print(f"    after pass {s.iteration}: {s.guard}")


def summary_line(label: str, summaries: list[IterationSummary], target: np.ndarray = ROW) -> None:
    e = errors(summaries)
    peak = np.max([s.peak_torque for s in summaries if s.status == "completed"], axis=0)
    sat = sum(sum(s.saturated_samples) for s in summaries)
    aborted = sum(s.status != "completed" for s in summaries)
    print(f"  {label:<10} first at the row {first_at(e, target):>3}, held from {held_from(e, target):>3}; "
          f"peak |u| {fmt(peak, '6.1f')}; saturated samples {sat}; aborted passes {aborted}")


# -- sections -------------------------------------------------------------------------------------


def section_sim() -> None:
    base = CONFIGS / "sim.toml"
    print(f"== 1 kHz, configs/sim.toml (disturbance from pass 5); target {fmt(ROW)} by pass 12, held to 99")
    runs = {"railc": run(variant(base, **RAILC), 30), "railc-q": run(variant(base, **RAILC_Q), 30),
            "noilc": run(variant(base, **NOILC, **GUARD), 100)}
    print("  (noilc with the guard on; it does not act here, so the figures are the law's own)")
    per_pass(runs, [*range(0, 16), 20, 25, 29, 40, 60, 80, 99])
    for label, s in runs.items():
        summary_line(label, s)
    e = errors(runs["noilc"])
    print(f"  noilc: pass 12 {fmt(e[12])} (row {'met' if np.all(e[12] <= ROW) else 'MISSED'}); worst of passes 12-99 "
          f"{fmt(e[12:].max(axis=0))} ({'held' if np.all(e[12:] <= ROW) else 'NOT held'}); pass 30 {fmt(e[30])} "
          f"({'<= 5e-6' if np.all(e[30] <= 5e-6) else 'ABOVE 5e-6'})")
    guard_notes(runs["noilc"])


def section_start() -> None:
    print("== pass 0 from H^0 = 0 against the model's inverse dynamics (learning.initial; pass 0 runs H^0 and the")
    print("   PD only, so it is the same for every law)")
    for name in ("sim.toml", "paper-10ms.toml"):
        rows = [errors(run(variant(CONFIGS / name, **{"learning.initial": start}), 1))[0]
                for start in ("zero", "inverse-dynamics")]
        print(f"  {name:<16} zero {fmt(rows[0])}   inverse dynamics {fmt(rows[1])}   "
              f"ratio {fmt(rows[0] / rows[1], '7.0f')}")


def section_coulomb() -> None:
    base = variant(CONFIGS / "sim.toml", **NOILC)
    print("== Coulomb friction, 1 kHz configs/sim.toml, noilc, 30 passes (q2's reversals are what is hard)")
    runs = {
        "corrected": run(base, 30),
        "uncorrected": run(variant(base, **{"learning.noilc.coulomb_width": 0.0}), 30),
        "no Coulomb": run(variant(base, **{"model.friction.coulomb": [0.0, 0.0, 0.0]}), 30),
    }
    print("  corrected: the default (the pass's own Coulomb pattern taken out of its error through the linear loop);"
          "\n  uncorrected: coulomb_width = 0;"
          "\n  no Coulomb: plant and model without it, for scale")
    per_pass(runs, [5, 6, 7, 8, 10, 12, 15, 20, 29])
    for label, s in runs.items():
        summary_line(label, s)


def section_paper10() -> None:
    base = CONFIGS / "paper-10ms.toml"
    print(f"== 10 ms, configs/paper-10ms.toml (Kp = Kd = 10 / 4 / 6); target {fmt(ROW)} by pass 20")
    runs = {"railc": run(variant(base, **RAILC), 30), "railc-q": run(variant(base, **RAILC_Q_10MS), 30),
            "noilc": run(variant(base, **NOILC), 40), "noilc+guard": run(variant(base, **NOILC, **GUARD), 40)}
    per_pass(runs, [*range(0, 6), 8, 10, 12, 15, 18, 20, 22, 25, 29, 39])
    for label, s in runs.items():
        summary_line(label, s)
    guard_notes(runs["noilc+guard"])


def section_mismatch() -> None:
    base = variant(CONFIGS / "sim.toml", **NOILC, **GUARD)
    passes = 60
    print(f"== model mismatch: plant masses = mass_scale x the model's, noilc, {passes} passes; "
          "final = mean max|e_j| of the last 5")
    nominal = errors(run(base, passes))[-5:].mean(axis=0)
    print(f"  nominal             final {fmt(nominal)}")
    corners = [list(c) for c in itertools.product((0.7, 1.4), repeat=3)]
    # and inside the box: "anywhere in [0.7, 1.4] per joint" is not only its corners (seeded draws)
    inside = np.round(np.random.default_rng(17).uniform(0.7, 1.4, size=(MISMATCH_DRAWS, 3)), 3).tolist()
    for scale, guards in [*((c, (True, False)) for c in corners), *((d, (True,)) for d in inside)]:
        for guard in guards:
            s = run(variant(base, **{"plant.scenario.mass_scale": scale, "learning.guard.enabled": guard}), passes)
            final = errors(s)[-5:].mean(axis=0)
            print(f"  {str(scale):<18} guard {'on ' if guard else 'off'} final {fmt(final)}  / nominal "
                  f"{fmt(final / nominal, '6.2f')}  held at the row from {held_from(errors(s), ROW)}")
            if guard:
                guard_notes(s)
    print("  beyond the range, guard on:")
    for scale in ([2.0, 2.0, 2.0], [0.4, 0.4, 0.4]):
        s = run(variant(base, **{"plant.scenario.mass_scale": scale}), 30)
        e = errors(s)
        print(f"  {str(scale):<18} passes {len(s)}, last {s[-1].status}: max|e_j| at 10 {fmt(e[10])}, last "
              f"{fmt(e[-1])}, worst after 10 {fmt(np.nanmax(e[10:], axis=0))}")
        guard_notes(s)


def section_dmc2610() -> None:
    from sim_backend.dmc2610.host import build_library
    from tests.dmc2610_lockstep import run as card_run

    counts = np.array([47746.48, 47746.48, 60000.0])  # counts per rad, rad, m (configs/dmc2610.toml wiring)
    with tempfile.TemporaryDirectory() as tmp:
        library = build_library(Path(tmp))
        base = CONFIGS / "dmc2610.toml"
        vel = {**NOILC, "learning.command_mode": "velocity", "learning.noilc.velocity_cutoff": 100.0}
        runs = {}
        for label, updates in (("railc", RAILC), ("noilc", vel)):
            summaries, card, _ = card_run(variant(base, **updates), library, 16)
            runs[label] = summaries
            assert card.api_errors() == 0, card.last_error()
    print("== velocity mode, emulated DMC2610 at 1 kHz (configs/dmc2610.toml), max |e_j| in encoder counts; "
          "target <= 2 by pass 15")
    print("pass  " + "  ".join(f"{label + ' counts':<20}" for label in runs))
    for i in range(16):
        print(f"{i:4d}  " + "  ".join(fmt(errors(s)[i] * counts, "6.2f") for s in runs.values()))
    for label, s in runs.items():
        summary_line(label, s, 2 / counts)


def section_serial() -> None:
    from sim_backend.modbus.process import SerialPlantProcess, config_variant

    print("== serial, configs/serial.toml (11.1 ms, Modbus RTU emulator on pseudo-terminals), 16 passes")
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "serial.toml"
        options = {"ports": ["unset"] * 3, "map": str(CONFIGS / "dcs303-modbus.toml"), "enforce_gaps": False}
        emulator = {"control": str(Path(tmp) / "emulator.sock")}  # the ideal reset, as in sim
        # its effective text: a copy in another folder cannot find the paper-10ms.toml it extends
        path.write_text(config_variant(effective_toml(load_config(CONFIGS / "serial.toml")), options, emulator))
        for label, updates in (("railc", RAILC), ("noilc", NOILC)):
            with SerialPlantProcess(path, lines=3) as plant:
                config = variant(path, **updates, **{"backend.options.ports": plant.paths})
                runs[label] = run(config, 16)
                plant.stop()
    per_pass(runs, list(range(16)))
    for label, s in runs.items():
        summary_line(label, s)


def section_cost() -> None:
    config = variant(CONFIGS / "sim.toml", **NOILC)
    ref = make_reference(config)
    with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "s.sqlite") as store:
        t0 = time.perf_counter()
        law = make_law(config, ref.n_samples, cache=store, reference=ref)
        t1 = time.perf_counter()
        make_law(config, ref.n_samples, cache=store, reference=ref)
        t2 = time.perf_counter()
    rng = np.random.default_rng(0)
    e = 1e-4 * rng.normal(size=(ref.n_samples, 3)).cumsum(axis=0) / 30
    record = PassRecord(e, np.gradient(e, ref.sample_time, axis=0), np.zeros_like(e), np.zeros_like(e))
    wall, cpu = [], []
    for _ in range(30):
        w, c = time.perf_counter(), time.process_time()
        law.end_pass(record)
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    print(f"== cost at N = {ref.n_samples}, one core (OMP/OpenBLAS threads = 1)")
    print(f"  linearisation + Riccati + store: {1e3 * (t1 - t0):.0f} ms once; loading them from the store: "
          f"{1e3 * (t2 - t1):.0f} ms")
    for name, times in (("wall", wall), ("CPU", cpu)):
        ms = 1e3 * np.array(times)
        print(f"  update (end_pass: filter, Coulomb correction, costate and state passes), 30 runs, {name} time: "
              f"median {np.median(ms):.1f} ms, p90 {np.percentile(ms, 90):.1f} ms, max {ms.max():.1f} ms "
              "(target <= 50 ms)")


def section_soak() -> None:
    passes = 200
    summaries = run(variant(CONFIGS / "sim.toml", **NOILC, **GUARD), passes)
    e = errors(summaries)
    early, late = e[20:40].mean(axis=0), e[-20:].mean(axis=0)
    print(f"== soak: noilc with the guard, configs/sim.toml, {passes} passes")
    print(f"  mean max|e_j| passes 20-39 {fmt(early)}; last 20 {fmt(late)}; ratio {fmt(late / early, '5.2f')} "
          f"({'<= 1.1 on every joint' if np.all(late <= 1.1 * early) else 'ABOVE 1.1'})")
    per_pass({"noilc": summaries}, [0, 12, 20, 40, 60, 100, 150, 199])
    summary_line("noilc", summaries)
    guard_notes(summaries)


SECTIONS = {"sim": section_sim, "start": section_start, "coulomb": section_coulomb, "paper10": section_paper10,
            "mismatch": section_mismatch, "dmc2610": section_dmc2610, "serial": section_serial,
            "cost": section_cost, "soak": section_soak}


def main(argv: list[str]) -> int:
    unknown = [a for a in argv if a not in SECTIONS]
    if unknown:
        print(f"unknown section {', '.join(unknown)}; choose from {', '.join(SECTIONS)}", file=sys.stderr)
        return 2
    for name in argv or list(SECTIONS):
        start = time.perf_counter()
        SECTIONS[name]()
        print(f"  ({name}: {time.perf_counter() - start:.0f} s)\n", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
