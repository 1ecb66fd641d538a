"""rtctl: run, check, compare, tune and benchmark joint-control runs.

Every error rtctl expects ends as one line on stderr (``rtctl: error: ...``,
no traceback) and an exit code that tells a supervisor (the systemd unit)
whether retrying can help:

- 0: the run completed, or stopped on request (SIGTERM, SIGINT or SIGHUP
  stop the arm under feedback, SS1, then the drives are disabled; a second
  one cuts the torque at once; before the first tick nothing is enabled).  The whole signal
  policy of rtctl run: :mod:`rtctl.runtime.runner`.
- 1: a fault was latched during the run (the loop's safe stop; the reason on
  one line).  Not an exception: the run's summary carries the fault.
- 2: a bad invocation or config (:class:`ConfigError`, :class:`TrajectoryError`,
  a missing optional library, :class:`BackendUnavailable`, a bus interface
  python-can does not know or cannot load, an unreadable file): retrying
  does not help.
- 3: the hardware is unavailable at set-up (:class:`DriverError`: the CAN
  bus cannot be opened, a drive does not answer or cannot be enabled): it
  may be powered off, so the systemd unit retries with a back-off.
- 130: interrupted (SIGINT) before the run started: a command other than run,
  or rtctl run before it took the signals over (Python's start-up).
"""
from __future__ import annotations

import argparse
import signal
import sys
import time

from rtctl import __version__
from rtctl.model.errors import ConfigError, DriverError, RtctlError

_STARTED = time.perf_counter()

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_USAGE = 2            # argparse's own code for a bad invocation
EXIT_HARDWARE = 3
EXIT_REFUSED = 4          # rtctl ctl: the daemon refused the command (its reason on one line)
EXIT_INTERRUPTED = 130    # 128 + SIGINT, as a shell reports it

_EXIT_CODES = """\
exit codes:
  0    the run completed, or stopped on request (SIGTERM, SIGINT, SIGHUP: a controlled stop)
  1    a fault latched during a run (the reason on one line)
  2    bad invocation or config (bad file, key, value; a backend's library missing)
  3    hardware unavailable: the bus cannot be opened, a drive does not answer at set-up
  130  interrupted before the run started (Ctrl-C in the other commands)
"""

_TOP_EXAMPLES = """\
examples:
  rtctl run --duration 5                      # the paper's experiment, the first 5 s
  rtctl check config/can_udp.yaml             # validate a run file, open nothing
  rtctl keys loop                             # what a run file's loop section takes
  rtctl run --help                            # each command's options and examples
  rtctl --version
  python -m rtctl --version                   # the same command line without the script
"""

_RUN_EXAMPLES = """\
--duration inf (or a run file's loop.duration: .inf) runs until SIGTERM or SIGINT
(Ctrl-C); either stops the arm under control (SS1: the reference comes to rest
within motion.max_deceleration, the controller keeps running, the drives are
disabled once the arm is at rest), the telemetry is flushed, exit code 0.  A
second one during the stop cuts the torque at once; one
during the warm-up ends the run before any drive is enabled.  SIGHUP stops
the same way; SIGUSR1, SIGUSR2 and Ctrl-Z are ignored.

examples:
  rtctl run                                   # the paper's experiment: 20 s, simulated arm A
  rtctl run config/pelican.yaml --duration 5  # arm B, the first 5 s
  rtctl run --set driver.backend=analytic --set controller=config/controllers/pid.yaml
  rtctl run --duration 2 --set loop.period=0.001 --set robot.payload=1.0
  rtctl run --duration 2 --telemetry run.csv --summary-json run.json
  rtctl run --duration 2 --save-weights dnbs.npz   # keep what DNBS learned ...
  rtctl run --duration 2 --load-weights dnbs.npz   # ... and start the next run from it
  rtctl run --realtime --duration inf --set status.socket=/tmp/rtctl.sock
"""

_CHECK_EXAMPLES = """\
Builds every part of the run (driver, controller, trajectory, watchdogs) as
rtctl run would, but opens no bus and runs no tick; for a CAN run file
also its emulator section, which only rtctl emulate reads.

examples:
  rtctl check config/default.yaml
  rtctl check config/default.yaml --set loop.duration=5 --set robot.links.1.mass=4.5
  rtctl check config/can_udp.yaml
"""

_COMPARE_EXAMPLES = """\
examples:
  rtctl compare --duration 5
  rtctl compare --duration 5 --set driver.backend=analytic --summary-json compare.json
  rtctl compare --duration 5 --controller config/controllers/pid.yaml --controller config/controllers/dnbs.yaml
  rtctl compare --cases config/cases/heldout.yaml --duration 5
"""

_TUNE_EXAMPLES = """\
--engine builtin (the default) is the reproducible seeded search.  --engine optuna
(pip install 'rtctl[tune]') keeps a study in --storage (default: PATH.study.db
beside --out): the same command run again resumes it up to --budget, and the same
command with --storage postgresql://... on several machines joins one study.

examples:
  rtctl tune --space config/tuning/pid.yaml --out pid_tuned.yaml --budget 20 --jobs 2
  rtctl tune --space config/tuning/dnbs.yaml --out dnbs_tuned.yaml --budget 20 --json search.json
  rtctl tune --engine optuna --space config/tuning/pid.yaml --out pid_tuned.yaml --budget 20 --workers 2
"""

_STATUS_EXAMPLES = """\
The socket is the run file's status.socket; it exists only while a
--realtime run is going.  --watch asks again every --interval seconds
(default 1) until Ctrl-C, clearing the screen on a terminal; a query that
fails prints its one line, and the next one is tried all the same.

examples:
  rtctl status --socket /run/rtctl/arm/status.sock    # the systemd instance rtctl@arm
  rtctl status --socket /tmp/rtctl.sock --json
"""

_CTL_EXAMPLES = """\
NAME is the systemd instance (rtctl@NAME), whose command socket is
/run/rtctl/NAME/control.sock; --socket PATH names another (a run file's
commands.socket).  The commands:
  hold              bring the reference to rest and hold the arm there
  start             approach the configured trajectory's start, then play it
  stop              a controlled stop (SS1), then the drives are disabled
  move Q1 Q2 ...    approach a pose (rad, one angle per joint), then hold it
  play FILE.yaml    approach the start of the trajectory in FILE, then play
                    it (the file is read here, and checked by the daemon)
  reset             clear a latched fault whose cause is gone
  status            the live state, as rtctl status prints it (--json: raw)
The daemon accepts a command or refuses it by its state; a refused command
changes nothing.  An angle with an exponent and a minus sign (-1e-3) needs
-- before the angles.  The whole reference: docs/operator.md.

exit codes: 0 accepted; 4 refused by the daemon (its reason on one line);
2 a bad command line or no answer (no socket, a timeout, an unreadable file).

examples:
  rtctl ctl arm status
  rtctl ctl arm move 0.5 -0.3
  rtctl ctl arm play config/trajectories/setpoint.yaml
  rtctl ctl arm hold
  rtctl ctl arm start
  rtctl ctl arm stop
  rtctl ctl arm reset
  rtctl ctl --socket /tmp/rtctl-ctl.sock status --json
"""

_EMULATE_EXAMPLES = """\
The drives' protocol follows the run file's driver.backend (can_servo: CiA 402
drives, mit_servo: MIT-protocol motors); their own options (faults to inject,
rated torques, the arm's start) are the run file's emulator section (rtctl keys
emulator).

--control PATH also serves a Unix socket at PATH (root and this user only)
through which another process, e.g. a soak harness, sends one JSON line per
connection and reads one back: {"command": "identify"} (which drives these
are), {"command": "inject", "kind": "emcy", "joint": 1} (a fault of the
emulator section's kinds, now) or {"command": "record"} (what each drive
received and sent, its power-state transitions). The socket is removed at
exit. The whole protocol: docs/can.md.

examples:
  rtctl emulate config/can_udp.yaml &         # the drives, in the background
  rtctl run config/can_udp.yaml               # the daemon, through the bus
  kill %1                                     # stop the drives (SIGTERM)
  rtctl emulate config/can_udp.yaml --control /tmp/rtctl-emulator.sock &
"""

_KEYS_EXAMPLES = """\
SECTION is a dotted path: a section (loop, watchdogs, robot.links), every
backend of a tagged union (driver, controller, trajectory) or one of them
(driver.can_servo, controller.dnbs), the emulator section of both CAN
backends (emulator), or one key (loop.period).  A key is printed as a run
file and --set name it; [i] is a list index (--set robot.links.1.mass=4.5).

examples:
  rtctl keys                                  # every key of a run file
  rtctl keys loop
  rtctl keys driver.can_servo
  rtctl keys emulator
  rtctl keys robot.links --json
"""

_PLOT_EXAMPLES = """\
One PNG per quantity, a subplot per joint, as the paper's figures 3-6:
position.png, error.png, torque.png, timing.png, and dnbs.png (what DNBS
learned) and state.png (a run that left the state run) when they apply.
Needs matplotlib: pip install 'rtctl[plot]'.

examples:
  rtctl run --duration 20 --telemetry run.mcap    # the paper's experiment, recorded
  rtctl plot run.mcap                             # -> run-plots/
  rtctl plot run.mcap --out figures
  rtctl run --duration 2 --telemetry day.mcap --set telemetry.rotate_seconds=1   # day.mcap, day.1.mcap
  rtctl plot day.mcap day.1.mcap                  # one run's rotated files, oldest first -> day-plots/
"""

_REPORT_EXAMPLES = """\
One page: the run (robot, controller, trajectory, duration, clock), the
tracking table beside the paper's Table 1, the faults, the timing
percentiles and the figures of rtctl plot.  An .html page embeds the
figures (one file); an .md page links them in a folder beside it
(PAGE-figures/).

examples:
  rtctl run --duration 20 --telemetry run.mcap    # the paper's experiment, recorded
  rtctl report run.mcap                           # -> run-report.html
  rtctl report run.mcap --out run.md              # -> run.md and run-figures/
"""

_EXPORT_EXAMPLES = """\
The CSV is byte for byte what telemetry.format: csv writes for the same run:
the columns of the README's telemetry table, in that order.

examples:
  rtctl export run.mcap --csv                 # -> run.csv
  rtctl export telemetry-20261215-101500.mcap telemetry-20261215-101500.1.mcap --parquet --out day.parquet
"""

_RECORD_INFO_EXAMPLES = """\
A file cut short (the daemon was killed) has no summary: it is read up to its
last whole chunk, and its faults are read from the fault column.

examples:
  rtctl record-info run.mcap
  rtctl record-info /var/lib/rtctl/arm/telemetry-*.mcap --json
"""

_SOAK_EXAMPLES = """\
The daemon runs as the systemd unit runs it, against rtctl emulate of its run
file in a process of its own (or the real drives: a campaign of drives: bus,
operator commands and stops only). Exit 0 when every event got its expected
reaction and every invariant held, 1 naming the first that failed; Ctrl-C
ends the soak early and reports what ran. docs/soak.md.

examples:
  rtctl soak config/soak/ci.yaml --out soak-ci
  rtctl soak config/soak/rig_1h.yaml
"""

_BENCH_EXAMPLES = """\
examples:
  rtctl bench --quick
  rtctl bench --json bench.json
  rtctl bench --loop --rate 1000 --seconds 10 --priority 80
"""


def _subparser(sub, name: str, help: str, epilog: str) -> argparse.ArgumentParser:
    """A subcommand whose epilog (its examples) keeps its line breaks."""
    return sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".", epilog=epilog,
                          formatter_class=argparse.RawDescriptionHelpFormatter)


def _add_config_args(p: argparse.ArgumentParser, optional: bool) -> None:
    if optional:
        p.add_argument("config", nargs="?", help="run file (default: config/default.yaml)")
    else:
        p.add_argument("config", help="run file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set loop.duration=5 (repeatable; rtctl keys lists them)")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtctl", description=__doc__.splitlines()[0],
                                     epilog=_TOP_EXAMPLES + "\n" + _EXIT_CODES,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"rtctl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    run = _subparser(sub, "run", "run a config (default: the paper's experiment on the simulated arm)",
                     _RUN_EXAMPLES)
    _add_config_args(run, optional=True)
    run.add_argument("--duration", type=float, metavar="S",
                     help="run length in seconds; inf: until SIGTERM or SIGINT (default: the run file's)")
    run.add_argument("--realtime", action="store_true", help="keep real-time deadlines on the monotonic clock")
    run.add_argument("--telemetry", metavar="PATH.csv", help="write one CSV row per tick")
    run.add_argument("--summary-json", metavar="PATH", help="write the run's figures as JSON")
    run.add_argument("--load-weights", metavar="PATH.npz",
                     help="start the controller from saved weights (warm start; DNBS keeps the learned "
                          "terms and restarts its integrators unless controller.warm_start is all)")
    run.add_argument("--save-weights", metavar="PATH.npz", help="save the controller's weights at the end of the run")

    check = _subparser(sub, "check", "validate a config without running it", _CHECK_EXAMPLES)
    _add_config_args(check, optional=False)

    compare = _subparser(sub, "compare", "run every controller on the same plant and trajectory",
                         _COMPARE_EXAMPLES)
    _add_config_args(compare, optional=True)
    compare.add_argument("--controller", dest="profiles", action="append", metavar="FILE",
                         help="a controller profile to include (repeatable; default: one per type)")
    compare.add_argument("--duration", type=float, metavar="S", help="run length in seconds")
    compare.add_argument("--cases", metavar="FILE", help="run every profile on each case of FILE "
                         "(e.g. config/cases/heldout.yaml)")
    compare.add_argument("--summary-json", metavar="PATH", help="write every run's figures as JSON")

    tune = _subparser(sub, "tune", "search a controller's parameters on the simulated plant", _TUNE_EXAMPLES)
    _add_config_args(tune, optional=True)
    tune.add_argument("--space", required=True, metavar="FILE", help="search space (see config/tuning/)")
    tune.add_argument("--out", required=True, metavar="PATH.yaml", help="where to write the best profile")
    tune.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    tune.add_argument("--budget", type=int, help="candidates to evaluate (default: the space's)")
    tune.add_argument("--jobs", "--workers", type=int, default=2, metavar="N",
                      help="worker processes on this machine (default 2)")
    tune.add_argument("--json", metavar="PATH", help="write every candidate and its figures as JSON")
    tune.add_argument("--engine", choices=("builtin", "optuna"), default="builtin",
                      help="builtin: the seeded search (default); optuna: a study in --storage (TPE or CMA-ES, "
                           "pruning), resumable and shared over processes and machines")
    tune.add_argument("--sampler", choices=("tpe", "cmaes"), help="optuna's sampler (default tpe)")
    tune.add_argument("--storage", metavar="URL", help="optuna's study storage, a URL SQLAlchemy opens (default "
                      "sqlite:///PATH.study.db beside --out; postgresql://user:pass@host/db for many machines)")
    tune.add_argument("--study", metavar="NAME", help="optuna's study (default: named for the space, the run "
                      "file and a digest of the search's definition)")

    status = _subparser(sub, "status", "show a running daemon's live state", _STATUS_EXAMPLES)
    status.add_argument("--socket", required=True, metavar="PATH", help="the daemon's status socket")
    status.add_argument("--json", action="store_true", help="print the raw JSON snapshot")
    status.add_argument("--timeout", type=float, default=2.0, metavar="S",
                        help="give up after S seconds for the whole exchange (default 2)")
    status.add_argument("--watch", action="store_true", help="refresh until Ctrl-C")
    status.add_argument("--interval", type=float, default=1.0, metavar="S",
                        help="--watch: seconds between two queries (default 1, at least 0.1)")

    ctl = _subparser(sub, "ctl", "send an operator command to a running daemon", _CTL_EXAMPLES)
    ctl.usage = "rtctl ctl [-h] (NAME | --socket PATH) COMMAND [ARGS ...] [--json] [--timeout S]"
    ctl.add_argument("words", nargs="+", metavar="NAME COMMAND ARGS",
                     help="the instance (without --socket), the command and its arguments")
    ctl.add_argument("--socket", metavar="PATH", help="the daemon's command socket (instead of NAME)")
    ctl.add_argument("--json", action="store_true", help="status: print the raw JSON snapshot")
    ctl.add_argument("--timeout", type=float, default=3.0, metavar="S",
                     help="give up after S seconds for the whole exchange (default 3)")

    emulate = _subparser(sub, "emulate", "run the emulated drives of a can_servo or mit_servo run file until "
                                         "SIGTERM or SIGINT", _EMULATE_EXAMPLES)
    _add_config_args(emulate, optional=False)
    emulate.add_argument("--control", metavar="PATH", help="serve a control socket at PATH: identify, inject "
                                                           "faults, read the drives' record (see below)")

    keys = _subparser(sub, "keys", "list every config key with its type, unit, range, default and description",
                      _KEYS_EXAMPLES)
    keys.add_argument("section", nargs="?", metavar="SECTION", help="only the keys under this dotted path")
    keys.add_argument("--json", action="store_true", help="print the keys as a JSON list")

    plot = _subparser(sub, "plot", "draw a recording's figures as PNG files", _PLOT_EXAMPLES)
    plot.add_argument("recording", nargs="+", metavar="RECORDING",
                      help="a recording (.mcap or .csv); several: the files of one run, oldest first")
    plot.add_argument("--out", metavar="DIR", help="folder of the figures (default: the first RECORDING's name "
                                                   "with -plots, beside it: run.mcap -> run-plots/)")

    report = _subparser(sub, "report", "write one page about a recording (Markdown or HTML)", _REPORT_EXAMPLES)
    report.add_argument("recording", nargs="+", metavar="RECORDING",
                        help="a recording (.mcap or .csv); several: the files of one run, oldest first")
    report.add_argument("--out", metavar="PAGE.md|PAGE.html", help="the page (default: the first RECORDING's "
                                                                   "name with -report.html, beside it)")

    bench = _subparser(sub, "bench", "measure controller, plant, tick and run speed", _BENCH_EXAMPLES)
    bench.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions (for tests)")
    bench.add_argument("--loop", action="store_true", help="run the real-time loop beside cyclictest instead")
    bench.add_argument("--rate", type=float, default=400.0, help="--loop: loop rate in Hz (default 400)")
    bench.add_argument("--seconds", type=float, default=10.0, help="--loop: how long (default 10 s)")
    bench.add_argument("--priority", type=int, default=80, help="--loop: SCHED_FIFO priority (default 80)")

    export = _subparser(sub, "export", "write a recording as a table (CSV or Parquet)", _EXPORT_EXAMPLES)
    export.add_argument("recording", nargs="+", metavar="RECORDING",
                        help="a recording (.mcap or .csv); several: the files of one run, oldest first")
    kind = export.add_mutually_exclusive_group(required=True)
    kind.add_argument("--csv", dest="fmt", action="store_const", const="csv", help="today's CSV columns")
    kind.add_argument("--parquet", dest="fmt", action="store_const", const="parquet",
                      help="Parquet (needs pyarrow: pip install 'rtctl[parquet]')")
    export.add_argument("--out", metavar="PATH", help="the new file (default: the first RECORDING's name with "
                                                      ".csv or .parquet, beside it); never overwritten")

    info = _subparser(sub, "record-info", "print a recording's channels, duration, rows and faults",
                      _RECORD_INFO_EXAMPLES)
    info.add_argument("recording", nargs="+", metavar="RECORDING",
                      help="a recording (.mcap or .csv); several: the files of one run, oldest first")
    info.add_argument("--json", action="store_true", help="print it as JSON")

    soak = _subparser(sub, "soak", "run the daemon against its drives for a campaign of events, check the "
                                   "invariants, write a report", _SOAK_EXAMPLES)
    soak.add_argument("campaign", metavar="CAMPAIGN.yaml", help="the campaign (config/soak/)")
    soak.add_argument("--out", metavar="DIR", help="the report's folder (default: soak-NAME-YYYYmmdd-HHMMSS)")
    return parser


def _load(args):
    from rtctl.runtime.config import default_config_path, load_run
    path = args.config or default_config_path()
    return path, load_run(path, args.overrides)


def cmd_run(args) -> int:
    # Every signal is held back while the runner is imported (Numba and the kernels' modules: up to a
    # second or more), so that a SIGTERM now is no kill but a stop request, delivered to the run's
    # handlers once they are in.  They stay for the rest of the process (rtctl.runtime.runner).
    held = signal.pthread_sigmask(signal.SIG_BLOCK, signal.valid_signals())
    try:
        from rtctl.runtime import runner
        stop = runner.StopSignals()
        runner.install_signals(stop)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
    from rtctl.runtime.jsonfile import write_json
    from rtctl.runtime.output import emit
    from rtctl.tools.results import format_report
    path, cfg = _load(args)
    cfg = runner.with_overrides(cfg, args.duration, args.realtime, args.telemetry)
    emit(f"rtctl run {path}", sys.stdout)      # emit: a closed stdout does not end the run
    summary = runner.execute(runner.build(cfg), started=_STARTED, load_weights=args.load_weights,
                             save_weights=args.save_weights, stop=stop, progress=True)
    emit(format_report(summary), sys.stdout)
    for line in _limit_lines(summary):
        emit(line, sys.stdout)
    if args.summary_json:
        write_json(args.summary_json, summary)
    if summary["fault"]:                        # latched at the end (a fault the operator reset is in "faults")
        f = summary["fault"]
        where = f" on joint {f['joint']}" if f.get("joint") else ""
        emit(f"rtctl: stopped on fault: {f['reason']}{where} at tick {f['tick']}: {f['detail']}")
        return EXIT_FAULT
    if summary["stop"]:
        emit(f"rtctl: stopped on request {_how_stopped(summary)}")
    return EXIT_OK


def _limit_lines(summary: dict) -> list[str]:
    """One line per joint that spent ticks at a limit (the summary's ticks_at_limit): at which, how many
    ticks and what share of the run's."""
    lines, ticks = [], max(summary["ticks"], 1)
    for i, joint in enumerate(summary["joints"]):
        at = {key: n for key, n in joint.get("ticks_at_limit", {}).items() if n}
        if at:
            lines.append(f"joint {i + 1} at a limit: " + ", ".join(f"{key} {n} ticks ({n / ticks:.1%})"
                                                                 for key, n in at.items()))
    return lines


def _how_stopped(summary: dict) -> str:
    """The end of the line for a requested stop: when, and how the torque came off."""
    if summary["ticks"] == 0:
        return "before the first tick (no drive was enabled)"
    at = f"at tick {summary['stop']['tick']}"
    action, ticks = summary["safe_stop"]["action"], summary["safe_stop"]["stop_ticks"]
    if action == "ss1":
        return f"{at} (controlled stop: at rest after {ticks} ticks, then torque off)"
    if action == "ss1_timeout":
        return f"{at} (controlled stop: not at rest within safe_stop.stop_timeout, torque off after {ticks} ticks)"
    if action == "ss1_cut":
        return f"{at} (controlled stop cut short after {ticks} ticks: torque off at once)"
    if action is None:
        return f"{at} (the drives stay enabled until the end of the run)"
    return f"{at} (torque off at once)"


def cmd_check(args) -> int:
    from rtctl.runtime import runner
    from rtctl.runtime.feasibility import velocity_warnings
    from rtctl.tools.emulate import EMULATORS, emulator_options
    path, cfg = _load(args)
    parts = runner.build(cfg)
    if cfg.driver.name in EMULATORS:       # the emulated drives' section, which rtctl run leaves out
        emulator_options(path, args.overrides, cfg.driver.name, cfg.robot.n_joints)
    for warning in (*parts.warnings, *velocity_warnings(cfg, parts.controller)):
        print(f"rtctl: warning: {warning}", file=sys.stderr)
    print(f"{path}: ok ({cfg.robot.name}, {parts.cfg.robot.n_joints} joints, {cfg.driver.name} backend, "
          f"{cfg.controller.name} controller, {cfg.trajectory.name} trajectory, "
          f"{'until stopped' if parts.n_ticks is None else f'{parts.n_ticks} ticks'} at {cfg.loop.period * 1e3:g} ms)")
    return EXIT_OK


def cmd_compare(args) -> int:
    from pathlib import Path

    from rtctl.runtime.config import default_config_path
    from rtctl.runtime.jsonfile import write_json
    from rtctl.tools.compare import (
        compare,
        compare_cases,
        format_cases,
        format_comparison,
        load_cases,
    )
    path = Path(args.config or default_config_path())
    profiles = [Path(p) for p in args.profiles] if args.profiles else None
    if args.cases:
        results = compare_cases(path, args.overrides, load_cases(Path(args.cases)), profiles, args.duration)
        print(format_cases(results))
        if args.summary_json:
            write_json(args.summary_json, {"cases": results})
        return EXIT_OK
    rows = compare(path, args.overrides, profiles, args.duration)
    print(format_comparison(rows))
    if args.summary_json:
        write_json(args.summary_json, {"runs": rows})
    return EXIT_OK


def cmd_tune(args) -> int:
    from pathlib import Path

    from rtctl.runtime.config import default_config_path
    from rtctl.runtime.jsonfile import write_json
    from rtctl.tools.tune import search, write_profile
    path = Path(args.config or default_config_path())
    if args.jobs < 1 or (args.budget is not None and args.budget < 1):
        raise RtctlError("--jobs and --budget must be at least 1")
    command = "rtctl " + " ".join(sys.argv[1:])
    if args.engine == "optuna":
        from rtctl.tools.tune_optuna import tune
        result = tune(path, Path(args.space), args.overrides, Path(args.out), args.seed, args.jobs, args.budget,
                      args.sampler or "tpe", args.storage, args.study, command)
    elif args.sampler or args.storage or args.study:
        raise RtctlError("--sampler, --storage and --study are for --engine optuna")
    else:
        result = search(path, Path(args.space), args.overrides, args.seed, args.jobs, args.budget)
    write_profile(result, Path(args.out), command)
    best = result["best"]
    print(f"best score {best['score']:.3f}: " + " ".join(f"{k}={v:.6g}" for k, v in best["values"].items()))
    print(f"wrote {args.out}")
    if args.json:
        write_json(args.json, result)
    return EXIT_OK


def cmd_status(args) -> int:
    import json

    from rtctl.runtime.status import format_status, query
    if args.watch:
        return _watch_status(args)
    snapshot = query(args.socket, args.timeout)
    print(json.dumps(snapshot, indent=2) if args.json else format_status(snapshot))
    return EXIT_OK


def _watch_status(args) -> int:
    """rtctl status --watch: a query every --interval seconds until Ctrl-C (exit 0), or until the
    reader of stdout goes; a failed query prints its one line and the watch goes on."""
    import json
    import math
    import os

    from rtctl.runtime.status import format_status, query
    if not (math.isfinite(args.interval) and args.interval >= 0.1):
        raise RtctlError(f"--interval must be at least 0.1 s, got {args.interval:g}")
    clear = "\x1b[H\x1b[2J" if sys.stdout.isatty() else ""
    due = time.monotonic()
    try:
        while True:
            try:
                snapshot = query(args.socket, args.timeout)
                text, error = json.dumps(snapshot, indent=2) if args.json else format_status(snapshot), None
            except RtctlError as exc:
                text, error = "", f"rtctl: error: {exc}"
            try:
                print(clear + text, end="\n" if text else "", flush=True)
            except BrokenPipeError:         # rtctl status --watch | head: the reader has read enough
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                return EXIT_OK
            if error:
                print(error, file=sys.stderr, flush=True)
            due = max(due + args.interval, time.monotonic())
            time.sleep(max(due - time.monotonic(), 0.0))
    except KeyboardInterrupt:
        return EXIT_OK


def cmd_ctl(args) -> int:
    import json

    from rtctl.runtime.commands import build_request, format_reply, instance_socket, send_command
    from rtctl.runtime.status import format_status
    words = list(args.words)
    if args.socket is None:
        if len(words) < 2:
            raise RtctlError("rtctl ctl needs NAME COMMAND (the instance rtctl@NAME), or --socket PATH COMMAND")
        path = instance_socket(words.pop(0))
    else:
        path = args.socket
    command, rest = words[0], words[1:]
    if args.json and command != "status":
        raise RtctlError("--json is for the status command only")
    reply = send_command(path, build_request(command, rest), args.timeout)
    if reply["ok"] and "status" in reply:
        snapshot = reply["status"]
        print(json.dumps(snapshot, indent=2) if args.json else format_status(snapshot))
        return EXIT_OK
    if reply["ok"]:
        print(format_reply(reply))
        return EXIT_OK
    print(f"rtctl: {format_reply(reply)}", file=sys.stderr)
    return EXIT_REFUSED


def cmd_emulate(args) -> int:
    from rtctl.tools.emulate import serve
    return serve(args.config, args.overrides, lambda message: print(f"rtctl emulate: {message}", file=sys.stderr,
                                                                    flush=True), control=args.control)


def cmd_keys(args) -> int:
    from rtctl.runtime.output import emit
    from rtctl.tools.keys import main as keys
    emit(keys(args.section, args.json), sys.stdout)     # rtctl keys | head: the reader has read enough
    return EXIT_OK


def cmd_plot(args) -> int:
    from pathlib import Path

    from rtctl.runtime.recording import open_recordings
    from rtctl.tools.plot import plot_recording
    first = Path(args.recording[0])
    out = Path(args.out) if args.out else first.with_name(first.stem + "-plots")
    for path in plot_recording(open_recordings(args.recording), out):
        print(path)
    return EXIT_OK


def cmd_report(args) -> int:
    from pathlib import Path

    from rtctl.runtime.recording import open_recordings
    from rtctl.tools.plot import MISSING_MATPLOTLIB, available
    from rtctl.tools.report import report_format, write_report
    first = Path(args.recording[0])
    out = Path(args.out) if args.out else first.with_name(first.stem + "-report.html")
    fmt = report_format(out)                # a bad --out is refused before the recording is read
    if not available():
        print(f"rtctl: warning: the page has no figures: {MISSING_MATPLOTLIB}", file=sys.stderr)
    for path in write_report(open_recordings(args.recording), out, fmt):
        print(path)
    return EXIT_OK


def cmd_export(args) -> int:
    from pathlib import Path

    from rtctl.runtime.recording import open_recordings
    from rtctl.tools.export import export
    first = Path(args.recording[0])
    out = args.out or str(first.with_suffix("." + args.fmt))
    print(export(open_recordings(args.recording), out, args.fmt))
    return EXIT_OK


def cmd_record_info(args) -> int:
    import json

    from rtctl.runtime.recording import open_recordings
    from rtctl.tools.export import format_info, info
    d = info(open_recordings(args.recording))
    print(json.dumps(d, indent=2) if args.json else format_info(d))
    return EXIT_OK


def cmd_soak(args) -> int:
    from pathlib import Path

    from rtctl.tools.soak.run import soak
    out = Path(args.out or time.strftime(f"soak-{Path(args.campaign).stem}-%Y%m%d-%H%M%S"))
    result = soak(args.campaign, out, log=lambda line: print(line, flush=True))
    print(f"report: {out / 'report.md'}")
    if result["interrupted"]:
        print("rtctl: soak interrupted: the report covers what ran", file=sys.stderr)
        return EXIT_INTERRUPTED
    if not result["ok"]:
        print(f"rtctl: soak failed: {result['first_failure']}", file=sys.stderr)
        return EXIT_FAULT
    return EXIT_OK


def cmd_bench(args) -> int:
    from rtctl.tools import bench
    return bench.main(args)


COMMANDS = {"run": cmd_run, "check": cmd_check, "compare": cmd_compare, "tune": cmd_tune, "status": cmd_status,
            "ctl": cmd_ctl, "emulate": cmd_emulate, "keys": cmd_keys, "bench": cmd_bench, "plot": cmd_plot,
            "report": cmd_report, "export": cmd_export, "record-info": cmd_record_info,
            "soak": cmd_soak}


def exit_code(error: RtctlError) -> int:
    """3 for hardware that is unavailable at set-up, 2 for everything else a user can get wrong
    (a ConfigError first: a bus python-can refuses is both, and no retry mends it)."""
    if isinstance(error, DriverError) and not isinstance(error, ConfigError):
        return EXIT_HARDWARE
    return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except RtctlError as exc:
        print(f"rtctl: error: {exc}", file=sys.stderr)
        return exit_code(exc)
    except OSError as exc:          # a file the command was given cannot be read or written
        print(f"rtctl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:       # SIGINT before the loop took it over as a stop request
        print("rtctl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
