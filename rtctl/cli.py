"""``rtctl``: run, check and benchmark joint-control runs.

Every error rtctl expects (bad config, bad file, unavailable backend, a
fault during the run) ends as one line on stderr and a non-zero exit code:
2 for a bad invocation or config, 1 for a run that stopped on a fault.  A
run stopped by SIGTERM or SIGINT ramps the torque down (SS1) and exits 0.
"""
from __future__ import annotations

import argparse
import sys
import time

from rtctl.model.errors import RtctlError

_STARTED = time.perf_counter()


def _add_config_args(p: argparse.ArgumentParser, optional: bool) -> None:
    if optional:
        p.add_argument("config", nargs="?", help="run file (default: config/default.yaml)")
    else:
        p.add_argument("config", help="run file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set controller.eta=0.5 (repeatable)")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtctl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a config (default: the paper's experiment on the simulated arm)")
    _add_config_args(run, optional=True)
    run.add_argument("--duration", type=float, metavar="S", help="run length in seconds")
    run.add_argument("--realtime", action="store_true", help="keep real-time deadlines on the monotonic clock")
    run.add_argument("--telemetry", metavar="PATH.csv", help="write one CSV row per tick")
    run.add_argument("--summary-json", metavar="PATH", help="write the run's figures as JSON")
    run.add_argument("--load-weights", metavar="PATH.npz",
                     help="start the controller from saved weights (warm start; DNBS keeps the learned "
                          "terms and restarts its integrators unless controller.warm_start is 'all')")
    run.add_argument("--save-weights", metavar="PATH.npz", help="save the controller's weights at the end of the run")

    check = sub.add_parser("check", help="validate a config without running it")
    _add_config_args(check, optional=False)

    compare = sub.add_parser("compare", help="run every controller on the same plant and trajectory")
    _add_config_args(compare, optional=True)
    compare.add_argument("--controller", dest="profiles", action="append", metavar="FILE",
                         help="a controller profile to include (repeatable; default: one per type)")
    compare.add_argument("--duration", type=float, metavar="S", help="run length in seconds")
    compare.add_argument("--cases", metavar="FILE", help="run every profile on each case of FILE "
                         "(e.g. config/cases/heldout.yaml)")
    compare.add_argument("--summary-json", metavar="PATH", help="write every run's figures as JSON")

    tune = sub.add_parser("tune", help="search a controller's parameters on the simulated plant")
    _add_config_args(tune, optional=True)
    tune.add_argument("--space", required=True, metavar="FILE", help="search space (see config/tuning/)")
    tune.add_argument("--out", required=True, metavar="PATH.yaml", help="where to write the best profile")
    tune.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    tune.add_argument("--budget", type=int, help="candidates to evaluate (default: the space's)")
    tune.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    tune.add_argument("--json", metavar="PATH", help="write every candidate and its figures as JSON")

    status = sub.add_parser("status", help="show a running daemon's live state")
    status.add_argument("--socket", required=True, metavar="PATH", help="the daemon's status.socket")
    status.add_argument("--json", action="store_true", help="print the raw JSON snapshot")

    emulate = sub.add_parser("emulate", help="run the CiA 402 drive emulator of a can_servo run file until "
                                             "SIGTERM/SIGINT")
    _add_config_args(emulate, optional=False)

    bench = sub.add_parser("bench", help="measure controller, plant, tick and run speed")
    bench.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions (for tests)")
    bench.add_argument("--loop", action="store_true", help="run the real-time loop beside cyclictest instead")
    bench.add_argument("--rate", type=float, default=400.0, help="--loop: loop rate in Hz (default 400)")
    bench.add_argument("--seconds", type=float, default=10.0, help="--loop: how long (default 10 s)")
    bench.add_argument("--priority", type=int, default=80, help="--loop: SCHED_FIFO priority (default 80)")
    return parser


def _load(args):
    from rtctl.runtime.config import default_config_path, load_run
    path = args.config or default_config_path()
    return path, load_run(path, args.overrides)


def cmd_run(args) -> int:
    from rtctl.runtime import runner
    from rtctl.runtime.jsonfile import write_json
    from rtctl.tools.results import format_report
    path, cfg = _load(args)
    cfg = runner.with_overrides(cfg, args.duration, args.realtime, args.telemetry)
    print(f"rtctl run {path}", flush=True)
    summary = runner.execute(runner.build(cfg), started=_STARTED, load_weights=args.load_weights,
                             save_weights=args.save_weights)
    print(format_report(summary))
    if args.summary_json:
        write_json(args.summary_json, summary)
    if summary["faults"]:
        f = summary["faults"][0]
        print(f"rtctl: stopped on fault: {f['reason']} at tick {f['tick']}: {f['detail']}", file=sys.stderr)
        return 1
    if summary["stop"]:
        print(f"rtctl: stopped on request at tick {summary['stop']['tick']} (controlled stop)", file=sys.stderr)
    return 0


def cmd_check(args) -> int:
    from rtctl.runtime import runner
    path, cfg = _load(args)
    parts = runner.build(cfg)
    print(f"{path}: ok ({cfg.robot.name}, {parts.cfg.robot.n_joints} joints, {cfg.driver.name} backend, "
          f"{cfg.controller.name} controller, {cfg.trajectory.name} trajectory, "
          f"{'until stopped' if parts.n_ticks is None else f'{parts.n_ticks} ticks'} at {cfg.loop.period * 1e3:g} ms)")
    return 0


def cmd_compare(args) -> int:
    from pathlib import Path

    from rtctl.tools.compare import compare, compare_cases, format_cases, format_comparison, load_cases
    from rtctl.runtime.config import default_config_path
    from rtctl.runtime.jsonfile import write_json
    path = Path(args.config or default_config_path())
    profiles = [Path(p) for p in args.profiles] if args.profiles else None
    if args.cases:
        results = compare_cases(path, args.overrides, load_cases(Path(args.cases)), profiles, args.duration)
        print(format_cases(results))
        if args.summary_json:
            write_json(args.summary_json, {"cases": results})
        return 0
    rows = compare(path, args.overrides, profiles, args.duration)
    print(format_comparison(rows))
    if args.summary_json:
        write_json(args.summary_json, {"runs": rows})
    return 0


def cmd_tune(args) -> int:
    from pathlib import Path

    from rtctl.runtime.config import default_config_path
    from rtctl.runtime.jsonfile import write_json
    from rtctl.tools.tune import search, write_profile
    path = Path(args.config or default_config_path())
    if args.jobs < 1 or (args.budget is not None and args.budget < 1):
        raise RtctlError("--jobs and --budget must be at least 1")
    result = search(path, Path(args.space), args.overrides, args.seed, args.jobs, args.budget)
    write_profile(result, Path(args.out), "rtctl " + " ".join(sys.argv[1:]))
    best = result["best"]
    print(f"best score {best['score']:.3f}: " + " ".join(f"{k}={v:.6g}" for k, v in best["values"].items()))
    print(f"wrote {args.out}")
    if args.json:
        write_json(args.json, result)
    return 0


def cmd_status(args) -> int:
    import json

    from rtctl.runtime.status import format_status, query
    snapshot = query(args.socket)
    print(json.dumps(snapshot, indent=2) if args.json else format_status(snapshot))
    return 0


def cmd_emulate(args) -> int:
    from rtctl.tools.emulate import serve
    return serve(args.config, args.overrides, lambda message: print(f"rtctl emulate: {message}", file=sys.stderr,
                                                                    flush=True))


def cmd_bench(args) -> int:
    from rtctl.tools import bench
    return bench.main(args)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        commands = {"run": cmd_run, "check": cmd_check, "compare": cmd_compare, "tune": cmd_tune,
                    "status": cmd_status, "bench": cmd_bench,
                    "emulate": cmd_emulate}
        return commands[args.command](args)
    except RtctlError as exc:
        print(f"rtctl: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"rtctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rtctl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
