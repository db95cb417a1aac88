"""A store opens only railc-hil's own files (issue 12, class 2) and closes the runs that a killed
process left 'running' (class 8)."""

from __future__ import annotations

import hashlib
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from railc_hil.data import run_owner
from railc_hil.data import store as store_module
from railc_hil.data.store import SCHEMA_V1, SCHEMA_VERSION, Store, StoreError
from railc_hil.data.store_identity import APPLICATION_ID, MAGIC
from tests.descriptors import descriptor


def fingerprint(folder: Path) -> dict[str, str]:
    """Every file in the folder with a hash of its bytes: 'never modified' means this is unchanged."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def refused_untouched(path: Path, match: str) -> None:
    before = fingerprint(path.parent)
    with pytest.raises(StoreError, match=match):
        Store(path)
    assert fingerprint(path.parent) == before


def foreign_db(path: Path, wal: bool = False, app_id: int = 0) -> None:
    """Another program's database, with a ``runs`` table of its own."""
    db = sqlite3.connect(path)
    if wal:
        db.execute("PRAGMA journal_mode=WAL")
    db.execute("CREATE TABLE runs (id INTEGER PRIMARY KEY, distance_km REAL, shoes TEXT)")
    db.execute("INSERT INTO runs VALUES (1, 10.5, 'old')")
    if app_id:
        db.execute(f"PRAGMA application_id = {app_id}")
    db.commit()
    db.close()


def test_a_new_store_carries_our_application_id_and_version(tmp_path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        assert store.db.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
        assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == store.schema_version()
    header = (tmp_path / "s.sqlite").read_bytes()[:100]
    assert int.from_bytes(header[68:72], "big") == APPLICATION_ID


@pytest.mark.parametrize("wal", [False, True], ids=["rollback-journal", "wal"])
def test_someone_elses_database_with_a_runs_table_is_refused_untouched(tmp_path, wal) -> None:
    path = tmp_path / "theirs.sqlite"
    foreign_db(path, wal=wal)
    refused_untouched(path, r"tables \(runs\) are not those of a railc-hil store")


def test_a_database_of_another_application_id_is_refused_untouched(tmp_path) -> None:
    path = tmp_path / "theirs.sqlite"
    foreign_db(path, app_id=0x12345678)
    refused_untouched(path, "another application .application_id 0x12345678")


def test_our_tables_with_one_column_changed_are_not_ours(tmp_path) -> None:
    path = tmp_path / "lookalike.sqlite"
    db = sqlite3.connect(path)
    for statement in SCHEMA_V1:
        db.execute(statement.replace("law TEXT NOT NULL,\n    backend", "law TEXT,\n    backend", 1))
    db.execute("INSERT INTO schema_version VALUES (1)")
    db.commit()
    db.close()
    refused_untouched(path, "not those of a railc-hil store")


@pytest.mark.parametrize("version", [1, 2])
def test_our_stores_from_before_the_application_id_are_migrated_and_marked(tmp_path, version) -> None:
    path = tmp_path / "old.sqlite"
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")  # as railc-hil wrote them
    for statement in SCHEMA_V1 + sum((store_module.MIGRATIONS[v] for v in range(2, version + 1)), ()):
        db.execute(statement)
    db.execute("INSERT INTO schema_version VALUES (?)", (version,))
    db.execute("INSERT INTO runs (id, created_at, law, backend, n_axes, sample_time, n_samples, config_toml) VALUES"
               " (1, 'then', 'railc', 'sim', 3, 0.001, 10, '')")
    db.close()
    with Store(path) as store:
        assert store.schema_version() == SCHEMA_VERSION
        assert store.db.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
        assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert store.run_info(1).status == "interrupted"  # what became of it is unknown


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.binary(min_size=1, max_size=300), sqlite_magic=st.booleans())
def test_any_file_that_is_not_a_store_is_refused_untouched(tmp_path_factory, body, sqlite_magic) -> None:
    folder = tmp_path_factory.mktemp("junk")
    path = folder / "junk.sqlite"
    path.write_bytes((MAGIC + body) if sqlite_magic else body)
    refused_untouched(path, "store.path: .*(not an SQLite database|another application|not those of|unreadable|"
                            "cannot open read-only)")


def test_a_folder_or_a_path_under_a_file_is_named(tmp_path) -> None:
    with pytest.raises(StoreError, match="is a folder"):
        Store(tmp_path)
    (tmp_path / "f").write_text("x")
    with pytest.raises(StoreError, match=r"f is a file, not a folder"):
        Store(tmp_path / "f" / "sub" / "s.sqlite")
    assert (tmp_path / "f").read_text() == "x"


def test_a_store_another_process_holds_locked_is_a_clear_error(tmp_path) -> None:
    path = tmp_path / "s.sqlite"
    Store(path).close()
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        with pytest.raises(StoreError, match="busy: another process holds it locked"):
            Store(path)
    finally:
        holder.execute("ROLLBACK")
        holder.close()


# -- class 8: stale runs -----------------------------------------------------------------------

def new_run(store: Store) -> int:
    return store.create_run(descriptor("railc", "sim", 3, 0.001, 10), "")


def test_a_run_of_a_process_that_died_becomes_interrupted(tmp_path) -> None:
    path = tmp_path / "s.sqlite"
    Store(path).close()
    code = ("import sys; from railc_hil.data.store import Store; from tests.descriptors import descriptor;"
            " s = Store(sys.argv[1]); print(s.create_run(descriptor(), '')); import os; os._exit(0)")  # no status set
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True,
                          cwd=Path(__file__).resolve().parents[1])
    run_id = int(done.stdout)
    with Store(path) as store:
        info = store.run_info(run_id)
    assert info.status == "interrupted"
    assert "ended without closing the run" in info.reason and "pid" in info.reason


def test_a_run_of_a_live_process_is_left_running(tmp_path) -> None:
    path = tmp_path / "s.sqlite"
    with Store(path) as mine:
        run_id = new_run(mine)
        with Store(path) as other:  # another reader (runs, export, telemetry) opens it meanwhile
            assert other.run_info(run_id).status == "running"


@pytest.mark.parametrize("change", ["boot_id", "started"], ids=["after-a-reboot", "pid-reused"])
def test_a_pid_that_is_alive_but_not_the_owner_does_not_keep_a_run_running(tmp_path, change) -> None:
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        run_id = new_run(store)
        column, value = ("owner_boot_id", "another-boot") if change == "boot_id" else ("owner_started", -1)
        store.db.execute(f"UPDATE runs SET {column} = ? WHERE id = ?", (value, run_id))
    with Store(path) as store:
        assert store.run_info(run_id).status == "interrupted"


def test_the_owner_recorded_is_this_process() -> None:
    me = run_owner.current()
    assert me.pid == os.getpid() and not run_owner.is_gone(me)
    if me.boot_id is not None:
        assert run_owner.is_gone(run_owner.Owner(me.pid, me.boot_id, (me.started or 0) + 1))


def test_runs_lists_the_stale_run_as_interrupted(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    path = tmp_path / "var/railc-hil.sqlite"
    with Store(path) as store:
        run_id = new_run(store)
        store.db.execute("UPDATE runs SET owner_boot_id = 'gone' WHERE id = ?", (run_id,))
    done = subprocess.run([sys.executable, "-m", "railc_hil.app.cli", "runs", "--config", str(cfg)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    (line,) = [row for row in done.stdout.splitlines() if row.split()[:1] == [str(run_id)]]
    assert " interrupted " in line and "ended without closing the run" in line
