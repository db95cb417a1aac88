"""`railc-hil monitor --fleet`: one line per arm, so a control room sees tens of robots on one
screen (the per-arm view takes about 23 lines each). Arms with error alerts come first, then
those with warnings only, then arms whose telemetry is gone, then the rest by name; lines are
cut to the terminal's width.

    ARM       STATE            RUN  PASS  TREND       max|e_j| OF THE NEWEST PASS                  ALERTS
    r2/arm    aborted            1     1  ▁           q1 4.76e-02  q2 4.12e-03  d3 3.85e-02       1  run 1 pass 1 …
    r3/arm    GONE(running)      1     5  █▆▄▃▂       q1 2.10e-02  q2 2.02e-03  d3 9.61e-03
    r4/scara  stopped            2     3  █▄▁         shoulder 6.50e-02  elbow 5.78e-03  quill 3.48e-02  wrist …

STATE is the last status, or GONE once the arm's ``alive`` token is withdrawn (its last state
in brackets); TREND is max_j max|e_j| of the last completed passes on a log scale; then each
joint's max|e_j| of the newest pass, named as the run's descriptor names it (arms of different
joint counts share the screen). Every string in it was made printable when its event was applied.
"""

from __future__ import annotations

import time
from typing import TextIO

from railc_hil.telemetry.monitor import ArmView, MonitorState, dropped_text, skew_text, sparkline, terminal_size

TREND_PASSES = 10
NAME_WIDTH = 24
STATE_WIDTH = 15  # GONE(resetting)
ERRORS = "max|e_j| OF THE NEWEST PASS"


def _state(view: ArmView) -> str:
    state = (view.status or {}).get("state", "?")
    return f"GONE({state})" if view.alive is False else state


def _errors(view: ArmView) -> str:
    newest = view.summaries[max(view.summaries)] if view.summaries else {}
    values = newest.get("max_abs_error") or []
    names = view.joint_names(len(values))
    return "  ".join(f"{name} {x:.2e}" if isinstance(x, int | float) else f"{name} -" for name, x in zip(names, values))


def _trend(view: ArmView) -> str:
    done = [view.summaries[i] for i in sorted(view.summaries) if view.summaries[i].get("status") == "completed"]
    peaks = [max((x for x in s.get("max_abs_error") or [] if isinstance(x, int | float)), default=0.0)
             for s in done[-TREND_PASSES:]]
    return sparkline(peaks)


def _alerts(view: ArmView) -> str:
    skew = f"WARNING {skew_text(view.clock_skew)}" if view.clock_skew is not None else ""
    alerts = f"{view.alert_count}  {view.last_alert}" if view.alert_count else ""
    return f"{skew}  {alerts}" if skew and alerts else skew or alerts


def order(view: ArmView) -> tuple:
    """Error alerts first, then warnings (a clock skew among them), then arms whose telemetry is
    gone, then by name."""
    return (not view.errors, not (view.alert_count or view.clock_skew is not None), view.alive is not False,
            view.robot, view.arm)


def fleet_lines(state: MonitorState) -> list[str]:
    """The header and one line per arm."""
    views = sorted(state.views.values(), key=order)
    width = min(NAME_WIDTH, max([len("ARM")] + [len(v.name) for v in views]))
    errors = {v.name: _errors(v) for v in views}
    errors_width = max([len(ERRORS)] + [len(e) for e in errors.values()])
    lines = [f"{'ARM':<{width}}  {'STATE':<{STATE_WIDTH}} {'RUN':>4} {'PASS':>5}  {'TREND':<{TREND_PASSES}}  "
             f"{ERRORS:<{errors_width}}  ALERTS"]
    for v in views:
        run = "-" if v.run_id is None else v.run_id
        head = f"{v.name[:width]:<{width}}  {_state(v)[:STATE_WIDTH]:<{STATE_WIDTH}} {run:>4}"
        tail = (f"{(v.status or {}).get('iteration', '-'):>5}  {_trend(v):<{TREND_PASSES}}  "
                f"{errors[v.name]:<{errors_width}}  {_alerts(v)}")
        lines.append(f"{head} {tail}".rstrip())
    return lines


def render_fleet(state: MonitorState, out: TextIO | None = None) -> str:
    """The whole screen: a title with the counts, then fleet_lines cut to the terminal's width
    and height (the arms beyond counted on the last line); uncut when ``out`` is no terminal."""
    size = terminal_size(out)
    columns, rows = (size.columns, size.lines) if size is not None else (10_000, None)
    views = state.views.values()
    alerts = sum(1 for v in views if v.alert_count)
    gone = sum(1 for v in views if v.alive is False)
    title = (f"railc-hil fleet   {time.strftime('%Y-%m-%d %H:%M:%S')}   {len(state.views)} arms, {alerts} with "
             f"alerts, {gone} gone, {dropped_text(state)}   (Ctrl-C quits)")
    body = fleet_lines(state) if state.views else ["no telemetry seen yet"]
    if rows is not None and len(body) > rows - 1:
        body = body[:max(1, rows - 2)] + [f"+{len(body) - max(1, rows - 2)} more arms"]
    return "\n".join(line[:columns] for line in [title, *body]) + "\n"
