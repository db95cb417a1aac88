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


ERROR, RMS, PEAK = "max|e_{}|", "rms e_{}", "|u_{}|"  # the columns per joint, by its name


def _widths(names: list[str], label: str, least: int) -> list[int]:
    return [max(least, len(label.format(name))) for name in names]


def row(summary: IterationSummary, names: list[str]) -> str:
    """A pass: max and RMS error, peak |command| and saturated samples per joint (``header``'s columns)."""
    e = _cells(summary.max_abs_error, ".2e", _widths(names, ERROR, 9))
    r = _cells(summary.rms_error, ".2e", _widths(names, RMS, 9))
    tau = _cells(summary.peak_torque, ".1f", _widths(names, PEAK, 6))
    sat = " ".join(f"{x:4d}" for x in summary.saturated_samples)
    line = f"{summary.iteration:3d}  {e}   {r}   {tau}   {sat}"
    if summary.status != PassStatus.COMPLETED:
        line += f"   ABORTED: {summary.reason}"
    return line + (f"\n     {summary.guard}" if summary.guard else "")


def header(names: list[str]) -> str:
    """The table's header, the joints by name, aligned with ``row``."""

    def columns(label: str, least: int) -> str:
        return " ".join(f"{label.format(n):>{w}}" for n, w in zip(names, _widths(names, label, least)))

    sat = " ".join([f"{'sat':>4}", *[f"{'':>4}"] * (len(names) - 1)])
    return f"{'it':>3}  {columns(ERROR, 9)}   {columns(RMS, 9)}   {columns(PEAK, 6)}   {sat}"


def units_line(descriptor: RunDescriptor) -> str:
    """The table's units: each joint's error unit and the command's (what |u| is in)."""
    errors = ", ".join(f"{n} {u}" for n, u in zip(descriptor.joint_names, descriptor.position_units))
    return f"errors in {errors}; |u| (peak command) in {', '.join(descriptor.command_units)}; sat: samples at the limit"


def json_line(run_id: int, summary: IterationSummary) -> str:
    """One pass as a JSON object, with the run it belongs to first."""
    return json.dumps({"run_id": run_id, **summary.to_json()})


@dataclass
class RunOutcome:
    run_id: int = 0
    summaries: list[IterationSummary] = field(default_factory=list)
    status: RunStatus = RunStatus.COMPLETED
    descriptor: RunDescriptor | None = None  # the run's, once it is recorded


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

    def _say(self, text: str) -> None:
        if not self.quiet:
            with self.progress.hidden():
                print(text, file=self.human, flush=True)
