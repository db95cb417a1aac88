"""Learning on real tasks (issue 22): the targets beyond the paper's sinusoid, in one run.

    .venv/bin/python -m bench.real_tasks                   # every section, about 40 minutes here
    .venv/bin/python -m bench.real_tasks rest recovery     # some of them
    .venv/bin/python -m bench.real_tasks tenms --passes 40 # fewer passes (a quick look)

Sections (deterministic; each config's own law, which for these is noilc from the model's
inverse dynamics with the divergence guard on: what the daemon runs):

  rest      1 ms rest-to-rest: configs/task-dwell.toml (every joint dwells, at rest at both ends)
            and configs/task-hold.toml (d3 held still the whole pass). Target: at or below the
            paper's RAILC row from pass 12 through 100, no abort.
  recovery  1 ms configs/sim.toml: passes from a disturbance's onset (5 sin 5t at pass 5) and
            from its change (a 2 N·m step on every joint 2 s into each pass,
            added at pass 30) back to the row.
            Target: within 4 passes.
  tenms     10 ms configs/paper-10ms.toml and configs/task-dwell-10ms.toml on plants whose masses
            are 0.7-1.4x the model's (uniform and the corners of [0.7, 1.4]^3), with
            `[learning] model = "identified"` and, for the report, "nominal". Target (identified):
            no abort, the row by pass 25 and held through 100.

Per run: the first pass at the row, the pass from which it holds to the last, aborted passes and
what the guard did. The row is the paper's RAILC errors at iteration 15 (3.4e-5 / 1.3e-5 / 5.6e-5).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core each, before numpy loads
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import itertools  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from bench.learning_targets import CONFIGS, ROW, errors, first_at, fmt, held_from, variant  # noqa: E402
from railc_hil.app.assemble import make_law, make_reference, make_session  # noqa: E402
from railc_hil.app.config import Config  # noqa: E402
from railc_hil.app.refit import learning_hook, model_refit  # noqa: E402

UNIFORM = (0.7, 0.8, 0.9, 1.2, 1.4)
CORNERS = [c for c in itertools.product((0.7, 1.4), repeat=3) if len(set(c)) > 1]  # the uniform two are above
SHOWN = (0, 1, 2, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 75, 100)
CHANGE_PASS = 30  # where the recovery section's step disturbance joins the sinusoid


@dataclass(frozen=True)
class Case:
    label: str
    base: str
    updates: tuple[tuple[str, object], ...]
    passes: int


@dataclass
class Outcome:
    case: Case
    e: np.ndarray  # (passes, joints) max |e_j|, NaN for an aborted pass
    statuses: list[str]
    guard: list[str]
    seconds: float


def run_case(case: Case) -> Outcome:
    """One run of the case's config through the session the CLI builds (the re-fit hook of an
    identified model included), no store."""
    config: Config = variant(CONFIGS / case.base, **{"output.plots": False, **dict(case.updates)})
    reference = make_reference(config)
    law = make_law(config, reference.n_samples, reference=reference)
    hook = learning_hook(model_refit(config, reference), law, None)
    started = time.perf_counter()
    summaries = make_session(config, reference, law, on_learned=hook).run(case.passes)
    guard = [f"after pass {s.iteration}: {s.guard}" for s in summaries if s.guard]
    return Outcome(case, errors(summaries), [s.status for s in summaries], guard, time.perf_counter() - started)


def verdict(outcome: Outcome, by: int) -> str:
    e, last = outcome.e, len(outcome.e) - 1
    held = held_from(e, ROW)
    aborted = sum(s != "completed" for s in outcome.statuses)
    met = held != "-" and int(held) <= by and len(e) == outcome.case.passes
    return (f"first at the row {first_at(e, ROW):>3}, held from {held:>3} to {last}; aborted {aborted}; "
            f"{'MET' if met and aborted == 0 else 'missed'} (row by {by}, held to {last}, no abort)")


def report(outcomes: list[Outcome], by: int, table: bool) -> None:
    for o in outcomes:
        print(f"  {o.case.label:<44} {verdict(o, by)}  ({o.seconds:.0f} s)")
        if table:
            for i in SHOWN:
                if i < len(o.e):
                    print(f"      pass {i:3d}  {fmt(o.e[i])}")
        for note in o.guard:
            print(f"      guard {note}")


def run_all(cases: list[Case], workers: int) -> list[Outcome]:
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(run_case, cases))


def section_rest(passes: int, workers: int) -> None:
    print(f"== 1 ms rest-to-rest, each config's own law; target {fmt(ROW)} from pass 12 through {passes - 1}")
    cases = [Case(name, name, (), passes) for name in ("task-dwell.toml", "task-hold.toml")]
    report(run_all(cases, workers), 12, table=True)


def recovery(e: np.ndarray, onset: int) -> str:
    """Passes after ``onset`` until the row holds (to the next change or the end)."""
    held = held_from(e, ROW)
    return "never" if held == "-" else str(max(0, int(held) - onset))


def section_recovery(passes: int, workers: int) -> None:
    passes = max(passes, CHANGE_PASS + 15)
    step = {"plant.disturbance.terms": [{"kind": "step", "start_iteration": CHANGE_PASS, "amplitude": [2.0, 2.0, 2.0],
                                         "time": 2.0}]}
    print("== 1 ms recovery, configs/sim.toml with noilc, guard on; target back at the row within 4 passes")
    noilc = (("learning.law", "noilc"), ("learning.initial", "inverse-dynamics"), ("learning.guard.enabled", True))
    cases = [Case("sim.toml, 5 sin 5t from pass 5", "sim.toml", noilc, CHANGE_PASS),
             Case(f"sim.toml, + a 2 N·m step from pass {CHANGE_PASS}", "sim.toml",
                  (*noilc, *step.items()), passes)]
    onset, change = run_all(cases, workers)
    print(f"  onset at pass 5: back at the row {recovery(onset.e[:CHANGE_PASS], 5)} passes after "
          f"(first at it {first_at(onset.e[5:], ROW)} after)")
    tail = change.e[CHANGE_PASS:]
    print(f"  step joining at pass {CHANGE_PASS}: back at the row {recovery(tail, 0)} passes after "
          f"(first at it {first_at(tail, ROW)} after)")
    for label, o in (("onset", onset), ("change", change)):
        rows = range(3, 14) if label == "onset" else range(CHANGE_PASS - 1, CHANGE_PASS + 10)
        for i in rows:
            print(f"      {label} pass {i:3d}  {fmt(o.e[i])}")
        for note in o.guard:
            print(f"      guard {note}")


def section_tenms(passes: int, workers: int) -> None:
    print(f"== 10 ms, the plant's masses off the model's; target (identified) the row by pass 25, held through "
          f"{passes - 1}, no abort")
    scales = [(s, s, s) for s in UNIFORM] + CORNERS
    cases = [Case(f"{base.removesuffix('.toml')} {model:<10} {'x'.join(f'{s:g}' for s in scale)}", base,
                  (("learning.model", model), ("plant.scenario.mass_scale", list(scale))), passes)
             for base in ("paper-10ms.toml", "task-dwell-10ms.toml") for model in ("identified", "nominal")
             for scale in scales]
    outcomes = run_all(cases, workers)
    report(outcomes, 25, table=False)
    for model in ("identified", "nominal"):
        mine = [o for o in outcomes if f" {model} " in o.case.label]
        met = sum("MET" in verdict(o, 25) for o in mine)
        print(f"  {model}: {met} of {len(mine)} met")


SECTIONS = {"rest": section_rest, "recovery": section_recovery, "tenms": section_tenms}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.real_tasks", description=__doc__.splitlines()[0])
    parser.add_argument("sections", nargs="*", choices=[*SECTIONS, []], help="default: every section")
    parser.add_argument("--passes", type=int, default=101, help="passes per run (default 101: 0 to 100)")
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel (default 2)")
    args = parser.parse_args(argv)
    for name in args.sections or list(SECTIONS):
        started = time.perf_counter()
        SECTIONS[name](args.passes, args.workers)
        print(f"  ({name}: {time.perf_counter() - started:.0f} s, load {os.getloadavg()[0]:.1f})\n", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
