"""The robot's alerts without a network: the divergence judge (unit tests on measured and made-up
sequences, and hypothesis: noise on a converging sequence never alerts, sustained growth always
does) and the watch that turns a session's reports into alerts (a stop is never one)."""

from __future__ import annotations

import logging
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from railc_hil.data.metrics import IterationSummary
from railc_hil.data.states import LoopState
from railc_hil.telemetry.alerts import Alert, AlertKind, AlertWatch, Joint, Severity, log_alert
from railc_hil.telemetry.divergence import GROWTH, WINDOW, Divergence, DivergenceJudge, theil_sen_slope, tolerated_noise

# q2's max|e| (rad) of configs/sim.toml with --law railc, passes 20-35 (measured: `railc-hil run
# --config configs/sim.toml --law railc --iterations 42 --json`): a floor, then learning drifts
SIM_RAILC_Q2 = [1.81e-4, 1.72e-4, 1.65e-4, 1.58e-4, 1.51e-4, 1.45e-4, 1.39e-4, 1.60e-4, 9.54e-4, 2.37e-3, 3.98e-3,
                5.02e-3, 5.93e-3, 7.18e-3, 9.42e-3, 1.21e-2]
# q2 of configs/paper-10ms.toml with --law railc, passes 0-12: pass 5 switches the 5 sin 5t disturbance on
PAPER_DISTURBED_Q2 = [1.05e-3, 7.86e-4, 5.90e-4, 5.02e-4, 4.97e-4, 0.22, 0.174, 0.137, 0.108, 0.0854, 0.0675,
                      0.0535, 0.0437]


def judged(values: list[float | None], first: int = 0, judge: DivergenceJudge | None = None) -> list[Divergence]:
    """Every divergence the judge reports over one joint's passes ``first``, ``first`` + 1, ..."""
    judge = judge or DivergenceJudge(1)
    return [d for i, v in enumerate(values, first) for d in judge.observe(i, [v])]


def test_the_trend_is_a_median_of_pairwise_slopes() -> None:
    assert theil_sen_slope([0.0, 1.0, 2.0, 3.0, 100.0]) == 1.0  # one wild point moves it not at all
    assert theil_sen_slope([5.0, 3.0]) == -2.0
    with pytest.raises(ValueError):
        theil_sen_slope([1.0])


def test_the_noise_it_tolerates_follows_from_the_window_and_the_growth() -> None:
    # 8 passes: the median pair is 3 apart, a slope of at most 2 delta / 3, 7 steps: 4.67 delta < log 4
    assert tolerated_noise(8, 4.0) == pytest.approx(math.exp(3 * math.log(4.0) / 14))
    assert 1.34 < tolerated_noise() < 1.35


def test_the_measured_sim_drift_is_called_divergence_once() -> None:
    (found,) = judged(SIM_RAILC_Q2, first=20)
    assert (found.axis, found.first, found.last) == (0, 23, 30)  # the newest 8 passes at pass 30
    assert found.growth > GROWTH and found.value == 3.98e-3 and found.per_pass == pytest.approx(found.growth ** (1 / 7))


def test_a_disturbance_switching_on_is_not_divergence() -> None:
    assert judged(PAPER_DISTURBED_Q2) == []


def test_one_noisy_pass_is_not_a_trend() -> None:
    floor = [1e-3 * (1.1 if i % 2 else 0.9) for i in range(30)]
    floor[20] = 8e-3  # 8x for one pass, then back to the floor
    assert judged(floor) == []


def test_too_few_passes_and_aborted_passes_are_no_trend() -> None:
    growing = [1e-3 * 2.0 ** i for i in range(WINDOW)]
    assert judged(growing[:-1]) == []  # one pass short of a window
    with_aborts = growing[:4] + [None, math.nan] + growing[4:]  # no max|e| there: left out
    (found,) = judged(with_aborts)
    assert found.last == len(with_aborts) - 1 and found.growth == pytest.approx(2.0 ** (WINDOW - 1))


def test_it_reports_again_only_after_a_window_that_was_not_diverging() -> None:
    judge = DivergenceJudge(1)
    up = [1e-4 * 1.6 ** i for i in range(20)]
    assert len(judged(up, judge=judge)) == 1  # 20 passes of growth: one alert
    down = [up[-1] * 0.5 ** i for i in range(1, 12)]
    assert judged(down, first=20, judge=judge) == []
    assert len(judged([down[-1] * 1.6 ** i for i in range(1, 12)], first=31, judge=judge)) == 1


def test_each_joint_is_judged_on_its_own_and_tiny_errors_count_as_the_floor() -> None:
    judge = DivergenceJudge(3)
    found = [d for i in range(12) for d in judge.observe(i, [0.5 * 0.7 ** i, 1e-4 * 1.5 ** i, 1e-12 * 3.0 ** i])]
    assert [d.axis for d in found] == [1]  # q1 converges, d3 grows far below 1 um


def test_bad_settings_are_refused() -> None:
    for kwargs in ({"window": 2}, {"growth": 1.0}, {"jump": 0.5}, {"floor": 0.0}):
        with pytest.raises(ValueError):
            DivergenceJudge(1, **kwargs)


# -- hypothesis: the bounds the module states ------------------------------------------------------

NOISE = math.log(tolerated_noise()) * 0.999  # strictly inside what the judge tolerates
noise = st.floats(-NOISE, NOISE)


@settings(max_examples=300, deadline=None)
@given(start=st.floats(1e-7, 10.0), rate=st.floats(0.2, 1.0), noises=st.lists(noise, min_size=1, max_size=60))
def test_noise_on_a_converging_sequence_never_alerts(start, rate, noises) -> None:
    values = [start * rate ** i * math.exp(n) for i, n in enumerate(noises)]
    assert judged(values) == []


GROWTH_NOISE = math.log(1.3)


@settings(max_examples=300, deadline=None)
@given(start=st.floats(1e-7, 10.0), fall=st.floats(0.2, 1.0), before=st.lists(noise, max_size=20),
       level=st.floats(1e-5, 1.0), rate=st.floats(1.5, 5.0),
       noises=st.lists(st.floats(-GROWTH_NOISE, GROWTH_NOISE), min_size=WINDOW, max_size=3 * WINDOW))
def test_a_sustained_growth_always_alerts_within_a_window(start, fall, before, level, rate, noises) -> None:
    """After any converging start, growth by 1.5x a pass or more from any level under noise
    within +-30 % is called by its WINDOW-th pass."""
    converging = [start * fall ** i * math.exp(n) for i, n in enumerate(before)]
    growth = [level * rate ** i * math.exp(n) for i, n in enumerate(noises)]
    found = judged(converging + growth)
    assert found and len(converging) <= found[0].last <= len(converging) + WINDOW - 1


# -- the watch: session reports -> alerts -------------------------------------------------------------

JOINTS = [Joint("q1", "rad", "N·m", 100.0), Joint("q2", "rad", "N·m", 100.0), Joint("d3", "m", "N", 100.0)]


def summary(i: int, status: str = "completed", reason: str | None = None, error: float = 1e-3,
            saturated: tuple[int, ...] = (0, 0, 0), overruns: int = 0, guard: str | None = None) -> IterationSummary:
    timing = {"ticks": 1000, "lateness_median": 0.0, "lateness_p99": 0.0, "lateness_p999": 0.0,
              "lateness_max": 2.5e-3 if overruns else 0.0, "overruns": overruns}
    err = [1e-3, error, 1e-3] if status == "completed" else [None] * 3  # ``error`` is q2's
    return IterationSummary(i, "railc", status, err, err, [50.0] * 3, list(saturated), [30.0] * 3, [30.0] * 3,
                            reason=reason, timing=timing, guard=guard)


def watching() -> tuple[AlertWatch, list[Alert]]:
    raised: list[Alert] = []
    return AlertWatch(7, JOINTS, [raised.append], clock=lambda: 1234.5), raised


def test_a_stop_asked_for_is_a_state_never_an_alert() -> None:
    watch, raised = watching()
    for i in range(3):
        watch.on_status(LoopState.RUNNING, i, None)
        watch.on_pass(summary(i), None)
    stop = "stopped by SIGTERM"
    watch.on_status(LoopState.STOPPED, 3, stop)  # the session's abort path for a stop request
    watch.on_pass(summary(3, "aborted", stop), None)
    watch.on_status(LoopState.STOPPED, 3, stop)  # and the run's end
    assert raised == []


def test_a_fault_is_one_alert_though_the_pass_and_the_run_both_report_it() -> None:
    watch, raised = watching()
    watch.on_status(LoopState.ABORTED, 2, "drive fault (q2: DRIVE)")
    watch.on_pass(summary(2, "aborted", "drive fault (q2: DRIVE)"), None)
    watch.on_status(LoopState.ABORTED, 2, "drive fault (q2: DRIVE)")
    assert raised == [Alert(AlertKind.FAULT, 7, 2, "drive fault (q2: DRIVE)", Severity.ERROR, 1234.5)]
    assert raised[0].to_json() == {"kind": "fault", "pass": 2, "run": 7, "severity": "error",
                                               "message": "drive fault (q2: DRIVE)", "time": 1234.5}


def test_saturation_and_overruns_alert_when_they_start_not_every_pass() -> None:
    watch, raised = watching()
    passes = [summary(0, overruns=10), summary(1, saturated=(0, 3, 0), overruns=11),  # 1 % of 1000 ticks is none
              summary(2, saturated=(0, 9, 1), overruns=50), summary(3), summary(4, saturated=(0, 1, 0))]
    for s in passes:
        watch.on_pass(s, None)
    assert [(a.kind, a.iteration, a.message) for a in raised] == [
        ("saturation", 1, "q2: command at its limit 100 N·m for 3 samples of the pass"),
        ("overrun", 1, "11 of 1000 ticks began late (overruns), the latest by 2.5 ms"),
        ("saturation", 2, "d3: command at its limit 100 N for 1 sample of the pass"),
        ("saturation", 4, "q2: command at its limit 100 N·m for 1 sample of the pass"),
    ]
    assert {a.severity for a in raised} == {Severity.WARNING}


def test_a_guard_action_and_a_divergence_alert() -> None:
    watch, raised = watching()
    for i, q2 in enumerate(SIM_RAILC_Q2, 20):
        watch.on_pass(summary(i, error=q2), None)
    watch.on_pass(summary(36, guard="guard: rolled back to the profile pass 33 ran with"), None)
    divergence, guard = raised
    assert (divergence.kind, divergence.iteration, divergence.severity) == ("divergence", 30, "error")
    assert divergence.message.startswith("q2: max|e| grew ") and "over passes 23-30" in divergence.message
    assert divergence.message.endswith("to 0.00398 rad")
    assert (guard.kind, guard.iteration, guard.message) == ("guard", 36, "rolled back to the profile pass 33 ran with")


def test_a_late_watchdog_keepalive() -> None:
    watch, raised = watching()
    watch.on_status(LoopState.RUNNING, 4, None)
    for gap in (0.05, 0.9, 1.2, 1.3, 0.05, 2.5):  # WatchdogSec = 2 s: past 1 s the margin is gone
        watch.keepalive_gap(gap, 2.0)
    assert [(a.kind, a.iteration, a.severity) for a in raised] == [("watchdog", 4, "warning"), ("watchdog", 4, "error")]
    assert raised[0].message.startswith("1.2 s without a watchdog keep-alive (systemd ends the service after 2 s)")


def test_alerts_are_logged_at_warning_or_error(caplog) -> None:
    caplog.set_level(logging.INFO)
    log_alert(Alert(AlertKind.SATURATION, 3, 9, "q2: at its limit", Severity.WARNING, 0.0))
    log_alert(Alert(AlertKind.FAULT, 3, 9, "drive fault", Severity.ERROR, 0.0))
    assert [(r.name, r.levelno, r.getMessage()) for r in caplog.records] == [
        ("railc_hil.alerts", logging.WARNING, "saturation alert, run 3 pass 9: q2: at its limit"),
        ("railc_hil.alerts", logging.ERROR, "fault alert, run 3 pass 9: drive fault")]
