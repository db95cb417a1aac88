"""Issue 25, class 4: a damaged store is a clear state. Every command that meets damage says so in
one line naming `store check` (exit 6), never a traceback and never the damaged text itself;
`run` and `run --resume` check before the arm moves and refuse to write into a damaged store;
`store check` finds what the commands meet; `store recover` copies what can be read into a new
store that is whole. The damage is bytes overwritten in a real store's file (hypothesis picks
the page, the place, the length and the bytes)."""

from __future__ import annotations

import contextlib
import shutil
import signal
import sqlite3
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from railc_hil.app.cli import main
from railc_hil.app.exit_codes import ExitCode
from railc_hil.app.run_sequence import RunPlan, execute_run
from railc_hil.data.spill import SpillJournal
from railc_hil.data.store import Store, StoreDamaged, StoreError
from tests.store_rig import Counting, config_on

PAGE = 4096
SECRET = "a-config-line-that-must-never-be-printed"
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
                report_multiple_bugs=False)


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> tuple[Path, str]:
    """A store with two runs (the second resumes the first), three passes each, every signal kept;
    (its file, the config text)."""
    folder = tmp_path_factory.mktemp("template")
    config, text = config_on(folder / "s.sqlite")
    text += f"\n# {SECRET}\n"
    cfg = folder / "c.toml"
    cfg.write_text(text)
    assert main(["run", "--config", str(cfg), "--iterations", "3", "-q"]) == 0
    assert main(["run", "--config", str(cfg), "--iterations", "6", "--resume", "1", "-q"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["c.toml", "s.sqlite"]  # closed clean: no WAL left
    return folder / "s.sqlite", text


def copy_of(template: tuple[Path, str], folder: Path) -> tuple[Path, Path]:
    """A fresh copy of the template store and its config in ``folder``; (store, config file)."""
    folder.mkdir(parents=True, exist_ok=True)
    for leftover in folder.iterdir():
        shutil.rmtree(leftover) if leftover.is_dir() else leftover.unlink()
    store = folder / "s.sqlite"
    shutil.copy(template[0], store)
    cfg = folder / "c.toml"
    cfg.write_text(template[1].replace(str(template[0]), str(store)))
    return store, cfg


def overwrite(path: Path, offset: int, data: bytes) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(data)


@contextlib.contextmanager
def within(seconds: float) -> Iterator[None]:
    """TimeoutError (a failure with the stack of where it hung) if the block takes longer."""
    def hung(*_: object) -> None:
        raise TimeoutError(f"still running after {seconds} s: a hang")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


HANG = 120  # s no store command takes on these small stores, even on a loaded machine (about 2 s here)


def command(capsys, *argv: str) -> tuple[int, list[str], str]:
    """main(argv) in this process: (status, stderr lines, stdout); an exception escaping it (a
    traceback) or a command that does not end fails the test."""
    with within(HANG):
        code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines(), captured.out


def clear(code: int, lines: list[str], out: str, argv: tuple[str, ...]) -> None:
    """What every command must do with a store, damaged or not."""
    assert code in (ExitCode.OK, ExitCode.USAGE, ExitCode.DAMAGED), (argv, code, lines)
    assert SECRET not in "\n".join(lines) + out, argv
    if code == ExitCode.DAMAGED and argv[:2] == ("store", "check"):  # its report is its output
        assert "damaged" in out and "store recover" in out, out
    elif code == ExitCode.DAMAGED:
        errors = [line for line in lines if line.startswith("error:")]
        assert len(errors) == 1 and "store check" in errors[0], (argv, lines)
    elif code == ExitCode.USAGE:
        assert len(lines) == 1, (argv, lines)


def resumed(cfg: Path, store: Path) -> tuple[Counting, Exception | None]:
    """`run --resume 2` through the run sequence, counting the passes that ran."""
    from railc_hil.app.config import load_config

    seen = Counting()
    try:
        execute_run(load_config(cfg), "", RunPlan(8, resume=2), seen)
    except StoreError as exc:
        return seen, exc
    return seen, None


@FUZZ
@given(page=st.integers(1, 200), at=st.integers(0, PAGE - 1), length=st.integers(1, PAGE),
       kind=st.sampled_from(["random", "zeros", "ones"]), seed=st.integers(0, 2**32 - 1))
def test_a_damaged_page_is_one_line_naming_store_check_from_every_command(template, tmp_path, capsys, page, at,
                                                                          length, kind, seed) -> None:
    store, cfg = copy_of(template, tmp_path / "case")
    pages = store.stat().st_size // PAGE
    offset = ((page - 1) % pages) * PAGE + at
    data = {"random": np.random.default_rng(seed).bytes(length), "zeros": b"\0" * length,
            "ones": b"\xff" * length}[kind]
    overwrite(store, offset, data[:max(1, min(length, store.stat().st_size - offset))])

    met_damage = False
    for argv in (("runs",), ("runs", "--json"), ("export", "1", "-o", str(tmp_path / "case" / "r1.npz"), "-q"),
                 ("export", "2", "--format", "csv", "-o", str(tmp_path / "case" / "r2"), "-q")):
        code, lines, out = command(capsys, *argv, "--config", str(cfg))
        clear(code, lines, out, argv)
        met_damage |= code == ExitCode.DAMAGED
    code, lines, out = command(capsys, "store", "check", "--config", str(cfg))
    clear(code, lines, out, ("store", "check"))
    if met_damage:  # what a command met, the check finds
        assert code == ExitCode.DAMAGED and "damaged" in out, out

    code, lines, out = command(capsys, "store", "recover", "-o", str(tmp_path / "case" / "new.sqlite"), "--config",
                               str(cfg))
    clear(code, lines, out, ("store", "recover"))
    if code == ExitCode.OK:
        whole_and_true(tmp_path / "case" / "new.sqlite", template[0])

    seen, error = resumed(cfg, store)
    if isinstance(error, StoreDamaged) and "quick_check" in str(error):
        assert seen.ran == [] and not SpillJournal(store).folder.exists()  # refused before the arm moved
    spilled = {int(p.name.split("-")[3].split(".")[0]) for p in SpillJournal(store).pending()}
    assert sorted(seen.ran) == sorted(seen.reported + list(spilled)), (seen.ran, seen.reported, spilled, error)


def whole_and_true(recovered: Path, original: Path) -> None:
    """The recovered store passes every check, and what it holds is what the undamaged store held."""
    with Store(recovered, read_only=True) as new, Store(original, read_only=True) as old:
        assert new.integrity_check() == ["ok"]
        runs = {r.id: r for r in old.runs()}
        for run in new.runs():
            assert run.id in runs and run.created_at == runs[run.id].created_at
            truth = {s.iteration: s for s in old.summaries(run.id)}
            for s in new.summaries(run.id):
                assert s == truth[s.iteration]
            for p in new.profiles(run.id):
                assert np.array_equal(p.feedforward, old.profile(run.id, p.iteration).feedforward)
            for i in new.signal_iterations(run.id):
                for name, array in new.signals(run.id, i).items():
                    assert np.array_equal(array, old.signals(run.id, i)[name])
    from railc_hil.data.store_health import check

    assert not check(recovered).damaged


@pytest.mark.parametrize(("table", "column", "where"), [
    ("runs", "config_toml", "id = 1"),
    ("iterations", "summary_json", "run_id = 2 AND iteration = 4"),
])
def test_text_that_is_not_utf8_is_damage_and_is_never_printed(template, tmp_path, capsys, monkeypatch, table,
                                                              column, where) -> None:
    store, cfg = copy_of(template, tmp_path / "case")
    monkeypatch.chdir(tmp_path)  # `export` without -o writes run-N.npz here
    db = sqlite3.connect(store)
    text = db.execute(f"SELECT {column} FROM {table} WHERE {where}").fetchone()[0]
    broken = text.encode()[:40] + b"\xff\xfe" + text.encode()[42:]
    db.execute(f"UPDATE {table} SET {column} = CAST(? AS TEXT) WHERE {where}", (broken,))
    db.commit()
    db.close()
    for argv in (("runs",), ("export", "1", "-q"), ("export", "2", "-q"), ("plot", "2"), ("store", "check")):
        code, lines, out = command(capsys, *argv, "--config", str(cfg))
        clear(code, lines, out, argv)
    code, lines, out = command(capsys, "store", "check", "--config", str(cfg))
    assert code == ExitCode.DAMAGED and "not UTF-8" in out and SECRET not in out


def test_a_blob_that_fails_its_checksum_is_damage_the_check_names(template, tmp_path, capsys) -> None:
    store, cfg = copy_of(template, tmp_path / "case")
    db = sqlite3.connect(store)
    data = bytearray(db.execute("SELECT data FROM signals WHERE run_id = 2 AND iteration = 5 AND name = 'e'")
                     .fetchone()[0])
    data[100] ^= 0x40
    db.execute("UPDATE signals SET data = ? WHERE run_id = 2 AND iteration = 5 AND name = 'e'", (bytes(data),))
    db.commit()
    db.close()
    code, lines, _ = command(capsys, "export", "2", "-q", "--config", str(cfg))
    assert code == ExitCode.DAMAGED and "signal e of run 2 iteration 5 fails its checksum" in lines[0], lines
    code, _, out = command(capsys, "store", "check", "--config", str(cfg))
    assert code == ExitCode.DAMAGED and "quick_check: ok" in out and "signal e of run 2 iteration 5" in out
    code, _, out = command(capsys, "store", "recover", "-o", str(tmp_path / "new.sqlite"), "--config", str(cfg))
    assert code == ExitCode.OK and "signals: the row at rowid" in out
    whole_and_true(tmp_path / "new.sqlite", template[0])
    with Store(tmp_path / "new.sqlite", read_only=True) as new:
        assert "e" not in new.signals(2, 5) and "q" in new.signals(2, 5) and len(new.summaries(2)) == 3


def test_run_refuses_a_store_that_fails_quick_check_before_the_arm_moves(template, tmp_path, capsys) -> None:
    store, cfg = copy_of(template, tmp_path / "case")
    with Store(store, read_only=True) as s:
        root = s.db.execute("SELECT rootpage FROM sqlite_master WHERE name = 'iterations'").fetchone()[0]
    overwrite(store, (root - 1) * PAGE, b"\x0d" + b"\xff" * 11)  # the table's root page header, nonsense
    for argv in (("run", "-q"), ("run", "--resume", "1", "-q")):
        code, lines, _ = command(capsys, *argv, "--config", str(cfg))
        assert code == ExitCode.DAMAGED and len(lines) == 1 and "quick_check" in lines[0], lines
        assert "refusing to write into it" in lines[0] and "store check" in lines[0]
    assert not SpillJournal(store).folder.exists()  # no pass ran (no reserve was even made)
    raw = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    assert raw.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 2  # nothing written
    raw.close()


def table_leaf_cells(data: bytes, root: int) -> Iterator[tuple[int, int]]:
    """(file offset of its rowid varint, rowid) of every cell in the leaves of the table b-tree at
    page ``root`` (the file format's table pages: interior 0x05, leaf 0x0D), for one-byte rowids."""
    page = data[(root - 1) * PAGE:root * PAGE]
    count = int.from_bytes(page[3:5], "big")
    header = 12 if page[0] == 0x05 else 8
    cells = [int.from_bytes(page[header + 2 * k:header + 2 * k + 2], "big") for k in range(count)]
    if page[0] == 0x05:
        for cell in cells:
            yield from table_leaf_cells(data, int.from_bytes(page[cell:cell + 4], "big"))
        yield from table_leaf_cells(data, int.from_bytes(page[8:12], "big"))
        return
    for cell in cells:
        at = cell
        while page[at] & 0x80:  # the payload size varint
            at += 1
        at += 1
        if not page[at] & 0x80:
            yield (root - 1) * PAGE + at, page[at]


def test_a_rowid_out_of_order_ends_the_check_and_the_recovery(template, tmp_path, capsys) -> None:
    """A random page overwrite once gave a signals cell rowid 0 between rowids 8 and 10: `store
    check` and `store recover` walked 1..8, 0, 1.. for ever (quick_check saw it, the walk did not)."""
    store, cfg = copy_of(template, tmp_path / "case")
    with Store(store, read_only=True) as s:
        root = s.db.execute("SELECT rootpage FROM sqlite_master WHERE name = 'signals'").fetchone()[0]
    (offset,) = [at for at, rowid in table_leaf_cells(store.read_bytes(), root) if rowid == 9]
    overwrite(store, offset, b"\0")
    code, _, out = command(capsys, "store", "check", "--config", str(cfg))
    assert code == ExitCode.DAMAGED and "signals: rows after rowid 8" in out, out
    code, _, out = command(capsys, "store", "recover", "-o", str(tmp_path / "new.sqlite"), "--config", str(cfg))
    assert code == ExitCode.OK, out
    whole_and_true(tmp_path / "new.sqlite", template[0])
    with Store(tmp_path / "new.sqlite", read_only=True) as new:
        assert new.db.execute("SELECT COUNT(*) FROM signals").fetchone()[0] == 35


def test_a_key_column_that_is_not_utf8_ends_the_check(template, tmp_path, capsys) -> None:
    """A random page overwrite once left a pass whose run_id read as text that is not UTF-8: its
    rowid read, its columns did not, and the check's walk went on one rowid at a time from -2**63."""
    store, cfg = copy_of(template, tmp_path / "case")
    db = sqlite3.connect(store)
    # the first row: the walk starts before it, at -2**63
    db.execute("UPDATE iterations SET run_id = CAST(x'fffe41' AS TEXT) WHERE run_id = 1 AND iteration = 0")
    db.commit()
    db.close()
    code, _, out = command(capsys, "store", "check", "--config", str(cfg))
    assert code == ExitCode.DAMAGED and "iterations: rows after rowid" in out, out
