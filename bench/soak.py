"""The soak target of issue 17: does learning last? Every shipped config, 200 passes in simulation
(100 for configs/scenario-noisy.toml), with the daemon's default law (the [learning] defaults:
law, initial and the guard on, everything else the config's own) and with the config's own law
where that is not one of the paper's (pd, asl-pd, railc). configs/sim.toml's own RAILC and
configs/guard-demo.toml's RAILC at alpha 3 with the guard are run too and reported, not judged.

    .venv/bin/python -m bench.soak                 # everything, a process pool of 2, ~10 min here
    .venv/bin/python -m bench.soak sim.toml can.toml

(as a module from the checkout's root: the DMC2610 runner is imported from tests/)

Target per run: mean max |e_j| of the last 20 passes <= 1.1 x that of passes 20-39 on every
joint, no saturated sample, no aborted pass.

configs/scenario-noisy.toml is judged over the seeds in SEEDS (its [plant.scenario] seed replaced
by each in turn; both means are taken over every seed's passes, and every seed's run must have no
saturated sample and no abort). Why: its disturbance's phase is drawn anew each pass, so each
pass's max |e_j| is a fresh draw (coefficient of variation 0.3-0.4 from pass to pass, lag-1
autocorrelation 0, no trend: log max |e_j| changes by -0.005 +- 0.011 per 100 passes over 12
seeds x 300 passes). The ratio of two 20-pass means of one seed then has a spread of about 0.1
(worst joint 0.77-1.21 over seeds 1-12, 2 of 12 above 1.1), so one seed's verdict is the draw's,
not the law's; over six seeds the pooled ratio's spread is about 0.03 and a drift of 10 % would
still show (docs/learning.md, section 5).

Backends: the CAN and serial configs need their emulators in another process; here they run on
the in-process ``sim`` backend (backend.name = "sim", backend.options dropped) with the config's
own timing, gains, limits and law, so the wire is not soaked, the loop is. The DMC2610 configs
are velocity-mode loops, which the torque-mode ``sim`` backend cannot run; they run on the
emulated card itself (tests/dmc2610_lockstep.py: the card served in this process, lockstep),
built here with make. Written for main's layout of the DMC2610 emulator (sim_backend/dmc2610/host.py).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core per worker
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from railc_hil.app.assemble import make_law, make_reference, make_session  # noqa: E402
from railc_hil.app.config import Config, LearningSection, load_config  # noqa: E402
from railc_hil.data.metrics import IterationSummary  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SKIP = {"dcs303-modbus.toml"}  # a register map, not a config
PAPERS_LAWS = {"pd", "asl-pd", "railc"}
REPORTED_ONLY = {"sim.toml", "guard-demo.toml"}  # their own (paper's) law: shown, not judged
PASSES = {"scenario-noisy.toml": 100}
SEEDS = {"scenario-noisy.toml": (1, 2, 3, 4, 5, 6)}  # judged over several draws (module docstring)
DEFAULT_PASSES = 200
RATIO_MAX = 1.1
WIRED = {"can", "modbus"}  # backends whose emulator runs in another process: soaked on "sim"


@dataclass(frozen=True)
class Job:
    config: str  # file name under configs/
    law: str  # "default" (the daemon's) or "own"
    library: str | None  # the emulated DMC2610, for its configs
    seed: int | None = None  # replaces [plant.scenario] seed (configs in SEEDS); None: the config's


@dataclass(frozen=True)
class Run:
    """One run's per-pass max |e_j| (passes, joints) and its counts."""

    job: Job
    label: str  # law, start, guard
    backend: str
    errors: np.ndarray
    saturated: int
    aborted: int
    rollbacks: int
    seconds: float


@dataclass(frozen=True)
class Result:
    job: Job  # its seed is the first run's
    label: str  # law, start, guard (and the seeds)
    backend: str
    passes: int  # the fewest any run completed
    early: np.ndarray  # mean max|e_j| of passes 20-39
    late: np.ndarray  # of the last 20
    blocks: np.ndarray  # of each 20 passes from pass 20 on: a trend, or a wandering, or one event
    worst: tuple[int, float]  # the pass from 40 on with the largest max|e_j| / early, and that ratio
    saturated: int
    aborted: int
    rollbacks: int
    seconds: float

    @property
    def ratio(self) -> np.ndarray:
        return self.late / self.early

    @property
    def meets(self) -> bool:
        return bool(np.all(self.ratio <= RATIO_MAX)) and self.saturated == 0 and self.aborted == 0 \
            and self.passes == PASSES.get(self.job.config, DEFAULT_PASSES)


def daemon_defaults(config: Config) -> Config:
    """The config with the law, start and guard switch of [learning]'s defaults (what a robot's
    config that names none gets); the law's own settings stay the config's."""
    d = LearningSection()
    data = config.model_dump()
    data["learning"].update(law=d.law, initial=d.initial)
    data["learning"]["guard"]["enabled"] = d.guard.enabled
    return Config.model_validate(data)


def soaked(config: Config) -> tuple[Config, str]:
    """A wired backend replaced by the in-process emulated plant; the backend actually run."""
    if config.backend.name not in WIRED:
        return config, config.backend.name
    data = config.model_dump()
    data["backend"] = {"name": "sim", "options": {}}
    return Config.model_validate(data), f"sim (for {config.backend.name})"


def run_job(job: Job) -> Run:
    config = load_config(CONFIGS / job.config)
    if job.law == "default":
        config = daemon_defaults(config)
    config, backend = soaked(config)
    passes = PASSES.get(job.config, DEFAULT_PASSES)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        data = config.model_dump()
        data["store"]["path"], data["output"]["plots"] = str(Path(tmp) / "s.sqlite"), False
        if job.seed is not None:
            data["plant"]["scenario"]["seed"] = job.seed
        config = Config.model_validate(data)
        summaries = _run(config, passes, job.library)
    lc = config.learning
    label = f"{lc.law}, {lc.initial}, guard {'on' if lc.guard.enabled else 'off'}"
    e = np.array([[np.nan if x is None else x for x in s.max_abs_error] for s in summaries], dtype=float)
    return Run(job, label, backend, e, sum(sum(s.saturated_samples) for s in summaries),
               sum(s.status != "completed" for s in summaries), sum(s.guard is not None for s in summaries),
               time.perf_counter() - start)


def judged(runs: list[Run]) -> Result:
    """The runs of one config and law (one, or one per seed) as one result: each mean is taken
    over every run's passes, the counts are summed."""
    first, n_joints = runs[0], runs[0].errors.shape[1]
    passes = min(len(r.errors) for r in runs)
    done = passes == PASSES.get(first.job.config, DEFAULT_PASSES)
    e = np.stack([r.errors[:passes] for r in runs])  # (runs, passes, joints)
    early = e[:, 20:40].mean(axis=(0, 1)) if passes >= 40 else np.full(n_joints, np.nan)
    late = e[:, -20:].mean(axis=(0, 1)) if done else np.full(n_joints, np.nan)
    blocks = np.array([e[:, k:k + 20].mean(axis=(0, 1)) for k in range(20, passes - 19, 20)])
    tail = e[:, 40:].reshape(-1, n_joints) / early if passes > 40 else np.full((1, n_joints), np.nan)
    k = int(np.nanargmax(np.nanmax(tail, axis=1))) if np.isfinite(tail).any() else 0
    seeds = [r.job.seed for r in runs if r.job.seed is not None]
    label = first.label + (f"; seeds {seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else "")
    return Result(first.job, label, first.backend, passes, early, late, blocks,
                  (40 + k % max(1, passes - 40), float(np.nanmax(tail[k]))), sum(r.saturated for r in runs),
                  sum(r.aborted for r in runs), sum(r.rollbacks for r in runs), sum(r.seconds for r in runs))


def _run(config: Config, passes: int, library: str | None) -> list[IterationSummary]:
    if config.backend.name == "dmc2610":
        from tests.dmc2610_lockstep import run as card_run  # the in-process card runner, beside the tests

        assert library is not None
        summaries, card, _ = card_run(config, Path(library), passes)
        assert card.api_errors() == 0, card.last_error()
        return summaries
    reference = make_reference(config)
    return make_session(config, reference, make_law(config, reference.n_samples, reference=reference)).run(passes)


def jobs(names: list[str], library: str | None) -> list[Job]:
    """One job per config, law and seed (so the pool runs a config's seeds side by side)."""
    out = []
    for name in names:
        laws = ["default"]
        if load_config(CONFIGS / name).learning.law not in PAPERS_LAWS or name in REPORTED_ONLY:
            laws.append("own")
        out += [Job(name, law, library, seed) for law in laws for seed in SEEDS.get(name, (None,))]
    return out


def grouped(runs: list[Run]) -> list[Result]:
    """Runs grouped by config and law, in the jobs' order."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        groups.setdefault((r.job.config, r.job.law), []).append(r)
    return [judged(g) for g in groups.values()]


def fmt(values: np.ndarray, spec: str) -> str:
    return " ".join(f"{v:{spec}}" for v in values)


def print_table(results: list[Result]) -> None:
    print("| config | law (start, guard) | backend run | passes | mean max\\|e_j\\| 20-39 | last 20 | last 20 / "
          "20-39 | sat | aborted | roll-backs | target |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        verdict = "met" if r.meets else "MISSED"
        if r.job.law == "own" and r.job.config in REPORTED_ONLY:
            verdict = f"({verdict}; reported)"
        print(f"| {r.job.config} | {r.label} | {r.backend} | {r.passes} | {fmt(r.early, '.2e')} | {fmt(r.late, '.2e')} "
              f"| {fmt(r.ratio, '.2f')} | {r.saturated} | {r.aborted} | {r.rollbacks} | {verdict} |")


def print_misses(results: list[Result]) -> None:
    """For each run that misses: the 20-pass means relative to passes 20-39 (a growing trend is
    drift; ups and downs are a floor wandering) and the worst pass (one event dominates a mean)."""
    for r in results:
        if r.meets or len(r.blocks) == 0:
            continue
        rel = " | ".join(fmt(b / r.early, ".2f") for b in r.blocks)
        print(f"  {r.job.config}, {r.label}: 20-pass means / passes 20-39: {rel}; worst pass from 40: "
              f"{r.worst[0]} at {r.worst[1]:.3g}x")


def main(argv: list[str]) -> int:
    shipped = sorted(p.name for p in CONFIGS.glob("*.toml") if p.name not in SKIP)
    unknown = [a for a in argv if a not in shipped]
    if unknown:
        print(f"unknown config {', '.join(unknown)}; choose from {', '.join(shipped)}", file=sys.stderr)
        return 2
    names = argv or shipped
    with tempfile.TemporaryDirectory() as build:
        library = None
        if any(load_config(CONFIGS / n).backend.name == "dmc2610" for n in names):
            from sim_backend.dmc2610.host import build_library

            library = str(build_library(Path(build)))
        start = time.perf_counter()
        with ProcessPoolExecutor(2) as pool:
            results = grouped(list(pool.map(run_job, jobs(names, library))))
    print_table(results)
    print_misses(results)
    print(f"\n{sum(r.meets for r in results if r.job.config not in REPORTED_ONLY or r.job.law == 'default')} of "
          f"{sum(r.job.config not in REPORTED_ONLY or r.job.law == 'default' for r in results)} judged runs meet the "
          f"target; {time.perf_counter() - start:.0f} s wall, {sum(r.seconds for r in results):.0f} s in runs")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
