"""railc-hil: the RAILC hardware-in-the-loop controller of the de-icing robot's arm.

Building the parser imports only the standard library: NumPy, pydantic, matplotlib and Zenoh
are imported by the commands that use them, so `railc-hil CMD --help` answers at once
(bench/bench_help.py measures it).
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import shlex
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn, TextIO

from railc_hil.app.arg_types import positive_float, positive_int
from railc_hil.app.exit_codes import ExitCode

if TYPE_CHECKING:
    from railc_hil.app.config import Config
    from railc_hil.app.run_table import RunOutcome
    from railc_hil.report.run_plots import PlotSpec

# an output (plots, an export, a profile file) that the machine could not write: exit 5, one line
OUTPUT_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS, errno.EFBIG)
IDENTIFY_WINDOW = 0.2  # s, railc_hil.model.identification.WINDOW (the parser imports no NumPy to read it)
EXIT_UNSTABLE, EXIT_USAGE, EXIT_PIPE = ExitCode.UNSTABLE, ExitCode.USAGE, ExitCode.PIPE


def program() -> str:
    """This program as a hint types it: ``railc-hil`` when the shell finds this one by that name,
    else the path it was started by (``.venv/bin/railc-hil``), else ``python -m`` of this module."""
    started = sys.argv[0] if sys.argv and sys.argv[0] else ""
    if Path(started).name == "railc-hil":
        found = shutil.which("railc-hil")
        if found is not None and os.path.exists(started) and os.path.samefile(found, started):
            return "railc-hil"
        return shlex.quote(started)
    return f"{shlex.quote(sys.executable)} -m railc_hil.app.cli"


def execute(
    config: Config,
    config_text: str,
    as_json: bool,
    human: TextIO,
    resume: int | None = None,
    profile: Path | None = None,
    quiet: bool = False,
    plots_in_background: bool = False,
    allow_unstable: bool = False,
    again: list[str] | None = None,
) -> RunOutcome:
    """One run of passes up to ``config.run.iterations``, stored, printed as it goes; its plots
    drawn here or, with ``plots_in_background``, by a process of its own (app/background_plots.py).
    ``again``: what `run --resume RUN` needs besides the run to continue it (``continuing``)."""
    from railc_hil.app.plotting import ensure_plots_dir
    from railc_hil.app.progress import Progress
    from railc_hil.app.run_sequence import RunPlan, execute_run
    from railc_hil.app.run_table import TablePrinter
    from railc_hil.data.store import check_path

    def prepare() -> None:
        check_path(config.store.path)  # a store that would be refused is named before its plots' folder
        if config.output.plots:
            ensure_plots_dir(config.output.plots_dir)

    warn_if_drifting(config)
    progress = Progress.on_terminal(quiet)
    printer = TablePrinter(config, as_json, human, progress, quiet)
    plan = RunPlan(config.run.iterations, resume=resume, profile=profile, allow_unstable=allow_unstable,
                   prepare=prepare)
    try:
        result = execute_run(config, config_text, plan, printer)
    finally:
        progress.finish()  # also when the run failed before its session took over (an error follows)
    outcome = printer.outcome
    outcome.status = result.status
    if result.reason:
        command = shlex.join(["--resume", str(result.run_id), *(again or [])])
        print(f"run {result.run_id} {result.status}: {result.reason}; completed passes are stored, "
              f"`{program()} run {command}` continues", file=human)
    if config.output.plots and any(s.status == "completed" for s in outcome.summaries):
        from railc_hil.app.plotting import plot_spec

        spec = plot_spec(config, outcome.emulated)
        if plots_in_background:
            from railc_hil.app import background_plots

            pid, figures = background_plots.start(config.store.path, outcome.run_id, config.output.plots_dir, spec)
            written, where = figures.paths, f" (drawn in the background by process {pid})"
        else:
            written, where = write_plots(config, outcome.run_id, spec), ""
        if not quiet:
            print(f"plots{where}: " + ", ".join(str(p) for p in written), file=human)
    return outcome


def write_plots(config: Config, run_id: int, spec: PlotSpec, passes: list[int] | None = None) -> list[Path]:
    """A stored run's figures, read back from the store (railc_hil.report.run_plots)."""
    from railc_hil.data.store import Store
    from railc_hil.report.run_plots import plot_run

    with Store(config.store.path, read_only=True) as store:
        return plot_run(store, run_id, config.output.plots_dir, spec, passes)


def exit_code(outcome: RunOutcome) -> int:
    from railc_hil.data.states import RunStatus

    return ExitCode.ABORTED if outcome.status == RunStatus.ABORTED else ExitCode.OK


def same_config(args: argparse.Namespace) -> list[str]:
    """``--config`` as given, absolute (a hint is typed from any folder); none if none was given."""
    return [] if args.config is None else ["--config", str(args.config.absolute())]


def continuing(args: argparse.Namespace, law: str | None = None) -> list[str]:
    """The arguments besides ``--resume RUN`` that continue a run as it was started, typed as
    printed from any folder: the --config that finds its store (absolute), the --law, the
    --iterations and --allow-unstable given. Without --config the run's own stored config is used
    (app/resume.py)."""
    extra = same_config(args)
    if (law := law or args.law) is not None:
        extra += ["--law", law]
    extra += [] if args.iterations is None else ["--iterations", str(args.iterations)]
    return extra + (["--allow-unstable"] if args.allow_unstable else [])


def cmd_run(args: argparse.Namespace) -> int:
    if args.resume is None:
        config, text = _load(args)
    else:
        from railc_hil.app.config import effective_toml
        from railc_hil.app.resume import config_to_resume

        config = config_to_resume(args.resume, args.config, lambda c: _with_overrides(args, c)[0])
        text = effective_toml(config)
    human = sys.stderr if args.json else sys.stdout
    return exit_code(execute(config, text, args.json, human, args.resume, args.profile, args.quiet,
                             plots_in_background=not args.wait_for_plots, allow_unstable=args.allow_unstable,
                             again=continuing(args)))


def law_list(text: str) -> list[str]:
    """``--laws a,b,c``: known law names, each once, in the order given."""
    from railc_hil.app.laws import law_specs

    laws = [w.strip() for w in text.split(",") if w.strip()]
    unknown = [w for w in laws if w not in law_specs()]
    if unknown or not laws or len(set(laws)) != len(laws):
        raise argparse.ArgumentTypeError(f"need distinct laws from {', '.join(law_specs())}; got {text!r}")
    return laws


def cmd_compare(args: argparse.Namespace) -> int:
    from railc_hil.app.assemble import with_overrides
    from railc_hil.app.config import effective_toml
    from railc_hil.data.states import RunStatus
    from railc_hil.report import table1

    config, _ = _load(args)
    human = sys.stderr if args.json else sys.stdout
    results, outcomes = {}, []
    for law in args.laws:
        with_law = with_overrides(config, law=law)
        outcome = execute(with_law, effective_toml(with_law), args.json, human, quiet=args.quiet,
                          allow_unstable=args.allow_unstable, again=continuing(args, law))
        if outcome.status != RunStatus.COMPLETED:
            return exit_code(outcome)
        results[law] = outcome.summaries
        outcomes.append(outcome)
    print("\nTable I, max |e_j| (paper vs ours; see docs/table1.md for why they differ)", file=human)
    print(table1.format_table(results, outcomes[-1].descriptor), file=human)
    if config.output.plots:
        from railc_hil.app.plotting import plot_spec
        from railc_hil.data.store import Store
        from railc_hil.report.run_plots import plot_comparison

        with Store(config.store.path, read_only=True) as store:
            path = plot_comparison(store, [o.run_id for o in outcomes], config.output.plots_dir,
                                   plot_spec(config, outcomes[-1].emulated))
        if not args.quiet:
            print(f"plot: {path}", file=human)
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from railc_hil.app.config import DEFAULT_CONFIG, load_config
    from railc_hil.app.plotting import backend_emulated, ensure_plots_dir, plot_spec, stored_config
    from railc_hil.data.store import Store

    config = load_config(args.config)
    with Store(config.store.path, read_only=True) as store:
        store.run_info(args.run)  # "no run N" (or a store that is none) before anything is made
        run_config = stored_config(store, args.run, args.config or DEFAULT_CONFIG, config)
    ensure_plots_dir(config.output.plots_dir)
    spec = plot_spec(run_config, backend_emulated(run_config))
    for path in write_plots(config, args.run, spec, args.passes):
        print(path)
    return 0


def cmd_gain_bound(args: argparse.Namespace) -> int:
    from railc_hil.app import gain_check
    from railc_hil.app.assemble import make_reference

    config, _ = _load(args)
    reference = make_reference(config)
    family = gain_check.loop_family(config, reference)
    ts = reference.sample_time
    print(f"Ts = {ts * 1e3:g} ms, Kp = {config.gains.kp}, Kd = {config.gains.kd}")
    print(family.describe())
    verdicts = gain_check.check_config(config, reference, family)
    gains = verdicts[0]
    scale, worst = gain_check.bound(family, config, "gains", ts)
    nominal_scale, _ = family.nominal.scale_bound(*gain_check.pass_gains(config))
    verdict = "stable" if gains.stable else "UNSTABLE"
    print(f"worst spectral radius along the reference: {gains.radius:.4f} ({verdict}) at {family.where(gains.worst)}; "
          f"at the nominal model {gains.nominal_radius:.4f}")
    print(gain_check.scale_statement(*gain_check.pass_gains(config), scale)
          + ("" if worst is None else f"; the worst case there: {family.where(worst)}"))
    if not family.mass_free:
        print(f"the nominal model alone would allow s < {nominal_scale:.3f}")
    if len(verdicts) > 1:
        reset = verdicts[1]
        reset_scale, _ = gain_check.bound(family, config, "reset", ts)
        print(f"reset PID kp = {config.reset.kp}, kd = {config.reset.kd}, ki = {config.reset.ki}: worst spectral "
              f"radius {reset.radius:.4f} ({'stable' if reset.stable else 'UNSTABLE'}) at {family.where(reset.worst)}; "
              f"stable for its three gains times s < {reset_scale:.3f}")
    else:
        print("reset PID: not used (reset.mode = 'ideal')")
    return 0 if all(v.stable for v in verdicts) else EXIT_UNSTABLE


def cmd_identify(args: argparse.Namespace) -> int:
    import json

    from railc_hil.app.config import DEFAULT_CONFIG, load_config
    from railc_hil.app.identify import as_json, identify_run, report

    config = load_config(args.config)
    fit, run_config, passes = identify_run(config, args.config or DEFAULT_CONFIG, args.run, args.passes, args.window)
    print(json.dumps(as_json(fit, run_config, args.run, passes)) if args.json else
          report(fit, run_config, args.run, passes, args.window))
    return 0


def cmd_runs(args: argparse.Namespace) -> int:
    import json

    from railc_hil.app.config import load_config
    from railc_hil.data.spill import SpillJournal
    from railc_hil.data.store import Store

    config = load_config(args.config)
    with Store(config.store.path, read_only=True) as store:
        runs = store.runs()
    spilled = SpillJournal(config.store.path).pending()
    if spilled:
        print(f"note: {len(spilled)} passes that ran wait in {spilled[0].parent} to be committed (the store could not "
              "be written then): `railc-hil store replay` commits them; `run` and `daemon` do so first",
              file=sys.stderr)
    if args.json:
        for r in runs:
            info = r.to_json()
            print(json.dumps({"run_id": info.pop("id"), **info}))
        return 0
    # 80 columns, so an 80-column terminal wraps nothing; each run's joints and reason on a line below it
    print(f"{'run':>4}  {'created (UTC)':<16}  {'law':<14} {'backend':<8} {'Ts':>7} {'passes':>6}  "
          f"{'status':<11} {'from':>4}")
    for r in runs:
        print(f"{r.id:>4}  {r.created_at[:16]:<16}  {r.law:<14} {r.backend:<8} {r.sample_time * 1e3:5g}ms "
              f"{r.iterations:>6}  {r.status:<11} {r.resumed_from if r.resumed_from else '':>4}".rstrip())
        print(f"{'':6}joints {','.join(r.descriptor.joint_names)}" + (f"; {r.reason}" if r.reason else ""))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from railc_hil.app.config import load_config
    from railc_hil.app.progress import Progress
    from railc_hil.data.export import default_output, export_run
    from railc_hil.data.store import Store

    config = load_config(args.config)
    progress = Progress.on_terminal(args.quiet)
    with Store(config.store.path, read_only=True) as store:
        try:
            written = export_run(store, args.run, args.format, args.output or default_output(args.run, args.format),
                                 progress)
        finally:
            progress.finish()
    if not args.quiet:
        for path in written:
            print(path)
    return 0


def cmd_daemon(args: argparse.Namespace) -> int:
    from railc_hil.app.config import effective_toml, load_config
    from railc_hil.app.daemon import run_daemon

    config = load_config(args.config)
    return run_daemon(config, effective_toml(config))  # refuses unstable gains before anything moves


def cmd_sweep(args: argparse.Namespace) -> int:
    from railc_hil.app.sweep import cmd_sweep as run

    return run(args)


def cmd_probe(args: argparse.Namespace) -> int:
    import json

    from railc_hil.app.config import load_config
    from railc_hil.app.probe import describe, probe

    config = load_config(args.config)
    mode, found = probe(config)
    if args.json:
        for entry in found:
            print(json.dumps({"backend": config.backend.name, "command_mode": mode, **entry}))
    else:
        print(describe(config.backend.name, mode, found))
    return 0


def cmd_sim_plant(args: argparse.Namespace) -> int:
    """The emulated plant in its own process, behind a wire protocol, until SIGTERM / SIGINT: the
    emulator registered under that backend's name (railc_hil.emulators), with the config's
    [backend.options] (the wire's facts), [plant] and [emulator]."""
    from railc_hil.app.assemble import emulator_info
    from railc_hil.app.config import load_config
    from railc_hil.hal.registry import emulator_server

    config = load_config(args.config)
    serve = emulator_server(args.emulator).serve
    assert serve is not None  # emulator_server refuses an emulator that does not serve
    return serve(emulator_info(config), args.wire)


def warn_if_drifting(config: Config) -> None:
    from railc_hil.app.start_checks import drift_warning

    warning = drift_warning(config.learning.law, config.run.iterations)
    if warning is not None:
        print(f"warning: {warning}", file=sys.stderr)


def _load(args: argparse.Namespace) -> tuple[Config, str]:
    from railc_hil.app.config import load_config

    return _with_overrides(args, load_config(args.config))


def _with_overrides(args: argparse.Namespace, config: Config) -> tuple[Config, str]:
    """The config with the command line's --iterations and --law, and its effective text."""
    from railc_hil.app.assemble import with_overrides
    from railc_hil.app.config import effective_toml
    from railc_hil.app.laws import law_specs

    law = getattr(args, "law", None)
    if law is not None and law not in law_specs():
        args.parser.error(f"argument --law: invalid choice: {law!r} (choose from {', '.join(law_specs())})")
    config = with_overrides(config, iterations=getattr(args, "iterations", None), law=law)
    return config, effective_toml(config)


def cmd_config_show(args: argparse.Namespace) -> int:
    """The effective config: the file over the chain it extends, every default filled in; then, as
    TOML comments, the emulated plant's disturbance term by term as it will act."""
    from railc_hil.app.assemble import describe_disturbance
    from railc_hil.app.config import effective_toml, load_config

    config = load_config(args.config)
    sys.stdout.write(effective_toml(config))
    sys.stdout.writelines(f"# {line}\n" for line in describe_disturbance(config))
    return 0


def cmd_config_init(args: argparse.Namespace) -> int:
    """The built-in default, comments and all, as a file to start from; never over another file."""
    from railc_hil.app.config import DEFAULT_CONFIG, ConfigError
    from railc_hil.app.places import state_dir

    path: Path = args.path
    try:
        with path.open("x", encoding="utf-8") as out:  # "x": an existing file (or link) is refused, never replaced
            out.write(DEFAULT_CONFIG.read_text(encoding="utf-8"))
    except OSError as exc:
        why = "exists; not replaced" if isinstance(exc, FileExistsError) else exc.strerror
        raise ConfigError([f"config init {path}: {why}"]) from exc
    print(f"{path}: the built-in default config, commented; its store and plots go to {state_dir()} unless "
          f"[store] path says otherwise; `{program()} config show --config {shlex.quote(str(path))}` prints it in full")
    return 0


class Parser(argparse.ArgumentParser):
    """argparse's errors as one line (status 2), like every other bad input."""

    def error(self, message: str) -> NoReturn:
        command = self.prog.removeprefix("railc-hil")
        self.exit(ExitCode.USAGE, f"{self.prog}: {message} (see {program()}{command} --help)\n")


class _Version(argparse.Action):
    """--version, looked up only when asked (importlib.metadata is not free)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print the installed version and exit")

    def __call__(self, parser: argparse.ArgumentParser, *args: object) -> None:
        from importlib.metadata import version

        print(f"railc-hil {version('railc-hil')}")
        parser.exit()


RUN_HELP = "the run's number, as `runs` lists it"


def needs_action(parser: argparse.ArgumentParser, actions: argparse._SubParsersAction) -> None:
    """A command of actions (``config``, ``store``) typed alone names its actions, as a usage error."""
    parser.set_defaults(func=lambda args: parser.error(f"choose an action: {', '.join(actions.choices)}"),
                        parser=parser)


def build_parser() -> argparse.ArgumentParser:
    from railc_hil.app import fleet_commands, store_commands
    from railc_hil.telemetry import commands as telemetry_commands

    parser = Parser(prog="railc-hil", description=__doc__.split("\n")[0])
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                help="one of these; `railc-hil COMMAND --help` shows its options")

    def command(name: str, help: str, func) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func, parser=p)
        return p

    def with_config(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("--config", type=Path, metavar="FILE",
                       help="TOML config; its relative paths are taken from its folder (default: the built-in one, "
                            "which `config show` prints and `config init` copies)")
        return p

    def passes(p: argparse.ArgumentParser) -> None:
        with_config(p)
        p.add_argument("--iterations", type=positive_int, metavar="N",
                       help="passes to run (default: the config's run.iterations)")
        p.add_argument("--json", action="store_true",
                       help="one JSON object per pass on stdout, each with its run_id; the table goes to stderr")
        p.add_argument("-q", "--quiet", action="store_true", help="no table and no progress bar")
        p.add_argument("--allow-unstable", action="store_true",
                       help="run gains that make the sampled loop unstable somewhere in the box of "
                            "model.mass_uncertainty (refused otherwise, as the daemon always does); emulators only")

    run = command("run", "run the learning loop on the configured backend", cmd_run)
    passes(run)
    run.add_argument("--law", metavar="LAW",
                     help="learning law (default: the config's learning.law): one of the installed laws, "
                          "entry points railc_hil.laws (an unknown name is refused with their list; docs/learning.md)")
    start = run.add_mutually_exclusive_group()
    start.add_argument("--resume", type=positive_int, metavar="RUN",
                       help="continue from RUN's last completed pass (default: start from zero)")
    start.add_argument("--profile", type=Path, metavar="FILE", help="start from a profile file (.npz)")
    run.add_argument("--wait-for-plots", action="store_true",
                     help="draw the plots before returning (default: a process of their own draws them, "
                          "`run` returns when the passes are stored)")

    compare = command("compare", "run several laws, print Table I beside the paper's, plot them together",
                      cmd_compare)
    passes(compare)
    compare.add_argument("--laws", type=law_list, default=["asl-pd", "railc"], metavar="LAW,LAW,...",
                         help="laws to run, in order (default: asl-pd,railc)")

    with_config(command("gain-bound", "the sampled-data stability bound of the gains (exit 1 if unstable)",
                        cmd_gain_bound))

    config_cmd = command("config", "print the effective config, or write the default one to start from", None)
    config_sub = config_cmd.add_subparsers(dest="action", metavar="ACTION", help="one of these")
    needs_action(config_cmd, config_sub)
    show_help = ("print the effective config: the file over the chain it extends, every default filled in, and "
                 "the plant's disturbance as it acts")
    show = with_config(config_sub.add_parser("show", help=show_help, description=show_help))
    show.set_defaults(func=cmd_config_show, parser=show)
    init_help = ("write the built-in default config, with its comments, to PATH to start from (what runs with no "
                 "--config)")
    init = config_sub.add_parser("init", help=init_help, description=init_help)
    init.add_argument("path", type=Path, metavar="PATH", help="the new config file; an existing file is never replaced")
    init.set_defaults(func=cmd_config_init, parser=init)

    runs = with_config(command("runs", "list the stored runs (reads the store, never creates it)", cmd_runs))
    runs.add_argument("--json", action="store_true", help="one JSON object per run (with its run_id)")

    export = with_config(command("export", "export a stored run (with its config) for other tools", cmd_export))
    export.add_argument("run", type=positive_int, metavar="RUN", help=RUN_HELP)
    export.add_argument("--format", choices=("npz", "csv", "mcap", "hdf5"), default="npz",
                        help="npz (NumPy), csv (a folder), mcap (Foxglove, PlotJuggler), hdf5 (MATLAB) "
                             "(default: %(default)s)")
    export.add_argument("-o", "--output", type=Path,
                        help="file, or folder for csv (default: run-RUN.npz / run-RUN/ / .mcap / .h5 here)")
    export.add_argument("-q", "--quiet", action="store_true", help="no progress bar")

    plot = with_config(command("plot", "redraw a stored run's plots from the store (into output.plots_dir)",
                               cmd_plot))
    plot.add_argument("run", type=positive_int, metavar="RUN", help=RUN_HELP)
    plot.add_argument("--passes", type=int, nargs="+", metavar="I",
                      help="passes for q(t), |e(t)| and H(t) (default: the first and the last kept, and the first "
                           "disturbed one)")

    ident = with_config(command("identify", "fit the arm's masses and friction to a stored run's passes (least "
                                "squares, with standard errors and a [model] snippet to paste)", cmd_identify))
    ident.add_argument("run", type=positive_int, metavar="RUN", help="a stored run (`railc-hil runs` lists them)")
    ident.add_argument("--passes", type=int, nargs="+", metavar="I",
                       help="the passes to fit (default: every completed pass whose signals are kept)")
    ident.add_argument("--window", type=positive_float, default=IDENTIFY_WINDOW, metavar="S",
                       help="length of each equation's window in s (default: %(default)s; longer averages more "
                            "encoder noise, shorter leaves more windows without a reversal)")
    ident.add_argument("--json", action="store_true",
                       help="one JSON object: the model's parameter names, viscous and coulomb lists, std_errors")

    with_config(command("daemon", "the long-running service (systemd Type=notify; refuses unstable gains)",
                        cmd_daemon))

    probe = with_config(command("probe", "open the backend, read each axis's identity and state, close; never "
                                "enables", cmd_probe))
    probe.add_argument("--json", action="store_true", help="one JSON object per axis")

    plant = with_config(command("sim-plant", "serve the emulated plant behind a backend's wire (its own process)",
                                cmd_sim_plant))
    plant.add_argument("emulator", metavar="BACKEND",
                       help="the backend whose wire the emulator serves, e.g. can, modbus, dmc2610 (the entry points "
                            "railc_hil.emulators); it reads the config's [backend.options], [plant] and [emulator]")
    plant.add_argument("--wire", metavar="WHERE",
                       help="where it serves, in the emulator's terms: can INTERFACE:CHANNEL (socketcan:vcan0), "
                            "modbus TTY[,TTY...] (default: a new pseudo-terminal per line, paths printed), dmc2610 "
                            "the card's PATH (default $DMC2610_EMU_SHM, else /dev/shm/railc-hil-dmc2610)")
    sweep = with_config(command("sweep", "run the config over a grid or random samples of parameter values",
                                cmd_sweep))
    sweep.add_argument("--set", action="append", required=True, metavar="KEY=VALUES",
                       help="a swept key: v1,v2,... (a grid axis, or choices with --samples) or LOW..HIGH (--samples)")
    sweep.add_argument("--iterations", type=positive_int, metavar="N",
                       help="passes per scenario (default: the config's)")
    sweep.add_argument("--samples", type=positive_int, metavar="M", help="M random scenarios instead of the grid")
    sweep.add_argument("--seed", type=int, default=0, metavar="S",
                       help="seed of the --samples draws (default: %(default)s)")
    sweep.add_argument("--wait-for-plots", action="store_true",
                       help="draw the heat map before returning, not in a background process")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive_int, metavar="K", help="local processes (default: the core count)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask distributed cluster")

    store_commands.add_commands(sub, with_config)
    telemetry_commands.add_commands(sub)
    fleet_commands.add_commands(sub)
    return parser


def _error(text: str) -> None:
    from railc_hil.app.journal import prefix

    print(f"{prefix(logging.ERROR)}{text}", file=sys.stderr)


def _stdout_closed() -> int:
    """The reader of stdout went away: say nothing more (the interpreter's last flush included)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    return EXIT_PIPE


def main(argv: list[str] | None = None) -> int:
    """Run a command; every expected failure is one line on stderr and a status of
    railc_hil.app.exit_codes, never a traceback."""
    try:
        args = build_parser().parse_args(argv)
        # imported once the command is known, so that --help pays for none of them
        from railc_hil.app.config import ConfigError
        from railc_hil.app.gain_check import UnstableGains
        from railc_hil.app.journal import configure_logging
        from railc_hil.control.trajectory import TrajectoryError
        from railc_hil.data.export import ExportError
        from railc_hil.data.profile_file import ProfileError
        from railc_hil.data.store import StoreDamaged, StoreError, StoreUnwritable
        from railc_hil.hal.axes import BackendUnavailable
        from railc_hil.hal.registry import BackendError
        from railc_hil.model.identification import IdentificationError
        from railc_hil.telemetry.errors import TelemetryError, Unreachable

        configure_logging(logging.WARNING)
        try:
            return args.func(args)
        except ConfigError as exc:
            for line in exc.lines:
                _error(f"config error: {line}")
            return ExitCode.USAGE
        except StoreDamaged as exc:
            _error(f"error: {exc}")
            return ExitCode.DAMAGED
        except StoreUnwritable as exc:
            _error(f"error: {exc}")
            return ExitCode.UNWRITABLE
        except (BackendUnavailable, Unreachable) as exc:  # the backend at open, or fetch-profile's robot
            _error(f"error: {'backend unavailable: ' if isinstance(exc, BackendUnavailable) else ''}{exc}")
            return ExitCode.UNREACHABLE
        except (TrajectoryError, BackendError, StoreError, ProfileError, TelemetryError, ExportError,
                UnstableGains, IdentificationError) as exc:
            _error(f"error: {exc}")
            return ExitCode.USAGE
        except BrokenPipeError:
            return _stdout_closed()
        except OSError as exc:
            if exc.errno not in OUTPUT_ERRNOS:
                raise
            _error(f"error: {exc.filename or 'an output file'}: cannot be written ({exc.strerror}); what was stored "
                   "is kept")
            return ExitCode.UNWRITABLE
        except MemoryError:  # below the budget railc_hil/app/limits_check.py allows: the process's own limit
            _error("error: out of memory: this process may use less than the 2 GiB a pass is allowed (ulimit -v?); "
                   "no drive is left enabled; shorten timing.duration or raise the limit")
            return ExitCode.USAGE
    except KeyboardInterrupt:  # before the run's own signal handling (which ends passes safely) began
        print("railc-hil: interrupted (Ctrl-C) during start-up; no drive was enabled", file=sys.stderr)
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
