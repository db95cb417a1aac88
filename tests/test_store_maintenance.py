"""`railc-hil store prune` / `vacuum`, and the daemon's bounded signal retention."""

from __future__ import annotations

import numpy as np
import pytest

from railc_hil.app.config import parse_config
from railc_hil.app.daemon import DAEMON_SIGNAL_RETENTION, bounded_retention
from railc_hil.data.store import SIGNAL_NAMES, Store, StoredProfile, StoreError
from railc_hil.data.store_maintenance import file_size, prune, vacuum
from tests.descriptors import descriptor
from tests.test_cli import railc
from tests.test_export import NAX, TS, summary

N = 2000  # samples per pass: 48 kB per signal, so sizes are visible


def fill(store: Store, passes: int, aborted: tuple[int, ...] = ()) -> int:
    rng = np.random.default_rng(passes)
    run = store.create_run(descriptor("railc", "sim", NAX, TS, N), "")
    for i in range(passes):
        status = "aborted" if i in aborted else "completed"
        profile = None if i in aborted else StoredProfile(run, i, (30.0,) * 3, (30.0,) * 3, TS, rng.normal(size=(N, 3)))
        store.commit_iteration(run, summary(i, status, "x" if i in aborted else None), profile,
                               {name: rng.normal(size=(N, NAX)) for name in SIGNAL_NAMES})
    return run


def test_prune_keeps_the_newest_of_each_run_and_every_summary(tmp_path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        a, b = fill(store, 6, aborted=(5,)), fill(store, 3)
        newest = store.last_completed(a)
        dry = prune(store, 2, 1, dry_run=True)
        assert store.signal_iterations(a) == list(range(6))  # a dry run deletes nothing
        done = prune(store, 2, 1)
        assert done == dry
        assert (done.signal_passes, done.profiles) == (4 + 1, 4 + 2)  # a: 0..3 and 0..3; b: 0 and 0, 1
        assert done.signal_bytes == 5 * len(SIGNAL_NAMES) * N * NAX * 8 and done.profile_bytes == 6 * N * NAX * 8
        assert store.signal_iterations(a) == [4, 5] and store.signal_iterations(b) == [1, 2]
        assert [p.iteration for p in store.profiles(a)] == [4] and [p.iteration for p in store.profiles(b)] == [2]
        assert len(store.summaries(a)) == 6 and len(store.summaries(b)) == 3
        resumed = store.last_completed(a)  # --resume still continues from the same profile
        assert resumed.iteration == newest.iteration == 4
        assert resumed.feedforward.tobytes() == newest.feedforward.tobytes()
        assert prune(store, 2, 1) == type(done)(0, 0, 0, 0)  # nothing left to do
        with pytest.raises(StoreError, match="keep_profiles must be >= 1"):
            prune(store, None, 0)


def test_vacuum_gives_the_space_back(tmp_path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        fill(store, 8)
        prune(store, 0, 1)
        pruned = file_size(store)  # deleting leaves free pages: the file does not shrink by itself
        before, after = vacuum(store)
        assert before == pruned and after == file_size(store)
        assert after < before / 4, (before, after)
        assert store.integrity_check() == "ok"


def test_the_daemon_bounds_signals_unless_the_config_says(short_config_text) -> None:
    unset = parse_config(short_config_text)
    assert unset.store.signal_retention is None
    assert bounded_retention(unset).store.signal_retention == DAEMON_SIGNAL_RETENTION == 100
    explicit = parse_config(short_config_text.replace("[store]", "[store]\nsignal_retention = 7"))
    assert bounded_retention(explicit) is explicit


def test_the_commands(tmp_path, short_config_text) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_config_text)
    missing = railc("store", "prune", "--config", str(cfg), cwd=tmp_path)
    assert missing.returncode == 2 and "no store here" in missing.stderr and not (tmp_path / "var").exists()
    with Store(tmp_path / "var" / "railc-hil.sqlite") as store:
        fill(store, 4)
        running = fill(store, 2)
        store.set_run_status(1, "completed")
    pruned = railc("store", "prune", "--config", str(cfg), "--keep-signals", "1", cwd=tmp_path)
    assert pruned.returncode == 0, pruned.stderr
    assert "deleted the signals of 4 passes (1.2 MB) and 0 profiles (0.0 MB)" in pruned.stdout
    refused = railc("store", "vacuum", "--config", str(cfg), cwd=tmp_path)
    assert refused.returncode == 2 and f"run {running} is marked running" in refused.stderr
    forced = railc("store", "vacuum", "--config", str(cfg), "--force", cwd=tmp_path)
    assert forced.returncode == 0 and " MB -> " in forced.stdout
