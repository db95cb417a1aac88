"""The store's faults, driven for real (issue 25, classes 1-3): a disk that fills at every commit
point, another process's write lock held 1, 8 and 60 s during a run, and 100 stores with random
page damage (and damaged text) through every store command.

    .venv/bin/python bench/bench_store_faults.py [--stores 100] [--seed 25]   (as root: it mounts tmpfs)

Nothing is simulated: the disk is a tmpfs of its own, really full (ENOSPC from the kernel); the
lock is another process's ``BEGIN EXCLUSIVE``; the damage is bytes overwritten in the file. Each
case runs the real commands (``railc_hil.app.cli.main``, what the ``railc-hil`` script calls) in a
child process of its own, which a witness wraps: it notes every pass that starts on the arm (the
loop's ``run_pass``), and fills the disk or takes the lock at the moment the case asks for.

Counted, per class (targets 0, 0, 0):
- tracebacks: an exception that escaped ``main`` or a status of 1, or a child that died;
- hangs: a command that did not end within HANG s (the commit patience is bounded, so every
  command ends well before), or a child killed by the parent's own limit;
- lost passes: passes that started and are neither in the store nor in its spill journal after
  the command (a pass whose summary only reached the log is counted apart, as the issue allows).
Also checked and counted as "wrong": a damaged store's message that is not one line naming
`store check`, a run on a store failing quick_check that moved the arm, a spill that the next
`run --resume` did not commit first.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.store_rig import fill, tmpfs  # noqa: E402

HANG = 150.0  # s: the longest a command may take here (a 30 s patience for a lock, passes of 0.5 s)
PASSES = 4
PAGE = 4096
DURATION = 0.5  # s per pass, 500 samples at 1 ms
LOCKER = """
import sqlite3, sys, time
db = sqlite3.connect(sys.argv[1], isolation_level=None, timeout=30)
db.execute("BEGIN EXCLUSIVE")
print("locked", flush=True)
time.sleep(float(sys.argv[2]))
db.execute("ROLLBACK")
"""


# -- the child: commands in one process, with the witness -------------------------------------


class Hung(BaseException):
    """A command ran past HANG s (BaseException: no command's error handling takes it)."""


def child(spec: dict) -> None:
    """Run ``spec["commands"]`` one after another through ``main``; one JSON line per command on
    stdout: status, its stderr, the passes that started, the runs it created, what escaped."""
    import railc_hil.runtime.session as session_module
    from railc_hil.app.cli import main
    from railc_hil.data.store import Store

    ran: list[int] = []
    created: list[int] = []
    real_run_pass, real_create = session_module.run_pass, Store.create_run
    real_commit = session_module.Recorder.commit
    lockers: list[subprocess.Popen] = []

    def at(moment: str, iteration: int) -> None:
        for fault in spec.get("faults", []):
            if fault["when"] == moment and fault["pass"] == iteration:
                if fault["kind"] == "fill":
                    fill(Path(fault["folder"]), fault["leave"])
                else:  # another process takes the write lock and holds it
                    locker = subprocess.Popen([sys.executable, "-c", LOCKER, fault["store"], str(fault["seconds"])],
                                              stdout=subprocess.PIPE, text=True)
                    assert locker.stdout.readline().strip() == "locked"
                    lockers.append(locker)

    def run_pass(axes, law, *rest, **named):
        ran.append(law.iteration)
        at("pass", law.iteration)
        return real_run_pass(axes, law, *rest, **named)

    def create_run(self, *a, **k):
        run_id = real_create(self, *a, **k)
        created.append(run_id)
        return run_id

    def commit(self, summary, *a, **k):
        real_commit(self, summary, *a, **k)
        at("committed", summary.iteration)

    session_module.run_pass, Store.create_run, session_module.Recorder.commit = run_pass, create_run, commit

    def hung(*_: object) -> None:
        raise Hung()

    signal.signal(signal.SIGALRM, hung)
    out = os.dup(1)
    for argv in spec["commands"]:
        ran.clear()
        created.clear()
        with tempfile.TemporaryFile("w+") as err:
            escaped, started = None, time.monotonic()
            sys.stdout.flush()
            sys.stderr.flush()
            saved = os.dup(2), os.dup(1)
            os.dup2(err.fileno(), 2)
            os.dup2(err.fileno(), 1)
            try:
                signal.setitimer(signal.ITIMER_REAL, HANG)
                code = main(argv)
            except Hung:
                code, escaped = None, "hang"
            except BaseException:  # a traceback: what the user would have seen
                traceback.print_exc()
                code, escaped = 1, "traceback"
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
                sys.stdout.flush()
                sys.stderr.flush()
                os.dup2(saved[0], 2)
                os.dup2(saved[1], 1)
                for fd in saved:
                    os.close(fd)
            err.seek(0)
            text = err.read()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a session's handlers outlive it (issue 23.7)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.write(out, (json.dumps({"argv": argv, "code": code, "escaped": escaped, "stderr": text, "ran": list(ran),
                                   "created": list(created), "seconds": time.monotonic() - started}) + "\n").encode())
    for locker in lockers:
        locker.wait()


def in_child(spec: dict, limit: float) -> list[dict]:
    """The child's results, one per command; a child that dies or outlives ``limit`` is one
    result saying so."""
    try:
        done = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True,
                              text=True, timeout=limit, cwd=spec.get("cwd"))
    except subprocess.TimeoutExpired:
        return [{"argv": ["child:", *spec["commands"][0]], "code": None, "escaped": "hang", "stderr": "", "ran": [],
                 "created": []}]
    results = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or len(results) != len(spec["commands"]):
        results.append({"argv": ["child:", *spec["commands"][0]], "code": done.returncode, "escaped": "traceback",
                        "stderr": done.stderr[-2000:], "ran": [], "created": []})
    return results


# -- what the parent checks ---------------------------------------------------------------------


class Tally:
    """Counts per class, and the first few cases of each kind of failure, to read."""

    def __init__(self) -> None:
        self.counts: dict[str, Counter] = {}
        self.examples: list[str] = []

    def add(self, klass: str, what: str, n: int = 1, example: str | None = None) -> None:
        self.counts.setdefault(klass, Counter())[what] += n
        if example is not None and n and len(self.examples) < 30:
            self.examples.append(f"[{klass}] {what}: {example}")


def judge(tally: Tally, klass: str, result: dict, store: Path) -> None:
    """Tracebacks, hangs and lost passes of one command against the store and its spill journal."""
    tally.add(klass, "commands")
    label = " ".join(result["argv"][:3])
    if result["escaped"] == "hang":
        tally.add(klass, "hangs", example=label)
        return
    if result["escaped"] == "traceback" or result["code"] == 1 or "Traceback (most recent" in result["stderr"]:
        tally.add(klass, "tracebacks", example=f"{label}: {result['stderr'][-600:]}")
    tally.add(klass, f"exit {result['code']}")
    for cause, words in UNWRITABLE_ENDINGS.items():
        if result["code"] == 5 and words in result["stderr"]:
            tally.add(klass, cause)
    if not result["ran"]:
        return
    tally.add(klass, "passes that ran", len(result["ran"]))
    run_id = result["created"][-1] if result["created"] else None
    kept = stored(store, run_id) | spilled(store, run_id)
    lost = [i for i in result["ran"] if i not in kept]
    in_log = "could not be committed nor spilled" in result["stderr"]
    tally.add(klass, "passes only in the log" if in_log else "lost passes", len(lost),
              example=f"{label}: run {run_id} passes {lost}: {result['stderr'][-400:]}")
    tally.add(klass, "passes spilled", len(spilled(store, run_id)))


def stored(store: Path, run_id: int | None) -> set[int]:
    """The passes of the run in the store, read as SQLite reads them (empty if it cannot be read)."""
    if run_id is None:
        return set()
    try:
        db = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
        try:
            return {r[0] for r in db.execute("SELECT iteration FROM iterations WHERE run_id = ?", (run_id,))}
        finally:
            db.close()
    except sqlite3.Error:
        return set()


def spilled(store: Path, run_id: int | None) -> set[int]:
    """The passes of the run in the spill journal, each file read back whole."""
    from railc_hil.data.spill import SpillJournal, read_spilled
    from railc_hil.data.store import StoreError

    found = set()
    for path in SpillJournal(store).pending():
        try:
            one = read_spilled(path)
        except StoreError:
            continue
        if one.run_id == run_id:
            found.add(one.summary.iteration)
    return found


def config_text(store: Path, extra: str = "", plots: Path | None = None) -> str:
    """configs/sim.toml with 0.5 s passes, its store at ``store``."""
    text = (ROOT / "configs" / "sim.toml").read_text()
    text = text.replace("duration = 6.283185307179586", f"duration = {DURATION}")
    text = text.replace('path = "../var/railc-hil.sqlite"', f'path = "{store}"' + extra)
    plots_line = f'plots_dir = "{plots}"' if plots is not None else "plots = false"
    text = text.replace('plots_dir = "../var/plots"', plots_line)
    assert f'path = "{store}"' in text and plots_line in text
    return text


def write_config(folder: Path, store: Path, extra: str = "", plots: Path | None = None) -> Path:
    cfg = folder / "c.toml"
    cfg.write_text(config_text(store, extra, plots))
    return cfg


def run_argv(cfg: Path, *more: str) -> list[str]:
    return ["run", "--config", str(cfg), "-q", "--iterations", str(PASSES), *more]


UNWRITABLE_ENDINGS = {  # how an exit 5 ended, by the words of its message
    "exit 5: a pass spilled": "ran and is kept in",
    "exit 5: no room, no pass started": "too little room for the next pass",
    "exit 5: store not created": "cannot be created",
    "exit 5: spill waits, nothing moved": "spilled passes wait in",
}


# -- class 1: a full disk at every commit point ------------------------------------------------


def disk_full(tally: Tally, work: Path) -> None:
    """The disk fills as pass k starts (so its commit meets it) or right after pass k's commit
    (the next pass's room check, or the run's final status), leaving 0 B to 512 kB; or it is full
    before the run (creating the store, recording the run). Each case then frees the disk and
    runs `run --resume`, which must commit the spill first."""
    cases = [("pass", k, leave) for k in range(PASSES) for leave in (0, 16_384, 131_072, 524_288)]
    cases += [("committed", k, leave) for k in range(PASSES) for leave in (0, 16_384)]
    cases += [("before", "new store", leave) for leave in (0, 49_152)]
    cases += [("before", "store exists", leave) for leave in (0, 49_152)]
    for n, (when, at, leave) in enumerate(cases):
        with tmpfs(work / f"disk{n}", "8m") as disk:
            store = disk / "s.sqlite"
            cfg = write_config(work, store, "\ncommit_patience = 2.0")
            faults = []
            if when == "before":
                if at == "store exists":
                    in_child({"commands": [["run", "--config", str(cfg), "-q", "--iterations", "1"]]}, HANG)
                fill(disk, leave)
            else:
                faults = [{"kind": "fill", "when": when, "pass": at, "folder": str(disk), "leave": leave}]
            (result,) = in_child({"commands": [run_argv(cfg)], "faults": faults}, HANG + 30)[:1]
            judge(tally, "disk full", result, store)
            if result["code"] not in (0, 5):
                tally.add("disk full", "wrong", example=f"{when} {at} leave {leave}: exit {result['code']}")
            (disk / "filler").unlink(missing_ok=True)
            waiting = spilled(store, result["created"][-1] if result["created"] else None)
            if not result["created"]:
                if result["ran"]:
                    tally.add("disk full", "wrong", example=f"{when} {at}: passes ran without a run")
                continue
            run_id = result["created"][-1]
            resume = ["--resume", str(run_id)] if waiting or stored(store, run_id) else []  # else: a new run
            (again,) = in_child({"commands": [run_argv(cfg, *resume)]}, HANG + 30)[:1]
            judge(tally, "disk full (resume)", again, store)
            if waiting and not waiting <= stored(store, run_id):
                tally.add("disk full", "wrong", example=f"{when} {at}: spill of passes {waiting} not committed")
            if waiting and again["ran"] and again["ran"][0] != max(waiting) + 1:
                tally.add("disk full", "wrong", example=f"{when} {at}: resume started at {again['ran'][0]}")
            tally.add("disk full", "spills committed by the next run", len(waiting & stored(store, run_id)))


# -- class 2: another process holds the write lock ---------------------------------------------


def locks(tally: Tally, work: Path) -> None:
    """A BEGIN EXCLUSIVE of another process, taken as pass 1 starts and held 1, 8 or 60 s (the
    commit patience is the default 30 s): the first two commits wait, the third spills (exit 5);
    the next `run --resume` commits the spill first."""
    for seconds in (1, 8, 60):
        folder = work / f"lock{seconds}"
        folder.mkdir()
        store = folder / "s.sqlite"
        cfg = write_config(folder, store)
        faults = [{"kind": "lock", "when": "pass", "pass": 1, "store": str(store), "seconds": seconds}]
        (result,) = in_child({"commands": [run_argv(cfg)], "faults": faults}, HANG + 90)[:1]
        judge(tally, f"lock {seconds} s", result, store)
        tally.add(f"lock {seconds} s", f"run took {result.get('seconds', float('nan')):.0f} s")
        expected = 0 if seconds < 30 else 5
        if result["code"] != expected:
            tally.add(f"lock {seconds} s", "wrong", example=f"exit {result['code']}, expected {expected}: "
                                                            f"{result['stderr'][-300:]}")
        if result["created"] and spilled(store, result["created"][-1]):
            run_id = result["created"][-1]
            waiting = spilled(store, run_id)
            (again,) = in_child({"commands": [run_argv(cfg, "--resume", str(run_id))]}, HANG)[:1]
            judge(tally, f"lock {seconds} s (resume)", again, store)
            if not waiting <= stored(store, run_id):
                tally.add(f"lock {seconds} s", "wrong", example=f"spill {waiting} not committed by the resume")


# -- class 3: damaged stores through every store command ---------------------------------------


def template_store(work: Path) -> tuple[Path, str]:
    """Two runs (the second resumes the first), three passes each, every signal kept."""
    folder = work / "template"
    folder.mkdir()
    store = folder / "s.sqlite"
    cfg = write_config(folder, store)
    results = in_child({"commands": [["run", "--config", str(cfg), "-q", "--iterations", "3"],
                                     ["run", "--config", str(cfg), "-q", "--iterations", "6", "--resume", "1"]]}, HANG)
    assert [r["code"] for r in results] == [0, 0], results
    return store, cfg.read_text()


def damage(store: Path, rng, case: int) -> str:
    """Overwrite part of the file (what was done, to read): mostly a random page at a random
    place, some cases text that is not UTF-8 in a config or a pass summary."""
    if case % 20 == 7:
        db = sqlite3.connect(store)
        table, column, where = (("runs", "config_toml", "id = 1") if case % 40 == 7 else
                                ("iterations", "summary_json", "run_id = 2 AND iteration = 4"))
        text = db.execute(f"SELECT {column} FROM {table} WHERE {where}").fetchone()[0].encode()
        broken = text[:40] + b"\xff\xfe" + text[42:]
        db.execute(f"UPDATE {table} SET {column} = CAST(? AS TEXT) WHERE {where}", (broken,))
        db.commit()
        db.close()
        return f"{table}.{column} not UTF-8"
    pages = store.stat().st_size // PAGE
    page = int(rng.integers(0, pages))
    at = int(rng.integers(0, PAGE))
    length = int(rng.integers(1, PAGE + 1))
    kind = ("random", "zeros", "ones")[int(rng.integers(0, 3))]
    data = {"random": rng.bytes(length), "zeros": b"\0" * length, "ones": b"\xff" * length}[kind]
    data = data[:max(1, min(length, store.stat().st_size - page * PAGE - at))]
    with open(store, "r+b") as f:
        f.seek(page * PAGE + at)
        f.write(data)
    return f"page {page + 1} at {at}: {len(data)} {kind} bytes"


def damaged_stores(tally: Tally, work: Path, stores: int, seed: int) -> None:
    import numpy as np

    from railc_hil.app.exit_codes import ExitCode

    template, text = template_store(work)
    rng = np.random.default_rng(seed)
    for case in range(stores):
        folder = work / "damaged"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        store = folder / "s.sqlite"
        shutil.copy(template, store)
        what = damage(store, rng, case)
        cfg = folder / "c.toml"
        cfg.write_text(text.replace(str(template), str(store)).replace("plots = false",
                                                                           f'plots_dir = "{folder / "plots"}"'))
        c = ["--config", str(cfg)]
        commands = [["runs", *c], ["runs", "--json", *c], ["plot", "2", "--passes", "3", *c],
                    ["export", "1", "-o", str(folder / "r1.npz"), "-q", *c],
                    ["export", "2", "--format", "csv", "-o", str(folder / "r2"), "-q", *c],
                    ["store", "check", *c], ["store", "recover", "-o", str(folder / "new.sqlite"), *c],
                    ["run", "--resume", "2", "--iterations", "8", "-q", "--wait-for-plots", *c],
                    ["run", "--iterations", "2", "-q", "--wait-for-plots", *c]]
        checked = None
        for argv, result in zip(commands, in_child({"commands": commands, "cwd": str(folder)}, HANG * 3)):
            judge(tally, "damaged store", result, store)
            errors = [line for line in result["stderr"].splitlines() if line.startswith("error:")]
            if argv[:2] == ["store", "check"]:
                checked = result["code"]
            elif result["code"] == ExitCode.DAMAGED and not (len(errors) == 1 and "store check" in errors[0]):
                tally.add("damaged store", "wrong", example=f"{what}: {' '.join(argv[:2])}: {result['stderr'][-400:]}")
            if argv[0] == "run" and result["code"] == ExitCode.DAMAGED and "quick_check" in result["stderr"] and \
                    result["ran"]:
                tally.add("damaged store", "wrong", example=f"{what}: {argv[:3]} moved the arm on a damaged store")
            if result["code"] == ExitCode.DAMAGED and checked == 0:
                tally.add("damaged store", "met damage that store check did not find",
                          example=f"{what}: {' '.join(argv[:2])}: {errors[:1]}")
        tally.add("damaged store", "stores")
        tally.add("damaged store", f"store check exit {checked}")


def report(tally: Tally, took: float) -> None:
    print(f"store fault benchmark ({took:.0f} s)")
    print(f"{'class':<22} {'commands':>8} {'tracebacks':>10} {'hangs':>6} {'lost':>5} {'ran':>5} {'spilled':>7}  "
          "exits, other")
    main_keys = {"commands", "tracebacks", "hangs", "lost passes", "passes that ran", "passes spilled"}
    for klass, c in tally.counts.items():
        other = ", ".join(f"{k} {v}" if not k.startswith("run took") else k for k, v in sorted(c.items())
                          if k not in main_keys)
        print(f"{klass:<22} {c['commands']:>8} {c['tracebacks']:>10} {c['hangs']:>6} {c['lost passes']:>5} "
              f"{c['passes that ran']:>5} {c['passes spilled']:>7}  {other}")
    total = Counter()
    for c in tally.counts.values():
        total.update(c)
    print(f"{'all':<22} {total['commands']:>8} {total['tracebacks']:>10} {total['hangs']:>6} {total['lost passes']:>5}"
          f" {total['passes that ran']:>5} {total['passes spilled']:>7}  wrong {total['wrong']}, passes only in the "
          f"log {total['passes only in the log']}")
    for line in tally.examples:
        print("  " + " ".join(line.split())[:700])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stores", type=int, default=100, help="damaged stores (default 100)")
    parser.add_argument("--seed", type=int, default=25)
    parser.add_argument("--only", choices=("disk", "locks", "damage"), action="append",
                        help="only these classes (default: all)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        child(json.loads(args.child))
        return
    if os.geteuid() != 0:
        sys.exit("bench_store_faults: needs root (it mounts small tmpfs file systems for the full disks)")
    only = set(args.only or ("disk", "locks", "damage"))
    tally, started = Tally(), time.monotonic()
    with tempfile.TemporaryDirectory(prefix="store-faults-") as tmp:
        work = Path(tmp)
        if "disk" in only:
            disk_full(tally, work)
        if "locks" in only:
            locks(tally, work)
        if "damage" in only:
            damaged_stores(tally, work, args.stores, args.seed)
    report(tally, time.monotonic() - started)


if __name__ == "__main__":
    main()
