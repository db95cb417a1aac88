"""The iteration lifecycle (railc_hil/runtime/session.py): learn only from completed passes, commit each
pass before the next starts, stop requests through the abort path, and one code path for the
CLI and in-process runs.

The helpers at the top (a shortened experiment, a session "rig" that records what the emulator
looked like whenever a pass was reported) are shared by the other loop-service test files.
"""

from __future__ import annotations

import gc
import json
import signal
import sqlite3
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from railc_hil.app.assemble import emulator_info, make_law, make_reference, make_session, with_overrides
from railc_hil.app.config import Config, parse_config
from railc_hil.control.laws import LawState
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.signals import PassSignals
from railc_hil.data.store import SIGNAL_NAMES, Store
from railc_hil.hal.axes import AxisState, BackendUnavailable, Phase
from railc_hil.runtime.session import Session
from sim_backend.plant import PlantEmulator, create
from tests.conftest import CONFIGS, var_beside
from tests.descriptors import descriptor
from tests.test_cli import railc

FULL_DURATION = "duration = 6.283185307179586"


def experiment_text(duration: float = 0.5, extra: str = "") -> str:
    """configs/sim.toml with passes of ``duration`` s, plus ``extra`` TOML (tables sim.toml lacks,
    e.g. [safety], [reset], [clock], [service], [[emulator.faults]])."""
    text = var_beside((CONFIGS / "sim.toml").read_text())
    assert FULL_DURATION in text, "configs/sim.toml changed its duration line"
    return text.replace(FULL_DURATION, f"duration = {duration!r}") + "\n" + extra


def experiment(duration: float = 0.5, extra: str = "") -> Config:
    return parse_config(experiment_text(duration, extra))


def fault(kind: str, iteration: int, sample: int, axis: int = 0, value: float = 0.0) -> str:
    """One [[emulator.faults]] entry (sim_backend.plant.Fault)."""
    return (f'[[emulator.faults]]\nkind = "{kind}"\niteration = {iteration}\nsample = {sample}\n'
            f"axis = {axis}\nvalue = {value!r}\n")


def copy_state(state: LawState) -> LawState:
    return LawState(state.iteration, tuple(state.kp), tuple(state.kd), state.feedforward.copy())


@dataclass
class Seen:
    """A pass as reported through on_pass, and the axes and law at that moment."""

    summary: IterationSummary
    law: LawState
    phase: Phase
    enabled: bool
    torque: tuple[float, ...]
    rows: int | None  # samples recorded in the pass (None: no signals, e.g. a failed reset)


@dataclass
class Rig:
    """A session built by make_session (the CLI's path) on a store in a temporary folder."""

    session: Session
    store: Store
    run_id: int
    seen: list[Seen] = field(default_factory=list)

    @property
    def emulator(self):  # the sim backend's PlantEmulator
        return self.session.axes

    @property
    def law(self):
        return self.session.law

    def run(self, iterations: int | None) -> list[IterationSummary]:
        return self.session.run(iterations)

    def on_pass(self, summary: IterationSummary, signals: PassSignals | None) -> None:
        axes = self.session.axes
        self.seen.append(Seen(summary, copy_state(self.session.law.state), axes.phase, axes.enabled,
                              tuple(axes.torque), None if signals is None else signals.e.shape[0]))

    def completed(self) -> list[Seen]:
        return [s for s in self.seen if s.summary.status == "completed"]

    def close(self) -> None:
        self.store.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FailingReads(PlantEmulator):
    """The sim backend's emulator with a hook that can make a read raise: ``fail()`` returns the
    exception to raise, or None. A subclass, because the compiled tick path's classes take no
    patches of their instances' methods (railc_hil/compiled.py)."""

    fail: Callable[[], BaseException | None] | None = None

    def _read(self) -> AxisState:
        exc = self.fail() if self.fail is not None else None
        if exc is not None:
            raise exc
        return super()._read()


def failing_reads(config: Config) -> FailingReads:
    """The emulator make_session would make from ``config``, as a FailingReads."""
    made = create(emulator_info(config))
    return FailingReads(made.plant, made.sample_time, made.substeps, made.faults, made.scenario)


def make_rig(config: Config, folder: Path) -> Rig:
    reference = make_reference(config)
    law = make_law(config, reference.n_samples)
    store = Store(folder / "store.sqlite")
    run_id = store.create_run(descriptor(law.name, config.backend.name, reference.n_axes, reference.sample_time,
                                         reference.n_samples), "[test]\n")
    rig = Rig(None, store, run_id)  # type: ignore[arg-type]
    rig.session = make_session(config, reference, law, store, run_id, rig.on_pass, axes=failing_reads(config))
    return rig


# -- tests -----------------------------------------------------------------------------------------


def test_cli_json_equals_in_process_run_bit_for_bit(tmp_path) -> None:
    """`railc-hil run` is loop + stepped clock + in-process emulator, the same code path as
    make_session: seven passes (the disturbance starts at pass 5) agree to the last bit."""
    text = experiment_text(duration=1.0)
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    done = railc("run", "--config", str(cfg), "--iterations", "7", "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    from_cli = [json.loads(line) for line in done.stdout.splitlines()]

    config = with_overrides(parse_config(text), iterations=7)
    reference = make_reference(config)
    in_process = make_session(config, reference, make_law(config, reference.n_samples)).run(7)
    assert len(from_cli) == 7 and {r.pop("run_id") for r in from_cli} == {1}
    assert from_cli == [s.to_json() for s in in_process]
    assert from_cli[4]["max_abs_error"] != from_cli[0]["max_abs_error"]  # the rows differ: it learns


def test_each_pass_is_committed_before_the_next_starts(tmp_path) -> None:
    """When pass i+1 is about to start, another connection already sees pass i's summary,
    profile and signals: one transaction per pass, committed before the next one."""
    with make_rig(experiment(0.3), tmp_path) as rig:
        watcher = sqlite3.connect(f"file:{tmp_path / 'store.sqlite'}?mode=ro", uri=True)
        visible: dict[int, tuple] = {}
        prepare = rig.emulator.start_pass

        def look_then_prepare(iteration: int) -> None:
            rows = lambda table: watcher.execute(  # noqa: E731
                f"SELECT iteration FROM {table} WHERE run_id = ? ORDER BY iteration", (rig.run_id,)).fetchall()
            signal_names = watcher.execute("SELECT DISTINCT name FROM signals WHERE run_id = ?", (rig.run_id,))
            visible[iteration] = (rows("iterations"), rows("profiles"), {r[0] for r in signal_names})
            prepare(iteration)

        rig.emulator.start_pass = look_then_prepare
        rig.run(3)
        watcher.close()
    assert visible[0] == ([], [], set())
    assert visible[1] == ([(0,)], [(0,)], set(SIGNAL_NAMES))
    assert visible[2] == ([(0,), (1,)], [(0,), (1,)], set(SIGNAL_NAMES))


def test_signals_and_profiles_stored_per_pass(tmp_path) -> None:
    """Full-rate q, qdot, q_d, e, tau, H per pass; H of pass i+1 is the profile learned from
    pass i, bit-exact; e = q_d - q."""
    config = experiment(0.3)
    with make_rig(config, tmp_path) as rig:
        rig.run(3)
        n = make_reference(config).n_samples
        for i in range(3):
            signals = rig.store.signals(rig.run_id, i)
            assert list(signals) == list(SIGNAL_NAMES)
            assert all(a.shape == (n, 3) for a in signals.values())
            assert np.array_equal(signals["e"], signals["q_d"] - signals["q"])
            assert np.array_equal(rig.store.profile(rig.run_id, i).feedforward, rig.completed()[i].law.feedforward)
        assert np.any(rig.store.signals(rig.run_id, 1)["H"] != 0)  # pass 1 really ran a learned profile
        for i in (1, 2):
            assert rig.store.signals(rig.run_id, i)["H"].tobytes() == rig.store.profile(rig.run_id, i - 1) \
                .feedforward.tobytes()


def test_signal_retention_keeps_the_newest_passes_only(tmp_path) -> None:
    config = experiment(0.3)  # sim.toml has a [store] table already: override it in the model
    config = Config.model_validate({**config.model_dump(), "store": {"path": "unused", "signal_retention": 2}})
    with make_rig(config, tmp_path) as rig:
        rig.run(4)
        assert rig.store.signal_iterations(rig.run_id) == [2, 3]
        assert [s.iteration for s in rig.store.summaries(rig.run_id)] == [0, 1, 2, 3]
        assert [p.iteration for p in rig.store.profiles(rig.run_id)] == [0, 1, 2, 3]


def test_stop_request_mid_pass_aborts_it_and_learns_nothing(tmp_path) -> None:
    """A stop request (what the SIGTERM handler makes) ends the pass in flight at the next tick
    through the abort path; the run is 'interrupted', not 'aborted'."""
    with make_rig(experiment(0.3), tmp_path) as rig:
        session = rig.session

        class StopInPassOne:
            every = 1

            def __call__(self, k, t, q, qdot, e, u) -> None:
                if session.law.iteration == 1 and k == 120:
                    session.supervisor.request_stop("stopped by test")

        session.on_sample = StopInPassOne()
        summaries = rig.run(None)  # until stopped
        assert [s.status for s in summaries] == ["completed", "aborted"]
        assert summaries[1].reason == "stopped by test"
        assert session.outcome() == ("interrupted", "stopped by test")
        aborted = rig.seen[-1]
        assert (aborted.phase, aborted.enabled, aborted.torque) == (Phase.OPEN, False, (0.0, 0.0, 0.0))
        assert aborted.rows == 121  # samples 0..120 were run, the stop took effect at tick 121
        learned = rig.seen[0].law
        assert rig.law.iteration == 1 and np.array_equal(rig.law.feedforward, learned.feedforward)
        assert [p.iteration for p in rig.store.profiles(rig.run_id)] == [0]
        assert rig.emulator.phase is Phase.CLOSED


def test_stop_request_between_passes_is_an_interrupted_run(tmp_path) -> None:
    with make_rig(experiment(0.3), tmp_path) as rig:
        session = rig.session
        session.on_pass = lambda summary, signals: session.supervisor.request_stop("stopped by SIGTERM")
        summaries = rig.run(None)
        assert [s.status for s in summaries] == ["completed"]
        assert session.outcome() == ("interrupted", "stopped by SIGTERM")


def test_gc_is_frozen_and_disabled_during_a_pass_and_back_after(tmp_path) -> None:
    config = experiment(0.3)
    reference = make_reference(config)
    session = make_session(config, reference, make_law(config, reference.n_samples))
    seen: list[tuple[bool, int]] = []

    class Probe:
        every = 50

        def __call__(self, *sample) -> None:
            seen.append((gc.isenabled(), gc.get_freeze_count()))

    session.on_sample = Probe()
    assert gc.isenabled()
    frozen_before = gc.get_freeze_count()
    session.run(2)
    assert len(seen) == 2 * reference.n_samples // 50
    assert all(not enabled and frozen > 0 for enabled, frozen in seen)
    assert gc.isenabled() and gc.get_freeze_count() == frozen_before


def test_the_signal_handlers_of_before_are_back_after_the_session(tmp_path) -> None:
    """stop_on_signals answers SIGTERM / SIGINT with this session's stop request while it runs;
    after it (and after a backend that cannot be opened), the process's own handlers again."""
    config = experiment(0.3)
    reference = make_reference(config)

    def mine(signum, frame) -> None: ...

    before = {s: signal.signal(s, mine) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        session = make_session(config, reference, make_law(config, reference.n_samples))
        session.stop_on_signals()
        during = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
        assert mine not in during.values()
        signal.raise_signal(signal.SIGTERM)  # the session's handler: a stop request, not the process's
        assert session.supervisor.stop_reason == "stopped by SIGTERM"
        session.run(1)
        assert signal.getsignal(signal.SIGTERM) is mine and signal.getsignal(signal.SIGINT) is mine
        broken = make_session(config, reference, make_law(config, reference.n_samples))

        def refuse() -> None:
            raise OSError("no such port")

        broken.axes.open = refuse
        broken.stop_on_signals()
        with pytest.raises(BackendUnavailable, match="no such port"):
            broken.run(1)
        assert signal.getsignal(signal.SIGTERM) is mine and signal.getsignal(signal.SIGINT) is mine
    finally:
        for signum, handler in before.items():
            signal.signal(signum, handler)


def lose_the_port_in_pass_one(rig: Rig) -> None:
    """From 0.1 s into pass 1 on, reading the emulator raises the OSError of a port that is gone,
    as a driver would that lets its library's exception out instead of a CommunicationLost (a
    bug under the error contract; tests/test_emulator_control.py has the fault's own path)."""
    emulator = rig.emulator

    def fail() -> BaseException | None:
        return OSError(5, "Input/output error") if rig.law.iteration == 1 and emulator.plant.t > 0.1 else None

    emulator.fail = fail


def test_backend_exception_mid_pass_still_disables_and_closes(tmp_path) -> None:
    """A backend that raises (a port gone, not even wrapped) must not leave the drives powered."""
    with make_rig(experiment(0.3), tmp_path) as rig:
        emulator = rig.emulator
        lose_the_port_in_pass_one(rig)
        rig.run(3)  # the abort path takes the exception: nothing escapes
        assert emulator.phase is Phase.CLOSED and not emulator.enabled and emulator.torque == (0.0, 0.0, 0.0)
        assert rig.store.summaries(rig.run_id)[0].status == "completed"  # pass 0 untouched
        assert [p.iteration for p in rig.store.profiles(rig.run_id)] == [0]  # nothing learned from pass 1


def test_backend_exception_mid_pass_is_stored_as_an_aborted_pass(tmp_path) -> None:
    with make_rig(experiment(0.3), tmp_path) as rig:
        lose_the_port_in_pass_one(rig)
        rig.run(3)  # the abort path takes the exception: nothing escapes
        stored = rig.store.summaries(rig.run_id)
        assert [s.status for s in stored] == ["completed", "aborted"]
        assert "Input/output error" in stored[1].reason


def test_session_refuses_a_backend_with_another_axis_count() -> None:
    config = experiment(0.3)
    reference = make_reference(config)
    session = make_session(config, reference, make_law(config, reference.n_samples))
    session.axes.n_axes = 2
    with pytest.raises(ValueError, match="backend has 2 axes, the reference 3"):
        Session(session.rig, session.law, reference)
