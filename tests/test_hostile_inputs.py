"""Issue 12: every bad input is one line naming it and exit status 2, with nothing stored and
nothing allocated for it (class 1); profiles that would misdrive the arm are refused (class 3);
the reference is checked before anything moves (class 4); the exit statuses (class 9).

The CLI runs in this process through railc_hil.app.cli.main (the process boundary is covered by
test_cli.py and the subprocess tests below)."""

from __future__ import annotations

import io
import os
import signal
import sqlite3
import subprocess
import sys
import time
import tracemalloc
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from railc_hil.app import exit_codes
from railc_hil.app.assemble import create_backend
from railc_hil.app.cli import main
from railc_hil.app.config import parse_config
from railc_hil.app.exit_codes import ExitCode
from railc_hil.control.schedule import GainSchedule
from railc_hil.data.profile_file import FORMAT, write_profile
from railc_hil.data.store import Store, StoredProfile, array_checksum
from railc_hil.runtime.reset import ResetFailed, move_to_start
from railc_hil.runtime.safety import ActuatorLimits, SafetyLimits, Supervisor
from railc_hil.runtime.session import EXIT_ABORTED

ROOT = Path(__file__).resolve().parents[1]
STORE = "var/railc-hil.sqlite"
T = TypeVar("T")
N, TS = 500, 0.001  # the short experiment: 0.5 s at 1 ms


@pytest.fixture
def cfg_text(short_config_text) -> str:
    return short_config_text.replace('plots_dir = "var/plots"', "plots = false")


@pytest.fixture
def run_cli(tmp_path, monkeypatch, capsys):
    """main(argv) in tmp_path: (status, the lines it wrote to stderr)."""
    monkeypatch.chdir(tmp_path)

    def call(*argv: str) -> tuple[int, list[str]]:
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse's refusals
            code = exc.code
        return code, capsys.readouterr().err.strip().splitlines()

    return call


def traced(call: Callable[[], T]) -> tuple[T, int]:
    """What ``call`` returns and the peak of Python's allocations while it ran: a refusal must
    come before anything big is allocated."""
    tracemalloc.start()
    try:
        result = call()
        return result, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def refused(result: tuple[int, list[str]], *fragments: str) -> str:
    """Exit 2 and exactly one line, naming what is wrong."""
    code, lines = result
    assert code == ExitCode.USAGE and len(lines) == 1, lines
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def nothing_stored(tmp_path: Path) -> None:
    store = tmp_path / STORE
    if store.exists():
        with Store(store) as s:
            assert s.runs() == []


# -- class 1: bad input anywhere is one line and exit 2 ------------------------------------------

def test_a_config_that_is_not_utf8(tmp_path, run_cli) -> None:
    path = tmp_path / "c.toml"
    path.write_bytes(b"[run]\niterations = 2\n# caf\xe9\n")
    refused(run_cli("run", "--config", str(path)), str(path), "not UTF-8", "0xe9")
    assert not (tmp_path / "var").exists()


@pytest.mark.parametrize("value", ["0", "-1", "1.5", "many", ""])
def test_iterations_must_be_a_whole_number_of_at_least_one(tmp_path, run_cli, cfg_text, value) -> None:
    cfg = write(tmp_path, "c.toml", cfg_text)
    refused(run_cli("run", "--config", str(cfg), "--iterations", value), "--iterations", repr(value))
    assert not (tmp_path / "var").exists()


@pytest.mark.parametrize(("store", "message"), [
    ("a-file/s.sqlite", "a-file is a file, not a folder"),
    ("a-dir", "is a folder"),
    ("not-sqlite", "not an SQLite database"),
])
def test_unusable_store_paths(tmp_path, run_cli, cfg_text, store, message) -> None:
    (tmp_path / "a-file").write_text("keep me")
    (tmp_path / "a-dir").mkdir()
    (tmp_path / "not-sqlite").write_text("also keep me")
    cfg = write(tmp_path, "c.toml", cfg_text.replace(f'path = "{STORE}"', f'path = "{tmp_path / store}"'))
    for command in ("run", "runs"):
        refused(run_cli(command, "--config", str(cfg)), "store.path", message)
    assert (tmp_path / "a-file").read_text() == "keep me" and (tmp_path / "not-sqlite").read_text() == "also keep me"
    assert list((tmp_path / "a-dir").iterdir()) == []


@pytest.mark.parametrize(("plots_dir", "message"), [
    ("a-file/plots", "is a file, not a folder"),
    ("a-file", "is a file, not a folder"),
])
def test_unusable_plots_dir_is_refused_before_the_run(tmp_path, run_cli, short_config_text, plots_dir, message) -> None:
    """The figures come after the passes: a plots folder they cannot go to is refused before any
    pass runs or any run is recorded, not a traceback once the run is stored."""
    (tmp_path / "a-file").write_text("keep me")
    cfg = write(tmp_path, "c.toml", short_config_text.replace('plots_dir = "var/plots"',
                                                              f'plots_dir = "{tmp_path / plots_dir}"'))
    refused(run_cli("run", "--config", str(cfg)), "output.plots_dir", message)
    refused(run_cli("sweep", "--config", str(cfg), "--set", "learning.alpha=0.5", "--workers", "1"),
            "output.plots_dir", message)
    assert (tmp_path / "a-file").read_text() == "keep me"
    assert not (tmp_path / STORE).exists()


def read_only_mount_works(folder: Path) -> bool:
    probe = subprocess.run(["unshare", "-m", "sh", "-c", f"mount --bind -o ro {folder} {folder}"],
                           capture_output=True)
    return probe.returncode == 0


@pytest.mark.parametrize("existing", [False, True], ids=["new-store", "existing-store"])
def test_a_store_on_a_read_only_file_system(tmp_path, cfg_text, existing) -> None:
    """Root ignores permission bits, so the folder is a read-only bind mount in a mount namespace."""
    folder = tmp_path / "ro"
    folder.mkdir()
    if not read_only_mount_works(folder):
        pytest.skip("no mount namespace here (unshare -m)")
    if existing:
        Store(folder / "s.sqlite").close()
    before = sorted(p.name for p in folder.iterdir())
    cfg = write(tmp_path, "c.toml", cfg_text.replace(f'path = "{STORE}"', f'path = "{folder}/s.sqlite"'))
    command = f"mount --bind -o ro {folder} {folder} && exec {sys.executable} -m railc_hil.app.cli run --config {cfg}"
    done = subprocess.run(["unshare", "-m", "sh", "-c", command], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert "store.path" in lines[0] and ("not writable" in lines[0] or "cannot be written" in lines[0]), lines[0]
    assert sorted(p.name for p in folder.iterdir()) == before


def test_a_sample_time_that_would_need_terabytes_is_refused_before_allocating(tmp_path, run_cli, cfg_text) -> None:
    cfg = write(tmp_path, "c.toml", cfg_text.replace("sample_time = 0.001 ", "sample_time = 1e-12 "))
    result, peak = traced(lambda: run_cli("run", "--config", str(cfg)))
    code, lines = result
    assert code == ExitCode.USAGE and "timing.sample_time" in lines[0] and "memory budget" in lines[0], lines
    assert peak < 50 * 2**20, peak  # the config alone was looked at
    assert not (tmp_path / "var").exists()


def test_a_noilc_pass_is_refused_where_its_solution_would_not_fit(tmp_path, run_cli, cfg_text) -> None:
    """300 s at 1 kHz fits the loop's own budget (349 525 samples of 3 axes) but not with
    noilc's linearisation and solution beside it (245 820): refused before anything is solved,
    naming what was counted; RAILC may run it."""
    long = cfg_text.replace("duration = 0.5", "duration = 300.0")
    assert 'law = "railc"' in long
    noilc = write(tmp_path, "n.toml", long.replace('law = "railc"', 'law = "noilc"'))
    (code, lines), peak = traced(lambda: run_cli("run", "--config", str(noilc)))
    assert code == ExitCode.USAGE and "timing.sample_time" in lines[0] and "noilc's solution" in lines[0], lines
    assert "245820 samples" in lines[0] and peak < 50 * 2**20
    assert not (tmp_path / "var").exists()
    from railc_hil.app.config import parse_config

    assert parse_config(long).learning.law == "railc"  # the same pass with the paper's law is within budget


def test_a_reset_so_slow_its_move_would_not_fit_in_memory(tmp_path, run_cli, cfg_text) -> None:
    """How long a move is depends on where the arm is, so it is refused when that is known:
    the pass aborts (exit 3) before the move is built, and nothing moved."""
    cfg = write(tmp_path, "c.toml", cfg_text + '\n[reset]\nmode = "move"\nmax_velocity = [0.5, 1e-9, 0.5]\n')
    (code, lines), peak = traced(lambda: run_cli("run", "--config", str(cfg)))
    assert code == ExitCode.ABORTED, lines
    assert peak < 100 * 2**20, peak
    with Store(tmp_path / STORE) as store:
        (run,) = store.runs()
        assert run.status == "aborted" and "the reset move would take" in run.reason, run.reason


def test_a_settle_time_beyond_the_memory_budget(tmp_path, run_cli, cfg_text) -> None:
    cfg = write(tmp_path, "c.toml", cfg_text + "\n[reset]\nsettle_time = 1e6\n")
    refused(run_cli("run", "--config", str(cfg)), "reset.settle_time", "memory budget")


@pytest.mark.parametrize(("schedule", "field"), [
    ('kind = "geometric"\nratio = 1e10', "schedule.ratio"),
    ('kind = "affine"\nslope = 1e300', "schedule.slope"),
    ('kind = "affine"\nslope = -0.2', "schedule.slope"),  # the factor turns negative at pass 5
    ('kind = "constant"\nbeta = 1e200', "schedule.beta"),
])
def test_gain_schedules_that_overflow_or_turn_negative(tmp_path, run_cli, cfg_text, schedule, field) -> None:
    cfg = write(tmp_path, "c.toml", cfg_text.replace('kind = "constant"\nbeta = 1.0', schedule))
    refused(run_cli("run", "--config", str(cfg), "--iterations", "16"), field)
    nothing_stored(tmp_path)


def test_a_capped_geometric_schedule_never_overflows() -> None:
    """ratio**i passes the float range after ~700 passes; the capped gains stay at the cap."""
    schedule = GainSchedule("geometric", 1.0, 0.0, 10.0, (40.0, 40.0), (50.0, 50.0))
    kp, kd = (30.0, 0.0), (30.0, 30.0)
    for i in range(1000):
        kp, kd = schedule.next_gains(i, kp, kd)
    assert kp == (40.0, 0.0) and kd == (50.0, 50.0)


def csv_config(tmp_path: Path, cfg_text: str, body: bytes) -> Path:
    (tmp_path / "ref.csv").write_bytes(body)
    start = cfg_text.index("[reference]")
    end = cfg_text.index("[gains]")
    return write(tmp_path, "c.toml", cfg_text[:start] + '[reference]\nkind = "csv"\npath = "ref.csv"\n\n'
                 + cfg_text[end:])


def csv_text(rows: int = N, header: str = "t,q1,q2,q3", extra=lambda t: []) -> str:
    t = np.arange(rows) * TS
    lines = [header] + [",".join(repr(float(x)) for x in [tk, np.sin(2 * tk), np.cos(2 * tk), np.sin(2 * tk),
                                                             *extra(tk)]) for tk in t]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(("body", "message"), [
    (bytes(range(256)) * 4, "not UTF-8"),
    (b"t,q1,q2,q3\n0,0,0,0\n0.001,\x00,0,0\n0.002,0,0,0\n", "non-numeric value"),
    (csv_text(2).encode(), "at least three data rows"),
    (b"", "file is empty"),
    (csv_text(header="t,q1,q2,q3,q2").replace("\n", ",0\n").replace("q2,0\n", "q2\n", 1).encode(),
     "column q2 appears more than once"),
    (csv_text(header="t,q1,q2,q3,qdot1", extra=lambda t: [2 * np.cos(2 * t)]).encode(),
     "has qdot1 but not every one of qdot1, qdot2, qdot3"),
    (csv_text(header="t,q1,q2,q3,speed", extra=lambda t: [0.0]).encode(), "unknown column 'speed'"),
])
def test_bad_csv_references(tmp_path, run_cli, cfg_text, body, message) -> None:
    cfg = csv_config(tmp_path, cfg_text, body)
    refused(run_cli("run", "--config", str(cfg)), "ref.csv", message)
    nothing_stored(tmp_path)


def test_a_csv_reference_with_a_byte_order_mark_is_read(tmp_path, run_cli, cfg_text) -> None:
    cfg = csv_config(tmp_path, cfg_text, b"\xef\xbb\xbf" + csv_text().encode())
    code, lines = run_cli("run", "--config", str(cfg), "--iterations", "1")
    assert code == ExitCode.OK, lines


def test_export_to_a_path_under_a_file(tmp_path, run_cli, cfg_text) -> None:
    cfg = write(tmp_path, "c.toml", cfg_text)
    assert run_cli("run", "--config", str(cfg), "--iterations", "1")[0] == ExitCode.OK
    (tmp_path / "f").write_text("x")
    for fmt in ("npz", "csv"):
        refused(run_cli("export", "1", "--config", str(cfg), "--format", fmt, "-o", str(tmp_path / "f/out")),
                "cannot write the export", str(tmp_path / "f"))
    assert (tmp_path / "f").read_text() == "x"


# -- Ctrl-C during start-up ----------------------------------------------------------------------

class Interrupt:
    """Raise KeyboardInterrupt where the real SIGINT would land, and count enables."""

    enabled = 0


def record_enables(monkeypatch) -> list:
    """Every enable() of the run's backend, which never powers anything: the sim backend's emulator
    made as an interpreted subclass (the compiled tick path's classes take no patches)."""
    from railc_hil.app import run_sequence
    from sim_backend.plant import PlantEmulator

    enabled: list = []

    class Recording(PlantEmulator):
        def enable(self) -> None:
            enabled.append(self)

    made = run_sequence.create_backend

    def create(config):
        axes = made(config)
        return Recording(axes.plant, axes.sample_time, axes.substeps, axes.faults, axes.scenario)

    monkeypatch.setattr(run_sequence, "create_backend", create)
    return enabled


@pytest.mark.parametrize("where", ["make_reference", "Store", "create_backend", "session_hooks"])
def test_ctrl_c_during_start_up_is_one_line_and_enables_nothing(tmp_path, run_cli, cfg_text, monkeypatch,
                                                                 where) -> None:
    from railc_hil.app import run_sequence
    from railc_hil.telemetry.publisher import TelemetryOff

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    enabled = record_enables(monkeypatch)
    target = TelemetryOff if where == "session_hooks" else run_sequence
    monkeypatch.setattr(target, where, interrupt)
    cfg = write(tmp_path, "c.toml", cfg_text)
    code, lines = run_cli("run", "--config", str(cfg))
    assert code == ExitCode.INTERRUPTED and len(lines) == 1 and "interrupted (Ctrl-C) during start-up" in lines[0]
    assert enabled == []
    if where == "session_hooks":  # the run was recorded just before: it is closed as interrupted
        with Store(tmp_path / STORE) as store:
            (run,) = store.runs()
        assert run.status == "interrupted" and "during start-up" in run.reason


def test_a_stop_between_the_handler_and_enable_never_powers_the_drives(tmp_path, run_cli, cfg_text,
                                                                      monkeypatch) -> None:
    from railc_hil.runtime.session import Session

    enabled = record_enables(monkeypatch)
    installed = Session.stop_on_signals

    def signal_right_after(self):
        installed(self)
        os.kill(os.getpid(), signal.SIGINT)  # handled by the session's handler: a stop request

    monkeypatch.setattr(Session, "stop_on_signals", signal_right_after)
    cfg = write(tmp_path, "c.toml", cfg_text)
    try:
        code, _ = run_cli("run", "--config", str(cfg))
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    assert code == ExitCode.OK and enabled == []
    with Store(tmp_path / STORE) as store:
        (run,) = store.runs()
    assert run.status == "interrupted" and run.iterations == 0


def test_sigint_while_waiting_for_a_locked_store_is_one_line(tmp_path, cfg_text) -> None:
    """A real process: held at start-up by another process's lock on the store, then SIGINT."""
    cfg = write(tmp_path, "c.toml", cfg_text)
    store = tmp_path / STORE
    Store(store).close()
    holder = sqlite3.connect(store, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        proc = subprocess.Popen([sys.executable, "-m", "railc_hil.app.cli", "run", "--config", str(cfg)],
                                cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while not any(os.path.realpath(f"/proc/{proc.pid}/fd/{fd}") == str(store)
                      for fd in os.listdir(f"/proc/{proc.pid}/fd")):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert proc.returncode in (ExitCode.INTERRUPTED, ExitCode.USAGE), err  # SIGINT, or the lock's 'busy' first


# -- class 3: profiles ---------------------------------------------------------------------------

def profile(**change) -> StoredProfile:
    fields = {"run_id": 0, "iteration": 4, "kp": (30.0, 30.0, 30.0), "kd": (30.0, 30.0, 30.0), "sample_time": TS,
              "feedforward": np.random.default_rng(1).normal(size=(N, 3))} | change
    return StoredProfile(**fields)


@pytest.mark.parametrize(("change", "message"), [
    ({"kp": (30.0, -1.0, 30.0)}, "kp[1] = -1 is negative"),
    ({"kd": (3000.0, 30.0, 30.0)}, "make the sampled loop unstable"),
    ({"feedforward": np.full((N, 3), 150.0)}, "feed-forward of q1 reaches 150, beyond limits.command[0] = 100"),
    ({"iteration": 15}, "continues at pass 16, and only 16 passes were asked for"),
])
def test_profiles_that_would_misdrive_the_arm_are_refused(tmp_path, run_cli, cfg_text, change, message) -> None:
    write_profile(tmp_path / "p.npz", profile(**change))
    cfg = write(tmp_path, "c.toml", cfg_text)
    refused(run_cli("run", "--config", str(cfg), "--profile", "p.npz"), "p.npz", message)
    nothing_stored(tmp_path)


def test_resuming_a_run_that_is_already_done_says_so(tmp_path, run_cli, cfg_text) -> None:
    cfg = write(tmp_path, "c.toml", cfg_text)
    assert run_cli("run", "--config", str(cfg), "--iterations", "2")[0] == ExitCode.OK
    refused(run_cli("run", "--config", str(cfg), "--iterations", "2", "--resume", "1"),
            "run 1: continues at pass 2, and only 2 passes were asked for")
    with Store(tmp_path / STORE) as store:
        assert len(store.runs()) == 1  # no empty 'completed' run


def npz_declaring(path: Path, ff_shape: tuple[int, ...], ff: np.ndarray) -> Path:
    """A profile file, its zip whole (CRCs match), whose feedforward header declares ``ff_shape``
    while the member holds the data of ``ff``."""
    arrays = {"format": np.array(FORMAT), "kp": np.full(3, 30.0), "kd": np.full(3, 30.0),
              "sample_time": np.array(TS), "iteration": np.array(4), "sha256": np.array(array_checksum(ff))}
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": ff_shape})
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("feedforward.npy", header.getvalue() + ff.tobytes())
        for key, value in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, value)
            z.writestr(f"{key}.npy", member.getvalue())
    return path


def test_a_small_file_declaring_a_huge_profile_is_refused_from_its_header(tmp_path, run_cli, cfg_text) -> None:
    path = npz_declaring(tmp_path / "liar.npz", (10**9, 3), np.zeros((N, 3)))
    cfg = write(tmp_path, "c.toml", cfg_text)
    result, peak = traced(lambda: run_cli("run", "--config", str(cfg), "--profile", str(path)))
    refused(result, "shape does not match: expected 500 samples", "(1000000000, 3)")
    assert peak < 50 * 2**20, peak


def test_a_cut_short_member_has_its_own_message(tmp_path, run_cli, cfg_text) -> None:
    """The zip is whole (its CRCs match) but the member holds less than its header declares."""
    path = npz_declaring(tmp_path / "short.npz", (N, 3), np.zeros((N - 100, 3)))
    cfg = write(tmp_path, "c.toml", cfg_text)
    refused(run_cli("run", "--config", str(cfg), "--profile", str(path)), "feedforward is cut short",
            "(500, 3)", "holds")


# -- class 4: the reference before anything moves ------------------------------------------------

@pytest.mark.parametrize(("reference", "message"), [
    ("amplitude = [5.0, 1.0, 1.0]", "q_d of q1 is 3.5"),  # 5 sin 2t first passes 3.5 at 0.388 s
    ("omega = [2.0, 25.0, 2.0]", "qdot_d of q2 is -20.3354 at t = 0.038 s, below -safety.velocity_max[1] = -20"),
    ("offset = [0.0, 0.0, -2.5]", "q_d of d3 is -2.5 at t = 0 s, below safety.position_min[2] = -2 (the reset's"),
])
def test_a_reference_outside_the_safety_limits_is_refused(tmp_path, run_cli, cfg_text, reference, message) -> None:
    key = reference.split(" =")[0]
    section = cfg_text.index("[reference]")
    line = next(raw for raw in cfg_text[section:].splitlines() if raw.startswith(f"{key} ="))
    cfg = write(tmp_path, "c.toml", cfg_text[:section] + cfg_text[section:].replace(line, reference, 1))
    line = refused(run_cli("run", "--config", str(cfg)), message)
    assert key != "amplitude" or "above safety.position_max[0] = 3.5" in line
    nothing_stored(tmp_path)


def test_a_csv_whose_qdot_does_not_match_q_is_refused(tmp_path, run_cli, cfg_text) -> None:
    body = csv_text(header="t,q1,q2,q3,qdot1,qdot2,qdot3",
                    extra=lambda t: [2 * np.cos(2 * t), -2 * np.sin(2 * t), 2 * np.sin(2 * t)])  # qdot3 wrong
    cfg = csv_config(tmp_path, cfg_text, body.encode())
    refused(run_cli("run", "--config", str(cfg)), "qdot3 does not match q3")


def test_a_reset_never_heads_for_or_starts_from_outside_the_limits(cfg_text) -> None:
    config = parse_config(cfg_text)
    axes = create_backend(config)
    limits = ActuatorLimits((100.0,) * 3)
    supervisor = Supervisor(SafetyLimits((-1.0,) * 3, (1.0,) * 3, (20.0,) * 3, (2.0,) * 3, 3), limits)
    settings = config.reset
    with axes:
        axes.open()
        axes.enable()
        with pytest.raises(ResetFailed, match="the reset's target is 1.5 on axis 2, outside"):
            move_to_start(axes, [0.0, 1.5, 0.0], settings, limits, supervisor, None, TS)
        assert axes.emulator.place((0.0, 0.0, 3.0), (0.0, 0.0, 0.0))
        axes.cycle()
        with pytest.raises(ResetFailed, match="the arm is at 3 on axis 3, outside"):
            move_to_start(axes, [0.0, 0.0, 0.0], settings, limits, supervisor, None, TS)
        assert axes.read().q == (0.0, 0.0, 3.0)  # it did not move


# -- class 9: exit statuses ----------------------------------------------------------------------

def test_the_readme_lists_every_exit_status() -> None:
    readme = (ROOT / "README.md").read_text()
    assert exit_codes.readme_table() in readme
    assert sorted(int(c) for c in ExitCode) == [0, 1, 2, 3, 4, 5, 6, 130, 141]
    assert ExitCode.ABORTED == EXIT_ABORTED  # the value the unit file names


def test_a_robot_that_cannot_be_reached_is_not_bad_input(tmp_path, run_cli) -> None:
    from tests.test_telemetry_zenoh import free_port

    code, lines = run_cli("fetch-profile", "--connect", f"tcp/127.0.0.1:{free_port()}", "-o", str(tmp_path / "p.npz"))
    assert code == ExitCode.UNREACHABLE and len(lines) == 1 and "cannot open a Zenoh session" in lines[0], lines


@pytest.mark.parametrize(("argv", "fragment"), [
    (["fetch-profile", "-o", "p.npz", "--connect", "garbage"], "--connect garbage"),
    (["fetch-profile", "-o", "p.npz", "--timeout", "nan"], "argument --timeout"),
    (["monitor", "--duration", "-1"], "argument --duration"),
    (["export", "0"], "argument RUN"),
    (["run", "--resume", "x"], "argument --resume"),
])
def test_telemetry_and_other_arguments_are_one_line(run_cli, argv, fragment) -> None:
    refused(run_cli(*argv), fragment)


def test_a_csv_reference_too_large_for_a_pass_is_refused(tmp_path, run_cli, cfg_text, monkeypatch) -> None:
    """The budget as the CLI applies it (here lowered, so that a small file is 'too large')."""
    from railc_hil.app import limits_check

    monkeypatch.setattr(limits_check, "MEMORY_BUDGET", 3 * 400 * limits_check.BYTES_PER_SAMPLE_AXIS)
    cfg = csv_config(tmp_path, cfg_text.replace("duration = 0.5", "duration = 0.2"), csv_text().encode())  # 500 rows
    refused(run_cli("run", "--config", str(cfg)), "ref.csv", "more than")
