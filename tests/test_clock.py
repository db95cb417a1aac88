"""Clocks (railc_hil/runtime/loop.py) and the real-time process set-up (railc_hil/runtime/realtime.py).

The machine is shared and noisy: assertions are about structure (counts, keys, ordering, never
early) and gross bounds (tens of milliseconds), never about microseconds.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import time

import numpy as np
import pytest

from railc_hil.app.assemble import make_clock, make_plant_spec, make_reference
from railc_hil.app.config import parse_config
from railc_hil.runtime import realtime
from railc_hil.runtime.loop import OverrunAbort, RealTimeClock, SteppedClock
from railc_hil.runtime.safety import PassAborted
from sim_backend.plant import Plant, PlantEmulator
from tests.test_session import experiment, experiment_text, make_rig

TIMING_KEYS = {"ticks", "lateness_median", "lateness_p99", "lateness_p999", "lateness_max", "overruns"}


def ticks(clock: RealTimeClock, n: int, work=lambda k: None) -> tuple[float, np.ndarray]:
    """Run n ticks; returns (a time at or before the clock's start, the wake-up time of each tick)."""
    before = time.monotonic()
    clock.start()
    woke = np.empty(n)
    for k in range(n):
        clock.wait()
        woke[k] = time.monotonic()
        work(k)
    return before, woke


def test_stepped_clock_never_sleeps(monkeypatch, tmp_path) -> None:
    def no_sleep(seconds: float) -> None:
        raise AssertionError(f"time.sleep({seconds}) called in stepped mode")

    monkeypatch.setattr(time, "sleep", no_sleep)
    clock = SteppedClock(0.001)
    clock.start()
    for _ in range(1000):
        clock.wait()
    assert clock.stats().ticks == 1000 and clock.stats().overruns == 0
    with make_rig(experiment(0.3), tmp_path) as rig:  # a whole stepped session, reset included
        summaries = rig.run(2)
    assert [s.timing for s in summaries] == [dict.fromkeys(TIMING_KEYS, 0.0) | {"ticks": 300, "overruns": 0}] * 2


def test_real_time_clock_keeps_absolute_deadlines() -> None:
    """Every tick wakes at or after t0 + k P (spin to the deadline, never early), and a slow
    tick is caught up rather than shifting the schedule (no drift)."""
    period, n = 0.005, 80
    clock = RealTimeClock(period, spin=200e-6, max_consecutive_overruns=1000)
    before, woke = ticks(clock, n, work=lambda k: time.sleep(6 * period) if k == 20 else None)
    offset = woke - (before + period * np.arange(n))
    assert np.all(offset >= 0)
    # a relative schedule would now run 6 periods late; absolute deadlines have caught up
    assert np.median(offset[-10:]) < 3 * period, offset[-10:]
    assert (n - 1) * period <= woke[-1] - before < n * period + 0.5
    stats = clock.stats()
    assert stats.ticks == n and stats.overruns >= 5  # ticks 21..26 started late
    assert 0 <= stats.lateness_median <= stats.lateness_p99 <= stats.lateness_p999 <= stats.lateness_max
    assert stats.lateness_max >= 4 * period  # tick 21 woke about 5 periods late


def test_overrun_counted_when_work_exceeds_the_period() -> None:
    period = 0.004
    clock = RealTimeClock(period, max_consecutive_overruns=1000)
    slow = {10, 25, 40}  # each 1.5 periods long, then time to catch up
    ticks(clock, 55, work=lambda k: time.sleep(1.5 * period) if k in slow else None)
    assert clock.stats().overruns >= len(slow)


def test_first_tick_is_not_an_overrun() -> None:
    clock = RealTimeClock(0.01)
    clock.start()
    clock.wait()
    assert clock.overruns == 0


def test_consecutive_overruns_abort() -> None:
    period, limit = 0.002, 3
    clock = RealTimeClock(period, max_consecutive_overruns=limit)
    clock.start()
    waits = 0
    with pytest.raises(OverrunAbort) as abort:
        for _ in range(20):
            waits += 1
            clock.wait()
            time.sleep(2 * period)  # every tick takes two periods
    assert isinstance(abort.value, PassAborted)
    assert f"consecutive overruns (limit {limit})" in str(abort.value)
    assert limit + 1 <= waits <= limit + 2  # the (limit+1)-th late tick in a row aborts


def test_isolated_overruns_do_not_abort() -> None:
    period = 0.01  # a false abort would take a 30 ms stall right after a slow tick
    clock = RealTimeClock(period, max_consecutive_overruns=3)
    ticks(clock, 60, work=lambda k: time.sleep(1.3 * period) if k % 15 == 7 else None)
    assert clock.stats().overruns >= 4


def test_real_time_clock_refuses_bad_periods() -> None:
    with pytest.raises(ValueError, match="sample_time must be > 0"):
        RealTimeClock(0.0)
    with pytest.raises(ValueError, match="spin >= 0"):
        RealTimeClock(0.001, spin=-1e-6)


# 2 ms ticks and 25 consecutive overruns: a loaded machine stalls a few ms, not 50
REALTIME = "[clock]\nkind = \"realtime\"\nmax_consecutive_overruns = 25\n"


class SlowFromPassOne(PlantEmulator):
    """The emulator with a plant step that takes 3 sample times from sample 50 of pass 1 on."""

    pass_index = -1

    def start_pass(self, iteration: int) -> None:
        self.pass_index = iteration
        super().start_pass(iteration)

    def _cycle(self) -> None:
        super()._cycle()
        if self.pass_index == 1 and self._samples > 50:
            time.sleep(3 * self.sample_time)


def test_overruns_abort_the_pass_and_timing_is_stored(tmp_path) -> None:
    config = parse_config(experiment_text(0.3, REALTIME).replace("sample_time = 0.001 ", "sample_time = 0.002 "))
    assert config.timing.sample_time == 0.002
    with make_rig(config, tmp_path) as rig:
        plant = Plant.from_spec(make_plant_spec(config))
        rig.session.axes = SlowFromPassOne(plant, config.timing.sample_time, make_plant_spec(config).substeps)
        summaries = rig.run(3)
        assert [s.status for s in summaries] == ["completed", "aborted"]
        assert "26 consecutive overruns (limit 25)" in summaries[1].reason
        assert not rig.emulator.enabled and rig.seen[-1].enabled is False
        n = make_reference(config).n_samples
        done = summaries[0].timing
        assert set(done) == TIMING_KEYS and done["ticks"] == n
        assert 0 <= done["lateness_median"] <= done["lateness_p99"] <= done["lateness_p999"] <= done["lateness_max"]
        assert summaries[1].timing["overruns"] >= 26
        stored = rig.store.db.execute("SELECT timing_json FROM iterations WHERE run_id = ? ORDER BY iteration",
                                      (rig.run_id,)).fetchall()
        assert [json.loads(r[0]) for r in stored] == [s.timing for s in summaries]


def test_failed_real_time_requests_are_warnings(caplog) -> None:
    """Each request that cannot be granted is a logged warning and a False, never an error."""
    with caplog.at_level(logging.WARNING, logger="railc_hil.runtime.realtime"):
        assert realtime.set_fifo_priority(100) is False  # above SCHED_FIFO's maximum of 99
        assert realtime.pin_to_cpu(4096) is False
        clock = make_clock(experiment(0.3, '[clock]\nkind = "realtime"\ncpu = 4095\n'))
    assert isinstance(clock, RealTimeClock)
    messages = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("SCHED_FIFO priority 100" in m for m in messages)
    assert any("could not pin to CPU 4096" in m for m in messages)
    assert any("could not pin to CPU 4095" in m for m in messages)


def test_prepare_process_lowers_the_timer_slack() -> None:
    """In a child process, so the test process keeps its scheduling."""
    code = (
        "import ctypes, json; from railc_hil.runtime.realtime import prepare_process\n"
        "got = prepare_process(priority=0, cpu=0, lock=False)\n"
        "slack = ctypes.CDLL(None).prctl(30, 0, 0, 0, 0)\n"  # PR_GET_TIMERSLACK
        "import os; print(json.dumps({'got': got, 'slack': slack, 'cpus': sorted(os.sched_getaffinity(0))}))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out == {"got": {"timer_slack": True, "affinity": True}, "slack": 1, "cpus": [0]}
