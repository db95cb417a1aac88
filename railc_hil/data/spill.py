"""The spill journal: passes that ran on the arm but could not be committed to the store.

A pass is expensive (minutes of a real arm, a disturbance that will not come again), so one that
the store cannot take (a full disk, a lock held past ``store.commit_patience``, an I/O error, a
damaged file) is written here instead, beside the store, and the run ends with exit status 5 (or
6 for damage). The next ``run``, ``daemon`` or ``store replay`` commits what is here before
anything else, once the store can take it; ``run --resume RUN`` then continues from the spilled
pass as from any committed one. Nothing is learned twice and nothing is lost.

    <store>.spill/
        run-R-pass-I.npz        one pass: its summary, its profile, its signals, the run's reason
        reserve-PID-TICKS       space set aside by a running process (its pid and start time)

A disk that is full for the store is full for a spill file too, so every process that runs passes
keeps a reserve of the size of one spill file (``posix_fallocate``: the blocks are really taken)
from before its first pass; a spill writes into the reserve's own blocks. Before each pass the
file system must also have room for the pass's commit (``make_room``); if not, no pass starts.

The spill file is an NPZ (``numpy.savez``, no pickle): ``meta`` (0-d str, JSON: format, the run's
id and creation time, the pass, the signal retention, the reason the store refused it, the
profile's gains), ``summary`` (0-d str, the summary as the store keeps it), ``feedforward`` (the
profile learned from the pass, if it completed) and ``signal_<name>`` (its full-rate signals).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from railc_hil.data import run_owner
from railc_hil.data.metrics import IterationSummary
from railc_hil.data.run_owner import Owner
from railc_hil.data.states import RunStatus
from railc_hil.data.store import SIGNAL_NAMES, Store, StoredProfile
from railc_hil.data.store_errors import StoreDamaged, StoreError, StoreUnwritable

log = logging.getLogger(__name__)

FORMAT = "railc-hil-spill/1"
MB = 1e6
ROW_BYTES = 64 * 1024  # a pass's summary, its rows and b-tree pages, and a zip's headers: generous
COMMIT_FACTOR = 2  # a commit can need its size twice: in the WAL, and again as the file grows at checkpoint
MARGIN = 1024 * 1024  # bytes kept free beyond that, for the run's status and SQLite's own pages
_SPILLED = re.compile(r"run-(\d+)-pass-(\d+)\.npz\Z")
_RESERVE = re.compile(r"reserve-(\d+)-(\d+)\Z")


def pass_bytes(n_samples: int, n_axes: int, keeps_signals: bool) -> int:
    """What one pass writes to the store (and to a spill file): its profile, its signals if they
    are kept, and its summary; float64 arrays of (samples, axes)."""
    arrays = 1 + (len(SIGNAL_NAMES) if keeps_signals else 0)
    return n_samples * n_axes * 8 * arrays + ROW_BYTES


@dataclass(frozen=True)
class Spilled:
    """One spill file, read back."""

    path: Path
    run_id: int
    run_created: str
    summary: IterationSummary
    profile: StoredProfile | None
    signals: dict[str, np.ndarray]
    signal_retention: int | None
    reason: str


class SpillJournal:
    """The spill journal of the store at ``store_path`` (its folder is made when first needed);
    ``with`` it around a run, so that the run's reserve is released at its end."""

    def __init__(self, store_path: Path) -> None:
        self.store_path = Path(store_path)
        self.folder = self.store_path.with_name(self.store_path.name + ".spill")
        me = run_owner.current()
        self.reserve = self.folder / f"reserve-{me.pid}-{me.started or 0}"

    def __enter__(self) -> SpillJournal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def pending(self) -> list[Path]:
        """The spill files waiting to be committed, in the order they were made (run, pass)."""
        if not self.folder.is_dir():
            return []
        found = [(tuple(map(int, m.groups())), p) for p in self.folder.iterdir() if (m := _SPILLED.match(p.name))]
        return [p for _, p in sorted(found)]

    # -- before a pass -----------------------------------------------------------------------

    def make_room(self, one_pass: int) -> None:
        """Set aside a spill file's space, then make sure the store's file system has room for a
        pass's commit beside it; StoreUnwritable (exit 5) before the pass starts if not."""
        spill_size = one_pass + ROW_BYTES
        try:
            self.folder.mkdir(exist_ok=True)
            fd = os.open(self.reserve, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                if os.fstat(fd).st_size < spill_size:
                    os.posix_fallocate(fd, 0, spill_size)
            finally:
                os.close(fd)
        except OSError as exc:
            with contextlib.suppress(OSError):
                self.reserve.unlink()
            raise self._no_room(one_pass, f"not even the {spill_size / MB:.2f} MB a spill file is kept for "
                                          f"({exc.strerror})") from exc
        stat = os.statvfs(self.folder)
        free = stat.f_bavail * stat.f_frsize
        needed = COMMIT_FACTOR * one_pass + MARGIN
        if free < needed:
            raise self._no_room(one_pass, f"{free / MB:.2f} MB free, a pass's commit may need {needed / MB:.2f} MB")

    def _no_room(self, one_pass: int, why: str) -> StoreUnwritable:
        return StoreUnwritable(f"{self.store_path}: too little room for the next pass ({why}; a pass writes "
                               f"{one_pass / MB:.2f} MB): no pass was started; make room, then run again "
                               "(`railc-hil run --resume RUN` continues a run)")

    def release(self) -> None:
        """The run is over: its reserve goes, and the folder too if nothing is spilled in it."""
        with contextlib.suppress(OSError):
            self.reserve.unlink()
        with contextlib.suppress(OSError):
            self.folder.rmdir()  # only if empty

    def drop_stale_reserves(self) -> None:
        """Reserves of processes that are gone (killed before they released theirs)."""
        if not self.folder.is_dir():
            return
        boot = run_owner.current().boot_id
        for path in self.folder.iterdir():
            m = _RESERVE.match(path.name)
            if m and path != self.reserve and run_owner.is_gone(Owner(int(m[1]), boot, int(m[2]))):
                with contextlib.suppress(OSError):
                    path.unlink()

    # -- a pass the store would not take ----------------------------------------------------

    def keep(self, run_id: int, run_created: str, summary: IterationSummary, profile: StoredProfile | None,
             signals: Mapping[str, np.ndarray] | None, signal_retention: int | None,
             refused: StoreError) -> StoreError:
        """Spill the pass the store refused; the error to end the run with, naming the file (or,
        if even the spill failed, saying that the summary is in the log)."""
        reason = f"the store could not be written: {refused}"
        where = f"pass {summary.iteration} of run {run_id}"
        try:
            path = self._write(run_id, run_created, summary, profile, signals or {}, signal_retention, reason)
        except OSError as exc:
            try:  # the signals are the bulk; the summary and the profile are what --resume needs
                path = self._write(run_id, run_created, summary, profile, {}, signal_retention, reason)
                log.error("%s: spilled without its signals (%s)", where, exc.strerror)
            except OSError as again:
                with contextlib.suppress(OSError):
                    self._final(run_id, summary.iteration, ".partial").unlink()
                log.error("%s could not be committed nor spilled (%s); its summary: %s", where, again.strerror,
                          json.dumps(summary.to_json()))
                return type(refused)(f"{refused}; {where} could not be spilled either ({again.strerror}): its "
                                     "summary is in the log", *_code(refused))
        log.error("%s: %s; spilled to %s", where, refused, path)
        return type(refused)(f"{refused}; {where} ran and is kept in {path}: make room (or `railc-hil store check`), "
                             "then `railc-hil run`, `daemon` or `store replay` commits it first", *_code(refused))

    def _write(self, run_id: int, run_created: str, summary: IterationSummary, profile: StoredProfile | None,
               signals: Mapping[str, np.ndarray], signal_retention: int | None, reason: str) -> Path:
        meta = {"format": FORMAT, "run_id": run_id, "run_created": run_created, "iteration": summary.iteration,
                "signal_retention": signal_retention, "reason": reason}
        arrays = {"summary": np.array(json.dumps(summary.to_json()))}
        if profile is not None:
            meta |= {"kp": list(profile.kp), "kd": list(profile.kd), "sample_time": profile.sample_time,
                     "learning_gain": profile.learning_gain}
            arrays["feedforward"] = np.ascontiguousarray(profile.feedforward, dtype=np.float64)
        arrays |= {f"signal_{name}": np.ascontiguousarray(a) for name, a in signals.items()}
        arrays["meta"] = np.array(json.dumps(meta))
        final, partial = self._final(run_id, summary.iteration), self._final(run_id, summary.iteration, ".partial")
        self.folder.mkdir(exist_ok=True)
        if not partial.exists() and self.reserve.exists():
            os.replace(self.reserve, partial)  # the reserve's blocks become the spill file's
        # over the blocks already there (the reserve's, or a first try's that did not fit): a failed
        # try leaves them to the next, smaller one (keep() removes them if that fails too)
        with open(partial, "r+b" if partial.exists() else "wb") as f:
            np.savez(f, **arrays)
            f.truncate()
            f.flush()
            os.fsync(f.fileno())
        os.replace(partial, final)
        with contextlib.suppress(OSError):
            fd = os.open(self.folder, os.O_RDONLY)
            os.fsync(fd)
            os.close(fd)
        return final

    def _final(self, run_id: int, iteration: int, suffix: str = "") -> Path:
        return self.folder / f"run-{run_id}-pass-{iteration}.npz{suffix}"

    # -- committing what was spilled ----------------------------------------------------------

    def replay(self, store: Store) -> list[str]:
        """Commit every pending spill file into ``store`` (the pass, then its run's status),
        removing each once it is in; what was done, one line each. A file the store cannot take
        yet stays, and StoreUnwritable says so; a file that cannot be read or belongs to a run this
        store does not hold stays too, and StoreError / StoreDamaged names it."""
        done = []
        self.drop_stale_reserves()
        for path in self.pending():
            spilled = read_spilled(path)
            run = store.run_info(spilled.run_id) if _has_run(store, spilled.run_id) else None
            if run is None or run.created_at != spilled.run_created:
                raise StoreError(f"{path}: a pass of run {spilled.run_id} created {spilled.run_created}, which "
                                 f"{store.path} does not hold; move the file away to go on")
            i = spilled.summary.iteration
            try:
                if i not in _iterations(store, spilled.run_id):
                    store.commit_iteration(spilled.run_id, spilled.summary, spilled.profile, spilled.signals or None,
                                           spilled.signal_retention)
                if run.status in (RunStatus.RUNNING, RunStatus.INTERRUPTED):  # its process never recorded the end
                    store.set_run_status(spilled.run_id, RunStatus.ABORTED,
                                         f"{spilled.reason} (pass {i} was spilled, and committed later)")
            except StoreUnwritable as exc:
                raise StoreUnwritable(f"{exc}; {len(self.pending())} spilled passes wait in {self.folder} to be "
                                      "committed first: make room, then run again or `railc-hil store replay`",
                                      exc.code) from exc
            path.unlink()
            done.append(f"committed pass {i} of run {spilled.run_id} from {path}")
        with contextlib.suppress(OSError):
            if not any(self.folder.iterdir()):
                self.folder.rmdir()
        return done


def _code(exc: StoreError) -> tuple[int, ...]:
    return (exc.code,) if isinstance(exc, StoreUnwritable) else ()


def _has_run(store: Store, run_id: int) -> bool:
    return store.db.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone() is not None


def _iterations(store: Store, run_id: int) -> set[int]:
    return {r[0] for r in store.db.execute("SELECT iteration FROM iterations WHERE run_id = ?", (run_id,))}


def read_spilled(path: Path) -> Spilled:
    """A spill file, checked; StoreDamaged naming it if it cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            meta = json.loads(str(npz["meta"]))
            if meta.get("format") != FORMAT:
                raise ValueError(f"format {meta.get('format')!r}, expected {FORMAT!r}")
            summary = IterationSummary(**json.loads(str(npz["summary"])))
            profile = None
            if "feedforward" in npz.files:
                profile = StoredProfile(int(meta["run_id"]), summary.iteration, tuple(meta["kp"]), tuple(meta["kd"]),
                                        float(meta["sample_time"]), npz["feedforward"], meta["learning_gain"])
            signals = {name[len("signal_"):]: npz[name] for name in npz.files if name.startswith("signal_")}
            return Spilled(path, int(meta["run_id"]), str(meta["run_created"]), summary, profile, signals,
                           meta["signal_retention"], str(meta["reason"]))
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise StoreDamaged(f"{path}: a spill file that cannot be read ({type(exc).__name__}: {exc}); move it away "
                           "to go on (the pass it held is lost)") from exc

