"""The ``railc-hil`` command."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from railc_hil import plots, table1
from railc_hil.assemble import (
    LAWS,
    make_law,
    make_limits,
    make_reference,
    spectral_radius,
    stable_gain_scale,
    with_overrides,
)
from railc_hil.backends import BackendError, create_backend
from railc_hil.config import Config, ConfigError, load_config
from railc_hil.loop import PassSignals, SteppedClock
from railc_hil.metrics import IterationSummary
from railc_hil.session import Session
from railc_hil.store import Store
from railc_hil.trajectory import ReferenceError

DEFAULT_CONFIG = Path("configs/sim.toml")
EXIT_USAGE = 2


class Progress:
    """A one-line bar on a terminal; silent when stderr is a file (the daemon's journal)."""

    def __init__(self, total: int, out: TextIO) -> None:
        self.total, self.out, self.t0 = total, out, time.perf_counter()
        self.live = out.isatty()

    def update(self, done: int) -> None:
        if self.live:
            width = 30
            filled = int(width * done / max(self.total, 1))
            elapsed = time.perf_counter() - self.t0
            self.out.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} passes {elapsed:5.1f} s")
            self.out.flush()

    def finish(self) -> None:
        if self.live:
            self.out.write("\n")


def row(summary: IterationSummary) -> str:
    e = " ".join(f"{x:9.2e}" for x in summary.max_abs_error)
    r = " ".join(f"{x:9.2e}" for x in summary.rms_error)
    tau = " ".join(f"{x:6.1f}" for x in summary.peak_torque)
    sat = " ".join(f"{x:4d}" for x in summary.saturated_samples)
    return f"{summary.iteration:3d}  {e}   {r}   {tau}   {sat}"


HEADER = (
    f"{'it':>3}  {'max|e1|':>9} {'max|e2|':>9} {'max|e3|':>9}   {'rms e1':>9} {'rms e2':>9} {'rms e3':>9}"
    f"   {'|tau1|':>6} {'|tau2|':>6} {'|tau3|':>6}   {'sat':>4} {'':>4} {'':>4}"
)


@dataclass
class RunOutcome:
    run_id: int
    summaries: list[IterationSummary] = field(default_factory=list)
    first_q: np.ndarray | None = None
    last_q: np.ndarray | None = None


def execute(config: Config, config_text: str, as_json: bool, human: TextIO) -> RunOutcome:
    """One run of ``config.run.iterations`` passes, stored, printed as it goes."""
    reference = make_reference(config)
    warn_if_unstable(config, reference)
    law = make_law(config, reference.n_samples)
    axes = create_backend(config)
    with Store(config.store.path) as store:
        run_id = store.create_run(
            law.name,
            config.backend.name,
            reference.n_axes,
            reference.sample_time,
            reference.n_samples,
            config_text,
        )
        outcome = RunOutcome(run_id)
        progress = Progress(config.run.iterations, sys.stderr)
        print(
            f"run {run_id}: law {config.learning.law}, backend {config.backend.name}, "
            f"Ts {reference.sample_time * 1e3:g} ms, {reference.n_samples} samples/pass",
            file=human,
        )
        print(HEADER, file=human)

        def on_pass(summary: IterationSummary, signals: PassSignals) -> None:
            outcome.summaries.append(summary)
            if outcome.first_q is None:
                outcome.first_q = signals.q
            outcome.last_q = signals.q
            if as_json:
                print(json.dumps(summary.to_json()), flush=True)
            progress.update(len(outcome.summaries))
            if progress.live:
                human.write("\r\033[K")
            print(row(summary), file=human, flush=True)

        session = Session(
            axes, law, reference, make_limits(config), SteppedClock(reference.sample_time), store, run_id, on_pass
        )
        session.run(config.run.iterations)
        progress.finish()
    if config.output.plots_dir:
        write_plots(config, reference, outcome, human)
    return outcome


def write_plots(config: Config, reference, outcome: RunOutcome, human: TextIO) -> None:
    folder = config.output.plots_dir / f"run-{outcome.run_id}"
    folder.mkdir(parents=True, exist_ok=True)
    law = config.learning.law
    last = outcome.summaries[-1].iteration
    made = [
        plots.error_trend(outcome.summaries, folder / "max-error.png", f"{law}: max |e_j| per iteration"),
        plots.tracking(
            reference,
            {"iteration 0": outcome.first_q, f"iteration {last}": outcome.last_q},
            folder / "tracking.png",
            f"{law}: q vs q_d, first and last pass",
        ),
    ]
    print("plots: " + ", ".join(str(p) for p in made), file=human)


def cmd_run(args: argparse.Namespace) -> int:
    config, text = _load(args)
    human = sys.stderr if args.json else sys.stdout
    execute(config, text, args.json, human)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    config, text = _load(args)
    human = sys.stderr if args.json else sys.stdout
    results = {}
    for law in ("asl-pd", "railc"):
        outcome = execute(with_overrides(config, law=law), text, args.json, human)
        results[law] = outcome.summaries
    print("\nTable I, max |e_j| (paper vs ours; see docs/table1.md for why they differ)", file=human)
    print(table1.format_table(results), file=human)
    return 0


def cmd_gain_bound(args: argparse.Namespace) -> int:
    config, _ = _load(args)
    reference = make_reference(config)
    radius, scale = spectral_radius(config, reference), stable_gain_scale(config, reference)
    kp, kd = config.gains.kp, config.gains.kd
    print(f"Ts = {reference.sample_time * 1e3:g} ms, Kp = {kp}, Kd = {kd}")
    print(f"worst spectral radius along the reference: {radius:.4f} ({'stable' if radius < 1 else 'UNSTABLE'})")
    print(
        f"largest stable scale of these gains: {scale:.3f}x, i.e. Kp < {[round(k * scale, 2) for k in kp]},"
        f" Kd < {[round(k * scale, 2) for k in kd]}"
    )
    return 0


def warn_if_unstable(config: Config, reference) -> None:
    radius = spectral_radius(config, reference)
    if radius >= 1:
        scale = stable_gain_scale(config, reference)
        print(
            f"warning: gains Kp = {config.gains.kp}, Kd = {config.gains.kd} make the sampled loop unstable at "
            f"Ts = {reference.sample_time:g} s (spectral radius {radius:.2f}; stable below {scale:.2f}x these "
            "gains, docs/gain-bound.md)",
            file=sys.stderr,
        )


def _load(args: argparse.Namespace) -> tuple[Config, str]:
    config = load_config(args.config)
    config = with_overrides(config, iterations=args.iterations, law=getattr(args, "law", None))
    return config, args.config.read_text()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="railc-hil", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="TOML config (default: %(default)s)")
        p.add_argument("--iterations", type=int, help="passes to run (overrides run.iterations)")
        p.add_argument("--json", action="store_true", help="one JSON object per iteration on stdout")

    run = sub.add_parser("run", help="run the learning loop on the configured backend")
    common(run)
    run.add_argument("--law", choices=LAWS, help="learning law (overrides learning.law)")
    run.set_defaults(func=cmd_run)

    compare = sub.add_parser("compare", help="run ASL-PD and RAILC and print Table I beside the paper's")
    common(compare)
    compare.set_defaults(func=cmd_compare)

    bound = sub.add_parser("gain-bound", help="the sampled-data stability bound of the configured gains")
    bound.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="TOML config (default: %(default)s)")
    bound.set_defaults(func=cmd_gain_bound, iterations=None)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        for line in exc.lines:
            print(f"config error: {line}", file=sys.stderr)
        return EXIT_USAGE
    except (ReferenceError, BackendError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
