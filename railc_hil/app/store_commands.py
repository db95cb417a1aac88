"""`railc-hil store prune | vacuum | check | recover | replay`: a store's size in hand
(railc_hil.data.store_maintenance), its health (railc_hil.data.store_health) and its spill
journal (railc_hil.data.spill). Parsing imports nothing heavy; the commands import the store."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from railc_hil.app.exit_codes import ExitCode

MB = 1e6


def _store_path(args: argparse.Namespace):
    """The config and its store's path, which must exist (a store command never creates one)."""
    from railc_hil.app.config import load_config
    from railc_hil.data.store import StoreError

    config = load_config(args.config)
    path = config.store.path
    if not (path.exists() or path.is_symlink()):  # what is there but no file, the store's identity check names
        raise StoreError(f"{path}: no store here (store.path of the config)")
    return config, path


def _open(args: argparse.Namespace):
    from railc_hil.data.store import Store

    config, path = _store_path(args)
    return config, Store(path)


def cmd_prune(args: argparse.Namespace) -> int:
    from railc_hil.app.daemon import DAEMON_SIGNAL_RETENTION
    from railc_hil.data.store_maintenance import prune

    config, store = _open(args)
    keep = args.keep_signals
    if keep is None:
        keep = config.store.signal_retention if config.store.signal_retention is not None else DAEMON_SIGNAL_RETENTION
    with store:
        done = prune(store, keep, args.keep_profiles, args.dry_run)
    verb = "would delete" if args.dry_run else "deleted"
    profiles = f"the newest {args.keep_profiles} profiles" if args.keep_profiles is not None else "every profile"
    vacuum = f"; `{store_command(args, 'vacuum')}` shrinks the file"
    print(f"{store.path}: keeping the signals of each run's newest {keep} passes and {profiles}; {verb} the signals "
          f"of {done.signal_passes} passes ({done.signal_bytes / MB:.1f} MB) and {done.profiles} profiles "
          f"({done.profile_bytes / MB:.1f} MB)" + ("" if args.dry_run else vacuum))
    return 0


def cmd_vacuum(args: argparse.Namespace) -> int:
    from railc_hil.data.store import StoreError
    from railc_hil.data.store_maintenance import running_runs, vacuum

    _, store = _open(args)
    with store:
        if (running := running_runs(store)) and not args.force:
            raise StoreError(f"{store.path}: run {', '.join(map(str, running))} is marked running (the daemon?): "
                             "vacuum works in short slices beside it, but let it be unless you mean it: "
                             f"`{store_command(args, 'vacuum', '--force')}`")
        done = vacuum(store, runs_running=bool(running))
    print(f"{store.path}: {done.before / MB:.1f} MB -> {done.after / MB:.1f} MB")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from railc_hil.data.store_health import check

    _, path = _store_path(args)
    health = check(path)
    for line in health.lines:
        print(f"{path}: {line}")
    if health.damaged:
        print(f"{path}: damaged: `railc-hil store recover -o NEW.sqlite` copies the runs that can be read into a new "
              "store (then point store.path at it)")
        return ExitCode.DAMAGED
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    from railc_hil.data.store_health import recover

    _, path = _store_path(args)
    done = recover(path, args.output)
    for line in done.lost[:20]:
        print(f"lost: {line}")
    copied = ", ".join(f"{n} {table}" for table, n in done.copied.items())
    print(f"{args.output}: recovered {copied} from {path} ({len(done.lost)} stretches or rows could not be read); "
          f"{path} is left as it was")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from railc_hil.data.spill import SpillJournal

    _, store = _open(args)
    with store:
        store.check_not_damaged()
        done = SpillJournal(store.path).replay(store)
    for line in done:
        print(line)
    if not done:
        print(f"{store.path}: nothing spilled waits to be committed")
    return 0


def store_command(args: argparse.Namespace, *words: str) -> str:
    """``railc-hil store WORDS`` on the same store, to be typed as printed (the --config given, absolute)."""
    from railc_hil.app.cli import program, same_config

    return f"{program()} store {shlex.join([*words, *same_config(args)])}"


def add_commands(sub: argparse._SubParsersAction, with_config) -> None:
    """``store prune | vacuum | check | recover | replay``; ``with_config`` adds the CLI's --config option."""
    from railc_hil.app.cli import needs_action

    store = sub.add_parser("store", help="the store: its size (prune, vacuum), its health (check, recover) and "
                                         "spilled passes (replay)",
                           description="keep the store's size in hand, check it, recover it, commit spilled passes")
    actions = store.add_subparsers(dest="action", metavar="ACTION", help="one of these")
    needs_action(store, actions)
    prune = with_config(actions.add_parser(
        "prune", help="delete old passes' full-rate signals and profiles (never a run or a summary)",
        description="delete old passes' full-rate signals and profiles; runs, summaries and each run's newest "
                    "profile stay"))
    prune.add_argument("--keep-signals", type=int, metavar="N",
                       help="signals of each run's newest N passes stay (default: store.signal_retention, or the "
                            "daemon's 100 if unset)")
    prune.add_argument("--keep-profiles", type=int, metavar="N",
                       help="each run's newest N profiles stay, N >= 1 (default: all)")
    prune.add_argument("--dry-run", action="store_true", help="count, delete nothing")
    prune.set_defaults(func=cmd_prune, parser=prune)
    vac = with_config(actions.add_parser("vacuum", help="give the space of deleted rows back to the file system",
                                         description="give the store's free pages back to the file system, in short "
                                                     "slices beside a running run"))
    vac.add_argument("--force", action="store_true", help="even while a run is marked running")
    vac.set_defaults(func=cmd_vacuum, parser=vac)
    check = with_config(actions.add_parser(
        "check", help="is the store whole? SQLite's quick_check and integrity_check, then every row read back "
                      "(exit 6 if damaged)",
        description="SQLite's quick_check, then integrity_check, then every run, pass, profile and signal read back "
                    "and checksum-verified; lists spilled passes that wait; exit 6 if the store is damaged"))
    check.set_defaults(func=cmd_check, parser=check)
    recover = with_config(actions.add_parser(
        "recover", help="copy the runs that can be read into a new store",
        description="copy every run, pass, profile and signal that reads back whole into a new store (runs keep "
                    "their ids); the damaged store is left as it was"))
    recover.add_argument("-o", "--output", type=Path, required=True, metavar="NEW",
                         help="the new store's file (must not exist)")
    recover.set_defaults(func=cmd_recover, parser=recover)
    replay = with_config(actions.add_parser(
        "replay", help="commit passes spilled when the store could not be written (run and daemon do it first)",
        description="commit the passes in the store's spill journal (<store>.spill/), then remove them"))
    replay.set_defaults(func=cmd_replay, parser=replay)
