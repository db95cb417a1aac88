"""What `railc-hil run` and `compare` print while a run goes: a header, a row per pass, one JSON
line per pass with --json (each with its ``run_id``), and the progress bar (railc_hil.app.progress).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import TextIO

from railc_hil.app.config import Config
from railc_hil.app.progress import Progress
from railc_hil.app.run_sequence import RunObserver
from railc_hil.control.laws import LearningLaw
from railc_hil.data.descriptor import RunDescriptor
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.signals import PassSignals
from railc_hil.data.states import PassStatus, RunStatus
from railc_hil.data.store import RunInfo
from railc_hil.runtime.session import Session


def _cells(values: list, fmt: str, widths: list[int]) -> str:
    return " ".join(f"{x:{w}{fmt}}" if x is not None else f"{'-':>{w}}" for x, w in zip(values, widths))


ERROR, PEAK = "max|e_{}|", "|u_{}|"  # the columns per joint, by its name


def _widths(names: list[str], label: str, least: int) -> list[int]:
    return [max(least, len(label.format(name))) for name in names]


def row(summary: IterationSummary, names: list[str]) -> str:
    """One pass, ``header``'s columns: max |e|, the peak |command| and the saturated samples per
    joint, 74 columns wide for three joints named as the de-icing arm's (max|e_q1| ...), so an
    80-column terminal wraps nothing (the rms errors are in --json, the store and its exports).
    An abort's reason and a guard's action follow on a line of their own."""
    e = _cells(summary.max_abs_error, ".2e", _widths(names, ERROR, 9))
    tau = _cells(summary.peak_torque, ".1f", _widths(names, PEAK, 6))
    sat = " ".join(f"{x:4d}" for x in summary.saturated_samples)
    line = f"{summary.iteration:3d}  {e}   {tau}   {sat}"
    if summary.status != PassStatus.COMPLETED:
        line += f"\n     ABORTED: {summary.reason}"
    return line + (f"\n     {summary.guard}" if summary.guard else "")


def header(names: list[str]) -> str:
    """The table's header, the joints by name, aligned with ``row``."""

    def columns(label: str, least: int) -> str:
        return " ".join(f"{label.format(n):>{w}}" for n, w in zip(names, _widths(names, label, least)))

    sat = " ".join([f"{'sat':>4}", *[f"{'':>4}"] * (len(names) - 1)])
    return f"{'it':>3}  {columns(ERROR, 9)}   {columns(PEAK, 6)}   {sat}".rstrip()


def units_line(descriptor: RunDescriptor) -> str:
    """The table's units: each joint's error unit and the command's (what |u| is in)."""
    errors = ", ".join(f"{n} {u}" for n, u in zip(descriptor.joint_names, descriptor.position_units))
    # 78 columns for the de-icing arm, as the table (was 94)
    return f"errors in {errors}; peak |u| in {', '.join(descriptor.command_units)}; sat: samples at limit"


def json_line(run_id: int, summary: IterationSummary) -> str:
    """One pass as a JSON object, with the run it belongs to first."""
    return json.dumps({"run_id": run_id, **summary.to_json()})


@dataclass
class RunOutcome:
    run_id: int = 0
    summaries: list[IterationSummary] = field(default_factory=list)
    status: RunStatus = RunStatus.COMPLETED
    descriptor: RunDescriptor | None = None  # the run's, once it is recorded
    emulated: bool = False  # an emulator was told each pass's index (so its disturbance acted as configured)


class TablePrinter(RunObserver):
    """`railc-hil run`: a header and a row per pass on ``human`` (unless quiet), a JSON line per
    pass on stdout with --json, and the progress bar."""

    def __init__(self, config: Config, as_json: bool, human: TextIO, progress: Progress, quiet: bool = False) -> None:
        self.config, self.as_json, self.human, self.progress, self.quiet = config, as_json, human, progress, quiet
        self.outcome = RunOutcome()
        self.names: list[str] = []  # the run's joints, once it started

    def started(self, run: RunInfo, law: LearningLaw, resumed: bool) -> None:
        d = run.descriptor
        self.outcome.run_id, self.outcome.descriptor, self.names = run.id, d, list(d.joint_names)
        self.progress.start(self.config.run.iterations, law.iteration, d.n_samples)
        start = f", continuing at iteration {law.iteration}" if resumed else ""
        self._say(f"run {run.id}: law {d.law.name}, backend {d.backend}, {d.command_mode} mode, "
                  f"Ts {d.sample_time * 1e3:g} ms, {d.n_samples} samples/pass{start}\n{units_line(d)}\n"
                  + header(self.names))

    def sample_hook(self, sample_time: float):
        return self.progress.sample_hook(sample_time)

    def on_pass(self, summary: IterationSummary, signals: PassSignals | None) -> None:
        self.outcome.summaries.append(summary)
        self.progress.pass_done(summary.iteration)
        if self.as_json:
            with self.progress.hidden():
                print(json_line(self.outcome.run_id, summary), flush=True)
        self._say(row(summary, self.names))

    def finished(self, session: Session) -> None:
        self.progress.finish()
        self.outcome.emulated = session.control is not None

    def _say(self, text: str) -> None:
        if not self.quiet:
            with self.progress.hidden():
                print(text, file=self.human, flush=True)
