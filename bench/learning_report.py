"""The numbers of docs/learning.md, from one invocation (about two minutes here):

    .venv/bin/python bench/learning_report.py

1. the paper's experiment (configs/learning.toml, 30 passes): plain RAILC and ASL-PD against
   railc-lead, railc-q and railc-adaptive; errors at iterations 15 and 29, and the first pass at
   which each joint is at or below the paper's iteration-15 RAILC figure;
2. the noisy scenario (configs/scenario-noisy.toml): RAILC against railc-q, mean max |e_j| over
   passes 15-19 and 25-29 (the disturbance phase is random, so single passes scatter);
3. the divergence guard (configs/guard-demo.toml, alpha = 3): with and without the guard.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from railc_hil.app.assemble import make_law, make_reference, make_session, with_overrides
from railc_hil.app.config import Config, load_config
from railc_hil.data.metrics import IterationSummary
from railc_hil.report.table1 import PAPER

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TARGET = PAPER["railc"][15]


def run(config: Config) -> list[IterationSummary]:
    reference = make_reference(config)
    return make_session(config, reference, make_law(config, reference.n_samples)).run(config.run.iterations)


def fmt(values) -> str:
    return " ".join(f"{v:8.2e}" if v is not None else "       -" for v in values)


def first_at_target(summaries: list[IterationSummary]) -> list[str]:
    hits = []
    for j in range(3):
        it = next((s.iteration for s in summaries if s.max_abs_error[j] is not None
                   and s.max_abs_error[j] <= TARGET[j]), None)
        hits.append("-" if it is None else str(it))
    return hits


def paper_experiment() -> None:
    config = load_config(CONFIGS / "learning.toml")
    print(f"1. paper's experiment, 1 kHz, Kp = Kd = 30, {config.run.iterations} passes "
          f"(target: paper's it-15 RAILC {fmt(TARGET)})")
    print(f"{'law':<15} {'alpha':>5}  {'max|e_j| it 15':<27}  {'max|e_j| it 29':<27}  first pass at target")
    for law, alpha in (("railc", 0.8), ("asl-pd", 1.0), ("railc-lead", 0.8), ("railc-q", 1.2),
                       ("railc-adaptive", 0.8)):
        summaries = run(with_overrides(config, law=law).model_copy(
            update={"learning": config.learning.model_copy(update={"law": law, "alpha": alpha})}))
        last = summaries[-1]
        print(f"{law:<15} {alpha:5.2g}  {fmt(summaries[15].max_abs_error)}  {fmt(last.max_abs_error)}  "
              f"{' / '.join(first_at_target(summaries))}  peak|tau| {fmt(last.peak_torque)}")


def noisy_scenario() -> None:
    config = load_config(CONFIGS / "scenario-noisy.toml")
    print("\n2. noisy scenario (noise 1e-5, qdot from q, random disturbance phase, reset +-1e-3, masses +-20 %)")
    print(f"{'law':<10}  {'mean max|e_j| 15-19':<27}  {'mean max|e_j| 25-29':<27}  {'max|e_j| it 29'}")
    for law in ("railc", "railc-q"):
        summaries = run(with_overrides(config, law=law))
        errs = np.array([s.max_abs_error for s in summaries], dtype=float)
        print(f"{law:<10}  {fmt(errs[15:20].mean(axis=0))}  {fmt(errs[25:30].mean(axis=0))}  {fmt(errs[29])}")


def guard_demo() -> None:
    config = load_config(CONFIGS / "guard-demo.toml")
    print("\n3. divergence guard, plain RAILC with alpha = 3")
    plain = config.model_copy(update={"learning": config.learning.model_copy(
        update={"guard": config.learning.guard.model_copy(update={"enabled": False})})})
    for name, cfg in (("without guard", plain), ("with guard", config)):
        summaries = run(cfg)
        last = summaries[-1]
        print(f"{name:<14} passes run {len(summaries):2d}, last pass {last.iteration} {last.status}"
              f"{' (' + last.reason + ')' if last.reason else ''}: max|e_j| {fmt(last.max_abs_error)}")
        for s in summaries:
            if s.guard:
                print(f"    after pass {s.iteration}: {s.guard}")


if __name__ == "__main__":
    paper_experiment()
    noisy_scenario()
    guard_demo()
