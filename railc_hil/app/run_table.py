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
from railc_hil.control.trajectory import Reference
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.signals import PassSignals
from railc_hil.data.states import PassStatus, RunStatus
from railc_hil.runtime.session import Session


def _cells(values: list, fmt: str, width: int) -> str:
    return " ".join(f"{x:{fmt}}" if x is not None else f"{'-':>{width}}" for x in values)


def row(summary: IterationSummary) -> str:
    """One pass in 74 columns for three joints, so the table fits an 80-column terminal: max |e_j|,
    the peak command and the saturated samples per joint (the rms errors are in --json, the store
    and its exports). An abort's reason and a guard's action follow on a line of their own."""
    e = _cells(summary.max_abs_error, "9.2e", 9)
    tau = _cells(summary.peak_torque, "6.1f", 6)
    sat = " ".join(f"{x:4d}" for x in summary.saturated_samples)
    line = f"{summary.iteration:3d}  {e}   {tau}   {sat}"
    if summary.status != PassStatus.COMPLETED:
        line += f"\n     ABORTED: {summary.reason}"
    return line + (f"\n     {summary.guard}" if summary.guard else "")


def header(n_joints: int) -> str:
    """The table's header for n joints, aligned with ``row``."""

    def columns(label: str, width: int) -> str:
        return " ".join(f"{label.format(j + 1):>{width}}" for j in range(n_joints))

    sat = " ".join([f"{'sat':>4}", *[f"{'':>4}"] * (n_joints - 1)])
    return f"{'it':>3}  {columns('max|e{}|', 9)}   {columns('|tau{}|', 6)}   {sat}".rstrip()


def json_line(run_id: int, summary: IterationSummary) -> str:
    """One pass as a JSON object, with the run it belongs to first."""
    return json.dumps({"run_id": run_id, **summary.to_json()})


@dataclass
class RunOutcome:
    run_id: int = 0
    summaries: list[IterationSummary] = field(default_factory=list)
    status: RunStatus = RunStatus.COMPLETED
    command_mode: str | None = None  # the backend's, once the run is over (the units of H)
    emulated: bool = False  # an emulator was told each pass's index (so its disturbance acted as configured)


class TablePrinter(RunObserver):
    """`railc-hil run`: a header and a row per pass on ``human`` (unless quiet), a JSON line per
    pass on stdout with --json, and the progress bar."""

    def __init__(self, config: Config, as_json: bool, human: TextIO, progress: Progress, quiet: bool = False) -> None:
        self.config, self.as_json, self.human, self.progress, self.quiet = config, as_json, human, progress, quiet
        self.outcome = RunOutcome()

    def started(self, run_id: int, law: LearningLaw, reference: Reference, resumed: bool) -> None:
        self.outcome.run_id = run_id
        self.progress.start(self.config.run.iterations, law.iteration, reference.n_samples)
        start = f", continuing at iteration {law.iteration}" if resumed else ""
        self._say(f"run {run_id}: law {self.config.learning.law}, backend {self.config.backend.name}, "
                  f"Ts {reference.sample_time * 1e3:g} ms, {reference.n_samples} samples/pass{start}\n"
                  + header(reference.n_axes))

    def sample_hook(self, sample_time: float):
        return self.progress.sample_hook(sample_time)

    def on_pass(self, summary: IterationSummary, signals: PassSignals | None) -> None:
        self.outcome.summaries.append(summary)
        self.progress.pass_done(summary.iteration)
        if self.as_json:
            with self.progress.hidden():
                print(json_line(self.outcome.run_id, summary), flush=True)
        self._say(row(summary))

    def finished(self, session: Session) -> None:
        self.progress.finish()
        self.outcome.command_mode = session.axes.command_mode.value
        self.outcome.emulated = session.control is not None

    def _say(self, text: str) -> None:
        if not self.quiet:
            with self.progress.hidden():
                print(text, file=self.human, flush=True)
