"""Fuzz benchmark of issue 12: hostile inputs of each class through the CLI, in process
(railc_hil.app.cli.main with argv, SystemExit caught), counting per class the inputs tried,
the exit statuses and the tracebacks (an exception that escaped main), plus what the class
itself promises (files left untouched, runs closed, nothing stored). Also measures what one
sample of one axis costs in memory, the number the size budget of railc_hil/app/limits_check.py
rests on.

    .venv/bin/python bench/bench_fuzz.py [--seed S] [--scale K]

Prints one line per class and exits 1 if any input gave a traceback or broke a promise.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import random
import resource
import sqlite3
import sys
import tempfile
import threading
import time
import traceback
import tracemalloc
import zipfile
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railc_hil.app import limits_check  # noqa: E402
from railc_hil.app.assemble import make_law, make_reference, make_session  # noqa: E402
from railc_hil.app.cli import main  # noqa: E402
from railc_hil.app.config import parse_config  # noqa: E402
from railc_hil.app.exit_codes import ExitCode  # noqa: E402
from railc_hil.data.profile_file import write_profile  # noqa: E402
from railc_hil.data.store import Store, StoredProfile  # noqa: E402
from tests.descriptors import descriptor  # noqa: E402

# the shipped file keeps its store in the checkout's var/ ("../var/" from configs/); copies keep theirs beside them
BASE = (ROOT / "configs/sim.toml").read_text().replace('"../var/', '"var/') \
    .replace("duration = 6.283185307179586", "duration = 0.05").replace('plots_dir = "var/plots"', "plots = false")
TS, N = 0.001, 50


class Tally:
    def __init__(self, name: str) -> None:
        self.name, self.codes, self.tracebacks, self.broken, self.tried = name, Counter(), [], [], 0
        self.t0 = time.perf_counter()

    def cli(self, *argv: str) -> int | None:
        """main(argv) quietly; None (and the traceback kept) if an exception escaped it."""
        self.tried += 1
        out, err = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = int(main(list(argv)))
                except SystemExit as exc:
                    code = int(exc.code or 0)
        except Exception:  # noqa: BLE001 - what the benchmark counts
            self.tracebacks.append((argv, traceback.format_exc(limit=3)))
            return None
        self.codes[code] += 1
        if code not in set(ExitCode):
            self.broken.append((argv, f"exit status {code} is not in the table"))
        if code == ExitCode.USAGE and len(err.getvalue().strip().splitlines()) < 1:
            self.broken.append((argv, "exit 2 without a line"))
        return code

    def promise(self, ok: bool, what: str) -> None:
        if not ok:
            self.broken.append(((), what))

    def report(self) -> bool:
        codes = " ".join(f"{c}:{n}" for c, n in sorted(self.codes.items(), key=str))
        print(f"{self.name:<34} tried {self.tried:5d}  tracebacks {len(self.tracebacks)}  broken promises "
              f"{len(self.broken)}  outcomes {codes}  ({time.perf_counter() - self.t0:.1f} s)")
        for argv, text in (self.tracebacks + self.broken)[:3]:
            print(f"    {' '.join(argv)}\n    {text.strip().splitlines()[-1]}")
        return not (self.tracebacks or self.broken)


@contextlib.contextmanager
def workdir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="railc-fuzz-") as tmp:
        old = Path.cwd()
        import os
        os.chdir(tmp)
        try:
            yield Path(tmp)
        finally:
            os.chdir(old)


def numbers(rng: random.Random) -> str:
    return rng.choice(["0", "-1", "1e-12", "1e-9", "1e300", "-1e300", "inf", "-inf", "nan", "1" + "0" * 40,
                       "0.001", "2.5", "7", '"text"', "true", "[]", "[1.0]", "[1.0, 2.0, 3.0, 4.0]", "{}"])


KEYS = [("timing", "sample_time"), ("timing", "duration"), ("run", "iterations"), ("schedule", "ratio"),
        ("schedule", "slope"), ("schedule", "beta"), ("gains", "kp"), ("gains", "kd"), ("reset", "settle_time"),
        ("reset", "max_velocity"), ("safety", "position_max"), ("safety", "velocity_max"), ("limits", "command"),
        ("learning", "lead"), ("learning", "alpha"), ("service", "passes"), ("plant", "substeps"),
        ("reference", "amplitude"), ("telemetry", "sample_rate")]


def mutated_config(rng: random.Random) -> bytes:
    lines = BASE.splitlines()
    for _ in range(rng.randint(1, 4)):
        section, key = rng.choice(KEYS)
        lines.append(f"[{section}]\n{key} = {numbers(rng)}" if rng.random() < 0.3 else "")
        for k, line in enumerate(lines):
            if line.startswith(f"{key} ="):
                lines[k] = f"{key} = {numbers(rng)}"
    text = "\n".join(lines).encode()
    if rng.random() < 0.15:
        at = rng.randrange(len(text))
        text = text[:at] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 6))) + text[at:]
    return text


def class_1_config_and_arguments(rng: random.Random, count: int) -> Tally:
    tally = Tally("1 configs, arguments, paths")
    with workdir() as tmp:
        (tmp / "a-file").write_text("x")
        for k in range(count):
            cfg = tmp / f"c{k}.toml"
            cfg.write_bytes(mutated_config(rng))
            tally.cli("runs", "--config", str(cfg))
            arg = rng.choice(["0", "-1", "x", "", "1.5", "99999999999999999999", " 3", "+2"])
            # a count that parses still meets a missing profile: refused at once, never run for 1e20 passes
            tally.cli("run", "--config", str(cfg), "--iterations", arg, "--profile", "absent.npz")
            store = rng.choice(["a-file/s.sqlite", ".", "a-file", "/dev/null", "/proc/version", "sub/s.sqlite"])
            cfg.write_text(BASE.replace('path = "var/railc-hil.sqlite"', f'path = "{store}"'))
            tally.cli("runs", "--config", str(cfg))
            tally.cli("export", "1", "--config", str(cfg), "-o", f"a-file/out{k}")
        tally.promise((tmp / "a-file").read_text() == "x", "a file under a store or export path was changed")
    return tally


def class_1_csv(rng: random.Random, count: int) -> Tally:
    tally = Tally("1+4 CSV references")
    names = ["t", "q1", "q2", "q3", "qdot1", "qdot2", "qdot3", "qddot1", "qddot2", "qddot3", "x", "q1"]
    with workdir() as tmp:
        start, end = BASE.index("[reference]"), BASE.index("[gains]")
        cfg = tmp / "c.toml"
        cfg.write_text(BASE[:start] + '[reference]\nkind = "csv"\npath = "r.csv"\n\n' + BASE[end:])
        for _ in range(count):
            if rng.random() < 0.5:  # a planner's file: sin at a random amplitude, maybe outside [safety]
                body = _sinusoid_csv(rng).encode()
            else:
                header = rng.sample(names, rng.randint(0, len(names)))
                rows = [",".join(header)]
                for k in range(rng.choice([0, 1, 2, 3, N])):
                    rows.append(",".join(f"{k * TS!r}" if h == "t" else rng.choice(["0", "0.5", "9", "nan", "", "x",
                                                                                    "1e400"]) for h in header))
                body = "\n".join(rows).encode()
            if rng.random() < 0.3:
                body = rng.choice([b"\xef\xbb\xbf", b"\x00", bytes(range(128, 256))]) + body
            (tmp / "r.csv").write_bytes(body)
            before = _runs(tmp)
            code = tally.cli("run", "--config", str(cfg), "--iterations", "1")
            if code == ExitCode.USAGE:
                tally.promise(_runs(tmp) == before, "a refused CSV stored a run")
    return tally


def _sinusoid_csv(rng: random.Random) -> str:
    """t, q and (maybe) qdot of A sin(w t) per axis, qdot right or (sometimes) wrong."""
    t = np.arange(N) * TS
    a, w = rng.choice([0.5, 1.0, 4.0]), rng.choice([2.0, 5.0, 40.0])
    q, qd = a * np.sin(w * t + 0.3), a * w * np.cos(w * t + 0.3) * rng.choice([1.0, 1.0, 1.0, 3.0, -1.0])
    columns = {"t": t, **{f"q{j}": q for j in (1, 2, 3)}}
    if rng.random() < 0.5:
        columns |= {f"qdot{j}": qd for j in (1, 2, 3)}
    rows = [",".join(columns)] + [",".join(f"{columns[c][k]:.9g}" for c in columns) for k in range(N)]
    return "\n".join(rows) + "\n"


def _runs(tmp: Path) -> int:
    if not (tmp / "var/railc-hil.sqlite").exists():
        return 0
    with Store(tmp / "var/railc-hil.sqlite") as store:
        return len(store.runs())


def class_2_foreign_databases(rng: random.Random, count: int) -> Tally:
    tally = Tally("2 someone else's database")
    with workdir() as tmp:
        cfg = tmp / "c.toml"
        cfg.write_text(BASE.replace('path = "var/railc-hil.sqlite"', 'path = "theirs.sqlite"'))
        for k in range(count):
            path = tmp / "theirs.sqlite"
            path.unlink(missing_ok=True)
            db = sqlite3.connect(path)
            if rng.random() < 0.5:
                db.execute("PRAGMA journal_mode=WAL")
            for t in rng.sample(["runs", "iterations", "profiles", "schema_version", "signals", "users"],
                                rng.randint(1, 4)):
                db.execute(f"CREATE TABLE {t} (id INTEGER PRIMARY KEY, version INTEGER, note TEXT)")
                db.execute(f"INSERT INTO {t} VALUES (1, 1, 'theirs')")
            if rng.random() < 0.3:
                db.execute(f"PRAGMA application_id = {rng.randrange(1, 2**31)}")
            db.commit()
            db.close()
            if rng.random() < 0.2:  # or not a database at all
                path.write_bytes(rng.randbytes(rng.randint(1, 300)))
            before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp.iterdir()}
            code = tally.cli(rng.choice(["runs", "run"]), "--config", str(cfg))
            after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp.iterdir()}
            tally.promise(code == ExitCode.USAGE, f"case {k}: a foreign file was not refused ({code})")
            tally.promise(before == after, f"case {k}: a foreign file or its folder was modified")
    return tally


def class_3_profiles(rng: random.Random, count: int) -> Tally:
    tally = Tally("3 profiles")
    with workdir() as tmp:
        cfg = tmp / "c.toml"
        cfg.write_text(BASE)
        for _ in range(count):
            ff = np.random.default_rng(rng.randrange(2**32)).normal(size=(N, 3)) * rng.choice([1, 1, 50, 500])
            gains = tuple(rng.choice([30.0] * 8 + [-1.0, 1e4]) for _ in range(3))
            path = tmp / "p.npz"
            write_profile(path, StoredProfile(0, rng.choice([0, 3, 3, 15, 99]), gains, (30.0,) * 3, TS, ff))
            raw = bytearray(path.read_bytes())
            how = rng.choice(["as-is"] * 3 + ["flip", "cut", "lie"])
            if how == "flip":
                raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
            elif how == "cut":
                raw = raw[:rng.randrange(len(raw))]
            elif how == "lie":
                with zipfile.ZipFile(io.BytesIO(bytes(raw))) as z:
                    members = {i.filename: z.read(i) for i in z.infolist()}
                header = io.BytesIO()
                shape = rng.choice([(10**9, 3), (N * 10**4, 3), (N, 2), (N + 1, 3)])
                np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": shape})
                old = members["feedforward.npy"]
                members["feedforward.npy"] = header.getvalue() + old[old.index(b"\n") + 1:]
                buf = io.BytesIO()
                with zipfile.ZipFile(buf, "w") as z:
                    for name, data in members.items():
                        z.writestr(name, data)
                raw = bytearray(buf.getvalue())
            path.write_bytes(bytes(raw))
            tracemalloc.start()
            tally.cli("run", "--config", str(cfg), "--iterations", "16", "--profile", str(path))
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            tally.promise(peak < 200 * 2**20, f"a profile file made the process allocate {peak / 2**20:.0f} MiB")
    return tally


def class_4_references(rng: random.Random, count: int) -> Tally:
    tally = Tally("4 references vs [safety]")
    with workdir() as tmp:
        for _ in range(count):
            amplitude = [round(rng.uniform(0, 3.4), 2) for _ in range(3)]
            omega = [round(rng.uniform(0, 16), 1) for _ in range(3)]
            offset = [round(rng.uniform(-1.5, 1.5), 2) for _ in range(3)]
            text = BASE.replace("amplitude = [1.0, 1.0, 1.0]", f"amplitude = {amplitude}") \
                .replace("omega = [2.0, 2.0, 2.0]", f"omega = {omega}").replace("offset = [0.0, 0.0, 0.0]",
                                                                                 f"offset = {offset}")
            cfg = tmp / "c.toml"
            cfg.write_text(text)
            config = parse_config(text)
            ref = make_reference(config)
            s = config.safety
            inside = bool(np.all((ref.q >= s.position_min) & (ref.q <= s.position_max))
                          and np.all(np.abs(ref.qdot) <= s.velocity_max))
            code = tally.cli("run", "--config", str(cfg), "--iterations", "1")
            tally.promise((code == ExitCode.USAGE) != inside, f"reference inside={inside} gave exit {code}")
    return tally


def class_8_stale_runs(rng: random.Random, count: int) -> Tally:
    tally = Tally("8 stale runs")
    with workdir() as tmp:
        cfg = tmp / "c.toml"
        cfg.write_text(BASE)
        with Store(tmp / "var/railc-hil.sqlite") as store:
            expected = {}
            for _ in range(count):
                run_id = store.create_run(descriptor("railc", "sim", 3, TS, N), "")
                change = rng.choice(["alive", "boot", "started", "pid"])
                if change == "boot":
                    store.db.execute("UPDATE runs SET owner_boot_id = 'another' WHERE id = ?", (run_id,))
                elif change == "started":
                    store.db.execute("UPDATE runs SET owner_started = owner_started + 1 WHERE id = ?", (run_id,))
                elif change == "pid":
                    store.db.execute("UPDATE runs SET owner_pid = 4194304 WHERE id = ?", (run_id,))  # > pid_max
                expected[run_id] = "running" if change == "alive" else "interrupted"
        tally.cli("runs", "--config", str(cfg))
        with Store(tmp / "var/railc-hil.sqlite") as store:
            found = {r.id: r.status for r in store.runs()}
        tally.tried += count - 1
        tally.promise(found == expected, "a stale run was not closed, or a live one was")
    return tally


def class_5_can_rogue(rng: random.Random, count: int) -> Tally:
    """A third node sending random frames in the drives' COB-ID ranges during passes over the
    virtual bus: each run ends with its passes completed or aborted with a reason."""
    import can

    from railc_hil.hal.axes import BackendUnavailable
    from tests.test_can_support import can_config, emulated_drives, run
    tally = Tally("5 CAN third node")
    ids = [0x080, 0x181, 0x182, 0x183, 0x281, 0x201, 0x581, 0x582, 0x583, 0x601, 0x701, 0x000]
    for _ in range(count):
        config = can_config(duration=0.2, iterations=2)
        frames = [can.Message(arbitration_id=rng.choice(ids), data=rng.randbytes(rng.choice([0, 1, 2, 4, 8])),
                              is_extended_id=False) for _ in range(rng.randint(1, 60))]
        with emulated_drives(config):
            rogue = can.Bus(interface="virtual", channel=config.backend.options["channel"])
            stop = threading.Event()

            def babble(frames=frames, rogue=rogue, stop=stop) -> None:
                for frame in frames:
                    if stop.wait(rng.uniform(0.0, 0.01)):
                        return
                    rogue.send(frame)

            sender = threading.Thread(target=babble)
            sender.start()
            tally.tried += 1
            try:
                summaries, _ = run(config)
                for s in summaries:
                    tally.codes[str(s.status)] += 1
                    tally.promise(s.status == "completed" or bool(s.reason), "an aborted pass without a reason")
            except BackendUnavailable:  # the frames spoiled an SDO exchange of open(): the CLI's exit 4
                tally.codes["unavailable"] += 1
            except Exception:  # noqa: BLE001 - what the benchmark counts
                tally.tracebacks.append((("can",), traceback.format_exc(limit=3)))
            finally:
                stop.set()
                sender.join()
                rogue.shutdown()
    return tally


def class_7_monitor_payloads(rng: random.Random, count: int) -> Tally:
    """Random JSON and mutated real messages into the monitor's state and screen."""
    import json
    import re

    from railc_hil.data.metrics import IterationSummary
    from railc_hil.telemetry import publisher as tm
    from railc_hil.telemetry.monitor import MonitorState, render
    tally = Tally("7 monitor payloads")
    control = re.compile("[\x00-\x09\x0b-\x1f\x7f-\x9f]")
    atoms = [None, True, 0, -1, 10**30, 1e308, "x", "\x1b[2J", "\x9b31m", [], {}, [None], "\u202e"]

    def anything(depth: int = 0):
        if depth > 2 or rng.random() < 0.5:
            return rng.choice(atoms)
        if rng.random() < 0.5:
            return [anything(depth + 1) for _ in range(rng.randint(0, 4))]
        return {rng.choice(["state", "iteration", "run_id", "summary", "reason", "max_abs_error", "time"]):
                anything(depth + 1) for _ in range(rng.randint(0, 4))}

    summary = IterationSummary(0, "railc", "completed", [0.1] * 3, [0.01] * 3, [1.0] * 3, [0] * 3, [30.0] * 3,
                               [30.0] * 3)
    for _ in range(count):
        state, lines = MonitorState(), []
        for _ in range(rng.randint(1, 6)):
            kind = rng.choice(["status", "iteration"])
            base = json.loads(tm.status_payload("running", 1, 0, None, 0, 0.0) if kind == "status"
                              else tm.iteration_payload(1, summary))
            data = anything() if rng.random() < 0.3 else base
            if isinstance(data, dict) and data and rng.random() < 0.8:
                target = data.get("summary") if isinstance(data.get("summary"), dict) and data["summary"] else data
                target[rng.choice(sorted(target))] = anything()
            tally.tried += 1
            try:
                lines += state.apply((kind, rng.choice(["deicer", "\x1b]0;x\x07"]), "arm", data))
                screen = "\n".join(lines) + render(state)
            except Exception:  # noqa: BLE001 - what the benchmark counts
                tally.tracebacks.append((("monitor",), traceback.format_exc(limit=3)))
                continue
            tally.codes["shown"] += 1
            tally.promise(not control.search(screen), "a control character reached the screen")
    return tally


def memory_per_sample_axis() -> str:
    """tracemalloc's peak and the resident-set growth of a two-pass session, per sample and axis."""
    def peak(duration: float) -> tuple[int, int, int]:
        config = parse_config(BASE.replace("duration = 0.05", f"duration = {duration}"))
        tracemalloc.start()
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        reference = make_reference(config)
        make_session(config, reference, make_law(config, reference.n_samples)).run(2)
        heap = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return reference.n_samples, heap, (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) * 1024

    n, heap, rss = peak(10.0)
    return (f"memory per sample and axis over a two-pass session of {n} samples: heap peak {heap / n / 3:.0f} B, "
            f"resident growth {rss / n / 3:.0f} B; the budget assumes {limits_check.BYTES_PER_SAMPLE_AXIS} B "
            f"({limits_check.max_samples(3)} samples of 3 axes in {limits_check.MEMORY_BUDGET / 2**30:g} GiB)")


CLASSES: list[tuple[Callable[[random.Random, int], Tally], int]] = [
    (class_1_config_and_arguments, 60), (class_1_csv, 120), (class_2_foreign_databases, 60),
    (class_3_profiles, 60), (class_4_references, 40), (class_5_can_rogue, 12), (class_7_monitor_payloads, 600),
    (class_8_stale_runs, 40),
]


def run() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=12)
    parser.add_argument("--scale", type=float, default=1.0, help="multiply every class's input count")
    args = parser.parse_args()
    import logging
    logging.disable(logging.CRITICAL)  # aborted passes log errors by design
    rng = random.Random(args.seed)
    ok = all([make(rng, max(1, int(count * args.scale))).report() for make, count in CLASSES])
    logging.disable(logging.NOTSET)
    print(memory_per_sample_axis())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(run())
