"""The ``railc-hil`` command."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn, TextIO

import numpy as np

from railc_hil.app.assemble import (
    LAWS,
    make_reference,
    spectral_radius,
    stable_gain_scale,
    with_overrides,
)
from railc_hil.app.config import Config, ConfigError, load_config, read_config_text
from railc_hil.app.exit_codes import ExitCode
from railc_hil.app.run_sequence import RunObserver, RunPlan, execute_run
from railc_hil.control.laws import LearningLaw
from railc_hil.control.trajectory import Reference, ReferenceError
from railc_hil.data.export import ExportError, export_run
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.profile_file import ProfileError
from railc_hil.data.signals import PassSignals
from railc_hil.data.states import PassStatus, RunStatus
from railc_hil.data.store import Store, StoreError
from railc_hil.hal.axes import BackendUnavailable
from railc_hil.hal.registry import BackendError, emulator_server
from railc_hil.report import plots, table1
from railc_hil.runtime.session import Session
from railc_hil.telemetry import monitor
from railc_hil.telemetry.publisher import TelemetryError, Unreachable

DEFAULT_CONFIG = Path("configs/sim.toml")
BAD_INPUT = (ConfigError, ReferenceError, BackendError, StoreError, ProfileError, TelemetryError, ExportError)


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
            bar = "#" * filled + "." * (width - filled)
            self.out.write(f"\r[{bar}] {done}/{self.total} passes {elapsed:5.1f} s")
            self.out.flush()

    def finish(self) -> None:
        if self.live:
            self.out.write("\n")


def _cells(values: list, fmt: str, width: int) -> str:
    return " ".join(f"{x:{fmt}}" if x is not None else f"{'-':>{width}}" for x in values)


def row(summary: IterationSummary) -> str:
    e = _cells(summary.max_abs_error, "9.2e", 9)
    r = _cells(summary.rms_error, "9.2e", 9)
    tau = _cells(summary.peak_torque, "6.1f", 6)
    sat = " ".join(f"{x:4d}" for x in summary.saturated_samples)
    line = f"{summary.iteration:3d}  {e}   {r}   {tau}   {sat}"
    if summary.status != PassStatus.COMPLETED:
        line += f"   ABORTED: {summary.reason}"
    return line + (f"\n     {summary.guard}" if summary.guard else "")


HEADER = (
    f"{'it':>3}  {'max|e1|':>9} {'max|e2|':>9} {'max|e3|':>9}   {'rms e1':>9} {'rms e2':>9} {'rms e3':>9}"
    f"   {'|tau1|':>6} {'|tau2|':>6} {'|tau3|':>6}   {'sat':>4} {'':>4} {'':>4}"
)


@dataclass
class RunOutcome:
    run_id: int = 0
    summaries: list[IterationSummary] = field(default_factory=list)
    first_q: np.ndarray | None = None
    last_q: np.ndarray | None = None
    status: RunStatus = RunStatus.COMPLETED


class TablePrinter(RunObserver):
    """`railc-hil run`: a header, a row per pass (and a JSON line with --json), the progress bar."""

    def __init__(self, config: Config, as_json: bool, human: TextIO) -> None:
        self.config, self.as_json, self.human = config, as_json, human
        self.outcome = RunOutcome()
        self.progress: Progress | None = None

    def started(self, run_id: int, law: LearningLaw, reference: Reference, resumed: bool) -> None:
        self.outcome.run_id = run_id
        self.progress = Progress(self.config.run.iterations - law.iteration, sys.stderr)
        start = f", continuing at iteration {law.iteration}" if resumed else ""
        print(f"run {run_id}: law {self.config.learning.law}, backend {self.config.backend.name}, "
              f"Ts {reference.sample_time * 1e3:g} ms, {reference.n_samples} samples/pass{start}", file=self.human)
        print(HEADER, file=self.human)

    def on_pass(self, summary: IterationSummary, signals: PassSignals | None) -> None:
        outcome = self.outcome
        outcome.summaries.append(summary)
        if signals is not None and summary.status == PassStatus.COMPLETED:
            if outcome.first_q is None:
                outcome.first_q = signals.q
            outcome.last_q = signals.q
        if self.as_json:
            print(json.dumps(summary.to_json()), flush=True)
        assert self.progress is not None
        self.progress.update(len(outcome.summaries))
        if self.progress.live:
            self.human.write("\r\033[K")
        print(row(summary), file=self.human, flush=True)

    def finished(self, session: Session) -> None:
        if self.progress is not None:
            self.progress.finish()


def execute(
    config: Config,
    config_text: str,
    as_json: bool,
    human: TextIO,
    resume: int | None = None,
    profile: Path | None = None,
) -> RunOutcome:
    """One run of passes up to ``config.run.iterations``, stored, printed as it goes."""
    warn_if_unstable(config, make_reference(config))
    printer = TablePrinter(config, as_json, human)
    result = execute_run(config, config_text, RunPlan(config.run.iterations, resume=resume, profile=profile), printer)
    outcome = printer.outcome
    outcome.status = result.status
    if result.reason:
        print(f"run {result.run_id} {result.status}: {result.reason}; completed passes are stored, "
              f"`railc-hil run --resume {result.run_id}` continues", file=human)
    if config.output.plots and outcome.last_q is not None:
        write_plots(config, make_reference(config), outcome, human)
    return outcome


def write_plots(config: Config, reference: Reference, outcome: RunOutcome, human: TextIO) -> None:
    folder = config.output.plots_dir / f"run-{outcome.run_id}"
    folder.mkdir(parents=True, exist_ok=True)
    law = config.learning.law
    done = [s for s in outcome.summaries if s.status == "completed"]
    made = [
        plots.error_trend(done, folder / "max-error.png", f"{law}: max |e_j| per iteration"),
        plots.tracking(
            reference,
            {f"iteration {done[0].iteration}": outcome.first_q, f"iteration {done[-1].iteration}": outcome.last_q},
            folder / "tracking.png",
            f"{law}: q vs q_d, first and last pass",
        ),
    ]
    print("plots: " + ", ".join(str(p) for p in made), file=human)


def exit_code(outcome: RunOutcome) -> int:
    return ExitCode.ABORTED if outcome.status == RunStatus.ABORTED else ExitCode.OK


def cmd_run(args: argparse.Namespace) -> int:
    config, text = _load(args)
    human = sys.stderr if args.json else sys.stdout
    return exit_code(execute(config, text, args.json, human, args.resume, args.profile))


def cmd_compare(args: argparse.Namespace) -> int:
    config, text = _load(args)
    human = sys.stderr if args.json else sys.stdout
    results = {}
    for law in ("asl-pd", "railc"):
        outcome = execute(with_overrides(config, law=law), text, args.json, human)
        if outcome.status != RunStatus.COMPLETED:
            return exit_code(outcome)
        results[law] = outcome.summaries
    print("\nTable I, max |e_j| (paper vs ours; see docs/table1.md for why they differ)", file=human)
    print(table1.format_table(results), file=human)
    return 0


def cmd_gain_bound(args: argparse.Namespace) -> int:
    config, _ = _load(args)
    reference = make_reference(config)
    radius, scale = spectral_radius(config, reference), stable_gain_scale(config, reference)
    kp, kd = config.gains.kp, config.gains.kd
    verdict = "stable" if radius < 1 else "UNSTABLE"
    print(f"Ts = {reference.sample_time * 1e3:g} ms, Kp = {kp}, Kd = {kd}")
    print(f"worst spectral radius along the reference: {radius:.4f} ({verdict})")
    print(f"largest stable scale of these gains: {scale:.3f}x, i.e. Kp < {[round(k * scale, 2) for k in kp]},"
          f" Kd < {[round(k * scale, 2) for k in kd]}")
    return 0


def cmd_runs(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    with Store(config.store.path) as store:
        print(f"{'run':>4}  {'created (UTC)':<19}  {'law':<10} {'backend':<8} {'Ts':>7} {'passes':>6}  "
              f"{'status':<11} {'from':>4}  reason")
        for r in store.runs():
            print(f"{r.id:>4}  {r.created_at[:19]:<19}  {r.law:<10} {r.backend:<8} {r.sample_time * 1e3:5g}ms "
                  f"{r.iterations:>6}  {r.status:<11} {r.resumed_from if r.resumed_from else '':>4}  {r.reason or ''}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    out = args.output or Path(f"var/export/run-{args.run}" + (".npz" if args.format == "npz" else ""))
    with Store(config.store.path) as store:
        written = export_run(store, args.run, args.format, out)
    for path in written:
        print(path)
    return 0


def cmd_daemon(args: argparse.Namespace) -> int:
    from railc_hil.app.daemon import run_daemon

    config = load_config(args.config)
    return run_daemon(config, read_config_text(args.config))


def cmd_sim_plant(args: argparse.Namespace) -> int:
    """The emulated plant in its own process, behind a wire protocol, until SIGTERM / SIGINT."""
    config = load_config(args.config)
    kind, endpoint = ("can", args.can) if args.can is not None else ("serial", args.serial or "")
    return emulator_server(kind)(config, endpoint)


def warn_if_unstable(config: Config, reference: Reference) -> None:
    radius = spectral_radius(config, reference)
    if radius >= 1:
        scale = stable_gain_scale(config, reference)
        print(f"warning: gains Kp = {config.gains.kp}, Kd = {config.gains.kd} make the sampled loop unstable "
              f"at Ts = {reference.sample_time:g} s (spectral radius {radius:.2f}; stable below {scale:.2f}x "
              "these gains, docs/gain-bound.md)", file=sys.stderr)


def _load(args: argparse.Namespace) -> tuple[Config, str]:
    config = load_config(args.config)
    config = with_overrides(config, iterations=args.iterations, law=getattr(args, "law", None))
    return config, read_config_text(args.config)


class Parser(argparse.ArgumentParser):
    """argparse's errors as one line (status 2), like every other bad input."""

    def error(self, message: str) -> NoReturn:
        self.exit(ExitCode.USAGE, f"{self.prog}: {message} (see {self.prog} --help)\n")


def positive_int(text: str) -> int:
    """A count or a run id: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1 or str(value) != text.strip().lstrip("+"):
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="railc-hil", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    def with_config(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="TOML config (default: %(default)s)")
        return p

    def common(p: argparse.ArgumentParser) -> None:
        with_config(p)
        p.add_argument("--iterations", type=positive_int, help="passes to run (overrides run.iterations)")
        p.add_argument("--json", action="store_true", help="one JSON object per iteration on stdout")

    run = sub.add_parser("run", help="run the learning loop on the configured backend")
    common(run)
    run.add_argument("--law", choices=LAWS, help="learning law (overrides learning.law)")
    start = run.add_mutually_exclusive_group()
    start.add_argument("--resume", type=positive_int, metavar="RUN", help="continue from RUN's last completed pass")
    start.add_argument("--profile", type=Path, metavar="FILE", help="start from a profile file (.npz)")
    run.set_defaults(func=cmd_run)

    compare = sub.add_parser("compare", help="run ASL-PD and RAILC and print Table I beside the paper's")
    common(compare)
    compare.set_defaults(func=cmd_compare)

    bound = with_config(sub.add_parser("gain-bound", help="the sampled-data stability bound of the gains"))
    bound.set_defaults(func=cmd_gain_bound, iterations=None)

    runs = with_config(sub.add_parser("runs", help="list the stored runs"))
    runs.set_defaults(func=cmd_runs)

    export = with_config(sub.add_parser("export", help="export a stored run to CSV files or one NPZ"))
    export.add_argument("run", type=positive_int, metavar="RUN")
    export.add_argument("--format", choices=("csv", "npz"), default="npz")
    export.add_argument("-o", "--output", type=Path, help="file (npz) or folder (csv)")
    export.set_defaults(func=cmd_export)

    daemon = with_config(sub.add_parser("daemon", help="the long-running service (systemd Type=notify)"))
    daemon.set_defaults(func=cmd_daemon)

    plant = with_config(sub.add_parser("sim-plant", help="serve the emulated plant over CAN or serial"))
    wire = plant.add_mutually_exclusive_group(required=True)
    wire.add_argument("--can", metavar="INTERFACE:CHANNEL", help="e.g. socketcan:vcan0 or virtual:bus0")
    wire.add_argument("--serial", nargs="?", const="", metavar="TTY[,TTY...]",
                      help="Modbus RTU slaves on a new pseudo-terminal per line of the register map (or on the "
                           "given ttys; a path that does not exist becomes a symlink to a new one); prints the paths")
    plant.set_defaults(func=cmd_sim_plant)
    monitor.add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run a command; every expected failure is one line on stderr and a status of
    railc_hil.app.exit_codes, never a traceback."""
    try:
        args = build_parser().parse_args(argv)
        logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
        return args.func(args)
    except ConfigError as exc:
        for line in exc.lines:
            print(f"config error: {line}", file=sys.stderr)
        return ExitCode.USAGE
    except Unreachable as exc:  # fetch-profile: the robot
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.UNREACHABLE
    except BAD_INPUT as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except BackendUnavailable as exc:
        print(f"error: backend unavailable: {exc}", file=sys.stderr)
        return ExitCode.UNREACHABLE
    except KeyboardInterrupt:
        print("railc-hil: interrupted (Ctrl-C) during start-up; no drive was enabled", file=sys.stderr)
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
