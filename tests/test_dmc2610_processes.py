"""The emulated DMC2610 as on the robot: the card, its drives and the arm in a process of their
own (`railc-hil sim-plant dmc2610`), `railc-hil run` driving it through the unchanged driver,
the two sharing nothing but the card's registers (a mapped file, docs/dmc2610.md).

Lockstep is deterministic, so two processes must reproduce the in-process run exactly. Free
running, the card follows the wall clock; the loss-of-master test kills the controller mid-pass
and watches the card from outside (sim_backend.dmc2610.control).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from railc_hil.app.config import load_config
from sim_backend.dmc2610.control import ENV_PATH, CardControl, scratch_card_path
from sim_backend.dmc2610.host import CardModel, build_library
from sim_backend.dmc2610.process import PlantProcess, config_variant, run_controller
from tests.conftest import CONFIGS, ROOT
from tests.dmc2610_lockstep import run

RELAY_TIME = CardModel().relay_time
PERIOD = CardModel().period
# Free running, both processes must keep up with the wall clock; on a shared machine that takes
# SCHED_FIFO, as the daemon on the robot has it (clock.priority), where the test may set it.
PRIORITY = 10 if os.geteuid() == 0 and shutil.which("chrt") else 0


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    return build_library(tmp_path_factory.mktemp("dmc2610"))


def experiment(folder: Path, library: Path, source: str = "dmc2610.toml", **changes: object) -> Path:
    """A shipped config with its files in ``folder`` and ``changes`` ({"section.key": value})."""
    base = {"backend.options.library": str(library), "store.path": str(folder / "store.sqlite"),
            "output.plots_dir": str(folder / "plots")}
    return config_variant(CONFIGS / source, folder, {**base, **{k.replace("__", "."): v for k, v in changes.items()}})


def summaries(done: subprocess.CompletedProcess) -> list[dict]:
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


def test_two_processes_in_lockstep_reproduce_the_in_process_run(tmp_path, library) -> None:
    """The driver gives the card nothing but its d2610_* calls; the pass index reaches the card
    through its side channel, which `railc-hil run` finds from the options (the disturbance acts
    from pass 1 here)."""
    config = experiment(tmp_path, library, timing__duration=0.4, run__iterations=3,
                        plant__disturbance__start_iteration=1)
    with PlantProcess(config, scratch_card_path(), cwd=ROOT) as plant:
        done = run_controller(config, plant.card, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    two = summaries(done)
    one, card, _ = run(load_config(config), library)
    card.close()
    assert [s["status"] for s in two] == ["completed"] * 3
    assert [s["max_abs_error"] for s in two] == [s.max_abs_error for s in one]
    assert [s["rms_error"] for s in two] == [s.rms_error for s in one]
    assert "card API misuse 0" in plant.summary, plant.summary


def test_no_card_is_a_clear_error_at_once(tmp_path, library) -> None:
    """No emulator serves the path: exit 4 (unreachable, not bad input) naming the problem, in the
    time it takes to start."""
    config = experiment(tmp_path, library)
    started = time.monotonic()
    done = run_controller(config, tmp_path / "nobody-serves-this", cwd=ROOT, timeout=60)
    elapsed = time.monotonic() - started
    assert done.returncode == 4, done.stderr
    assert "error: backend unavailable: dmc2610: d2610_board_init found no card" in done.stderr
    assert f"no card: {tmp_path / 'nobody-serves-this'}: No such file" in done.stderr  # the library says why
    assert elapsed < 30, elapsed


def test_a_card_left_by_a_killed_emulator_is_no_card(tmp_path, library) -> None:
    """The emulator died (SIGKILL: its file stays): the card is gone, not hanging."""
    config, card = experiment(tmp_path, library), scratch_card_path()
    plant = PlantProcess(config, card, cwd=ROOT).__enter__()
    plant.proc.kill()
    plant.stop()
    assert card.exists()
    done = run_controller(config, card, cwd=ROOT, timeout=60)
    card.unlink()
    assert done.returncode == 4, done.stderr
    assert "nothing serves" in done.stderr and "found no card" in done.stderr


def test_sigkill_of_the_controller_drops_servo_on_within_the_relay_time(tmp_path, library) -> None:
    """Loss of master, free running: `railc-hil run` is SIGKILLed mid-pass. The card pulses on at
    its last rates (it has no reaction of its own); the watchdog relay, fed by the driver's
    output toggle, drops servo-on of every drive within its time of the last toggle, and the arm
    comes to rest in the emulator (q1 coasting, q2 and d3 on their brakes)."""
    config = experiment(tmp_path, library, "dmc2610-10ms.toml", run__iterations=2, clock__kind="realtime",
                        clock__max_consecutive_overruns=1000)
    card = scratch_card_path()
    with PlantProcess(config, card, cwd=ROOT) as plant, CardControl(library, card) as ctl:
        controller = subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(config)],
                                      cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                      env={**os.environ, ENV_PATH: str(card)})
        try:
            deadline = time.monotonic() + 60
            while abs(ctl.joint(0)[1]) < 1.0:  # the reset moves at 0.5 rad/s at most: this is the pass
                assert controller.poll() is None and time.monotonic() < deadline, controller.stderr.read()
                time.sleep(0.01)
            assert ctl.relay().closed and all(ctl.drive_on(a) for a in range(3))
            earlier = ctl.relay().trips  # drop-outs at rest before the pass (a pause outlasting the relay) are allowed
            controller.send_signal(signal.SIGKILL)
            controller.wait(10)
            killed = ctl.time()
            deadline = time.monotonic() + 5 * RELAY_TIME + 1.0
            while ctl.relay().closed and time.monotonic() < deadline:
                time.sleep(0.005)
            relay = ctl.relay()
            assert not relay.closed and relay.trips == earlier + 1
            assert relay.last_edge <= killed < relay.opened_at <= killed + RELAY_TIME + 2 * PERIOD
            assert RELAY_TIME <= relay.opened_at - relay.last_edge <= RELAY_TIME + PERIOD + 1e-9
            assert any(ctl.pulse_rate(a) != 0 for a in range(3))  # the card itself pulses on
            assert not any(ctl.drive_on(a) for a in range(3))
            print(f"killed at card time {killed:.4f} s, last feed edge {relay.last_edge:.4f} s, relay open at "
                  f"{relay.opened_at:.4f} s ({(relay.opened_at - relay.last_edge) * 1e3:.1f} ms after the last edge)")
            time.sleep(1.0)
            settled = [ctl.joint(j)[0] for j in range(3)]
            time.sleep(0.5)
            later = [ctl.joint(j)[0] for j in range(3)]
        finally:
            if controller.poll() is None:
                controller.kill()
            controller.wait(5)
    options = load_config(config).backend.options
    one_count = [options["travel_per_rev"][j] / (options["counts_per_rev"][j] * 4 * options["gear_ratio"][j])
                 for j in range(3)]
    assert all(abs(a - b) < c for a, b, c in zip(later, settled, one_count)), (settled, later)  # at rest
    assert "card API misuse 0" in plant.summary, plant.summary


@pytest.mark.slow
def test_sixty_seconds_free_running(tmp_path, library) -> None:
    """`railc-hil run` with the real-time clock against the free-running card for 60 s of passes
    (10 ms configuration): every pass completes, no tick finds the card's clock standing (no stale
    sample), the relay never drops in motion. Lateness and the emulator's lag are printed. Both
    processes run under SCHED_FIFO where the test may set it (PRIORITY).

    Slow (70 s), and it needs a machine that keeps real-time deadlines: on a shared virtual
    machine a bare SCHED_FIFO sleeper was measured 55 ms late (docs/dmc2610.md), and a stall of
    the emulator over three ticks aborts the run as stale feedback. Run it with -m slow."""
    config = experiment(tmp_path, library, "dmc2610-10ms.toml", run__iterations=10, clock__kind="realtime",
                        clock__max_consecutive_overruns=1000, clock__priority=PRIORITY)
    with PlantProcess(config, scratch_card_path(), cwd=ROOT, priority=PRIORITY) as plant:
        done = run_controller(config, plant.card, cwd=ROOT, timeout=600)
    passes = summaries(done)
    for s in passes:
        t = s["timing"] or {}
        print(f"pass {s['iteration']:2d} {s['status']}: lateness median {t.get('lateness_median', 0) * 1e6:.0f} us, "
              f"p99 {t.get('lateness_p99', 0) * 1e6:.0f} us, max {t.get('lateness_max', 0) * 1e6:.0f} us, overruns "
              f"{t.get('overruns')} {s.get('reason') or ''}")
    print(plant.summary)
    assert done.returncode == 0, done.stderr
    assert [s["status"] for s in passes] == ["completed"] * 10
    assert sum(s["timing"]["ticks"] for s in passes) * load_config(config).timing.sample_time >= 60.0
    assert "found the card's clock standing" not in done.stderr
    assert "watchdog relay is open while the drives are enabled" not in done.stderr
    assert "card API misuse 0" in plant.summary, plant.summary
