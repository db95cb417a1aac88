"""`railc-hil store prune` and `railc-hil store vacuum`: a store's size in hand
(railc_hil.data.store_maintenance). Parsing imports nothing heavy; the commands import the store."""

from __future__ import annotations

import argparse
import shlex

MB = 1e6


def _open(args: argparse.Namespace):
    """The config's store, which must exist (a maintenance command never creates one)."""
    from railc_hil.app.config import load_config
    from railc_hil.data.store import Store, StoreError

    config = load_config(args.config)
    if not config.store.path.is_file():
        raise StoreError(f"{config.store.path}: no store here (store.path of the config)")
    return config, Store(config.store.path)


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
                             "vacuum locks the store while it rewrites it and would stall its commits; stop it "
                             f"first, or `{store_command(args, 'vacuum', '--force')}` if that status is stale")
        before, after = vacuum(store)
    print(f"{store.path}: {before / MB:.1f} MB -> {after / MB:.1f} MB")
    return 0


def store_command(args: argparse.Namespace, *words: str) -> str:
    """``railc-hil store WORDS`` on the same store, to be typed as printed (the --config given, absolute)."""
    from railc_hil.app.cli import program, same_config

    return f"{program()} store {shlex.join([*words, *same_config(args)])}"


def add_commands(sub: argparse._SubParsersAction, with_config) -> None:
    """``store prune`` and ``store vacuum``; ``with_config`` adds the CLI's --config option."""
    from railc_hil.app.cli import needs_action

    store = sub.add_parser("store", help="keep the store's size in hand (prune, vacuum)",
                           description="keep the store's size in hand")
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
                                         description="rewrite the store without its free pages"))
    vac.add_argument("--force", action="store_true", help="even while a run is marked running")
    vac.set_defaults(func=cmd_vacuum, parser=vac)


