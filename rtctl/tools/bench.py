"""``rtctl bench``: how fast each part of a tick is, measured, not asserted.

``rtctl bench --loop`` instead runs the loop in real time beside cyclictest
and compares their wake-up latencies (issue 4's figures).

Figures (microseconds unless named otherwise; median and 99th percentile):
  controller_step_us   one controller step for all joints, called from Python
  plant_step_us        one plant step (read + write) per simulated backend
  tick_us              one whole loop tick with the pymunk plant
  sim_speed_x          simulated seconds per wall second of the default run, per backend
  startup_s            process start to the first tick, cold (empty Numba cache) and warm
The Numba DNBS step against the test suite's numpy reference is
``python benchmarks/numba_vs_numpy.py``.
Targets (issue 2): controller step for two joints <= 5 us, tick with pymunk
<= 100 us, the default run >= 25x real time with pymunk and >= 200x with the
analytic plant.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rtctl.control import controller_class
from rtctl.drivers import driver_class
from rtctl.drivers.base import Measurement
from rtctl.model.schema import Selected
from rtctl.model.trajectory import REF_WIDTH
from rtctl.runtime import runner
from rtctl.runtime.config import default_config_path, load_run, yaml_number
from rtctl.runtime.jsonfile import write_json

TARGETS = {"controller_step_us": 5.0, "tick_us": 100.0, "sim_speed_x": {"pymunk": 25.0, "analytic": 200.0}}


def _percentiles(samples_ns) -> dict:
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99))}


def _time_calls(fn, n: int) -> dict:
    clock = time.perf_counter_ns
    samples = np.empty(n)
    for i in range(n):
        t0 = clock()
        fn()
        samples[i] = clock() - t0
    return _percentiles(samples)


def bench_controller(cfg, n: int) -> dict:
    ctl = controller_class(cfg.controller.name)(cfg.robot, cfg.controller.params, cfg.loop.period)
    ctl.warmup()
    rng = np.random.default_rng(0)
    q, dq = rng.normal(0, 0.3, cfg.robot.n_joints), rng.normal(0, 0.3, cfg.robot.n_joints)
    ref, tau = rng.normal(0, 0.3, (cfg.robot.n_joints, REF_WIDTH)), np.zeros(cfg.robot.n_joints)
    return _time_calls(lambda: ctl.step(q, dq, ref, tau), n)


def bench_plant(cfg, backend: str, n: int) -> dict:
    plant = driver_class(backend)(cfg.robot, cfg.loop.period, driver_class(backend).Options())
    meas, tau = Measurement(cfg.robot.n_joints), np.full(cfg.robot.n_joints, 1.0)
    with plant:
        plant.enable()
        for _ in range(10):
            plant.read(meas)
            plant.write(tau)
        return _time_calls(lambda: (plant.read(meas), plant.write(tau)), n)


def bench_tick(cfg, n: int) -> dict:
    """Whole ticks of the default run on the pymunk plant, timed one by one."""
    from rtctl.runtime.clock import SimulatedClock
    cfg = replace(cfg, driver=Selected("pymunk", driver_class("pymunk").Options()))
    parts = runner.build(cfg)
    parts.controller.warmup()
    drv = parts.driver
    loop = runner.make_loop(parts, SimulatedClock(cfg.loop.period))
    loop.warmup()
    clock = time.perf_counter_ns
    samples = np.empty(n)
    with drv:
        drv.enable()
        for k in range(n):
            t0 = clock()
            loop.tick(k)
            samples[k] = clock() - t0
    return _percentiles(samples)


def bench_run_speed(cfg, backend: str) -> float:
    cfg = replace(cfg, driver=Selected(backend, driver_class(backend).Options()))
    return runner.execute(runner.build(cfg))["sim_speed_x"]


def bench_startup() -> dict:
    """Seconds from process start to the first tick, with an empty Numba cache and then a filled one."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold", "warm"):
            summary = Path(cache) / f"{label}.json"
            cmd = [sys.executable, "-m", "rtctl", "run", str(Path(default_config_path()).resolve()),
                   "--duration", "0.01", "--summary-json", str(summary)]
            # run from the cache folder: a checkout in the working directory would shadow the installed rtctl
            subprocess.run(cmd, env=env, cwd=cache, check=True, capture_output=True)
            out[label] = json.loads(summary.read_text())["startup_s"]
    return out


def main(args) -> int:
    if args.loop:
        figures = bench_loop(args)
        print(format_loop_bench(figures))
        if args.json:
            write_json(args.json, figures)
        return 0
    cfg = load_run(default_config_path())
    n = 2000 if args.quick else 20000
    figures = {
        "controller": cfg.controller.name,
        "n_joints": cfg.robot.n_joints,
        "controller_step_us": bench_controller(cfg, n),
        "plant_step_us": {b: bench_plant(cfg, b, n // 4) for b in ("pymunk", "analytic")},
        "tick_us": bench_tick(cfg, n // 4),
        "sim_speed_x": {b: bench_run_speed(cfg, b) for b in ("pymunk", "analytic")},
        "startup_s": bench_startup(),
        "targets": TARGETS,
    }
    print(format_bench(figures))
    if args.json:
        write_json(args.json, figures)
    return 0


def format_bench(f: dict) -> str:
    def pct(d):
        return f"median {d['median']:8.2f} us   p99 {d['p99']:8.2f} us"
    lines = [f"controller step ({f['controller']}, {f['n_joints']} joints)  {pct(f['controller_step_us'])}"
             f"   target <= {TARGETS['controller_step_us']:g} us"]
    for b, d in f["plant_step_us"].items():
        lines.append(f"plant step ({b}){'':<{22 - len(b)}}{pct(d)}")
    lines.append(f"whole tick (pymunk)          {pct(f['tick_us'])}   target <= {TARGETS['tick_us']:g} us")
    for b, x in f["sim_speed_x"].items():
        lines.append(f"default run ({b}){'':<{21 - len(b)}}{x:8.1f}x real time   target >= "
                     f"{TARGETS['sim_speed_x'][b]:g}x")
    s = f["startup_s"]
    lines.append(f"start-up to first tick       cold {s['cold']:.2f} s   warm {s['warm']:.2f} s")
    return "\n".join(lines)


# ------------------------------------------------------------- bench --loop
def _cyclictest(period_us: int, seconds: float, priority: int, cpu: int | None):
    """Start Debian's cyclictest (rt-tests) for the same period and priority; None if absent."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    loops = max(1, int(seconds * 1e6 / period_us))
    cmd = [exe, "-m", "-q", "-p", str(priority), "-i", str(period_us), "-l", str(loops), "-h", "20000", "-t", "1"]
    if cpu is not None:
        cmd += ["-a", str(cpu)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _cyclictest_figures(output: str) -> dict:
    """p50, p99 and max (us) from cyclictest's histogram output (1 us bins, plus overflows)."""
    counts = {}
    maximum = None
    for line in output.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0].isdigit() and parts[1].isdigit():
            counts[int(parts[0])] = int(parts[1])
        elif line.startswith("# Max Latencies:"):
            maximum = float(line.split(":")[1].split()[0])
    lat = np.array(sorted(counts))
    n = np.array([counts[k] for k in lat])
    total = n.sum()
    if total == 0:
        return {"p50": math.nan, "p99": math.nan, "max": maximum}
    cum = np.cumsum(n)

    def pct(p):
        i = int(np.searchsorted(cum, math.ceil(p / 100 * total)))
        return float(lat[i]) if i < len(lat) else float(maximum)
    return {"p50": pct(50), "p99": pct(99), "max": maximum, "samples": int(total)}


def bench_loop(args) -> dict:
    """The loop in real time at args.rate for args.seconds, beside cyclictest on the other CPU."""
    period = 1.0 / args.rate
    cpus = sorted(os.sched_getaffinity(0))
    loop_cpu, test_cpu = (cpus[0], cpus[1]) if len(cpus) > 1 else (None, None)
    overrides = [f"loop.period={yaml_number(period)}", f"realtime.priority={args.priority}",
                 "watchdogs.max_consecutive_overruns=1000000000", "watchdogs.overrun_threshold=1000000000"]
    if loop_cpu is not None:
        overrides.append(f"realtime.cpus=[{loop_cpu}]")
    cfg = runner.with_overrides(load_run(default_config_path(), overrides), args.seconds, realtime=True)
    parts = runner.build(cfg)
    cyclic = _cyclictest(int(round(period * 1e6)), args.seconds, args.priority, test_cpu)
    summary = runner.execute(parts, log=lambda message: print(f"  {message}"))
    ct = {"p50": math.nan, "p99": math.nan, "max": math.nan}
    if cyclic is not None:
        out, _ = cyclic.communicate(timeout=args.seconds + 60)
        ct = _cyclictest_figures(out)
    wake = summary["timing"]["wake_us"]
    return {"rate_hz": args.rate, "seconds": args.seconds, "priority": args.priority,
            "p50_us": wake["p50"], "p99_us": wake["p99"], "p99.9_us": wake["p99.9"], "max_us": wake["max"],
            "overruns": summary["overruns"], "ticks": summary["ticks"],
            "compute_us": summary["timing"]["compute_us"],
            "cyclictest_p50_us": ct["p50"], "cyclictest_p99_us": ct["p99"], "cyclictest_max_us": ct["max"],
            "p99_ratio": wake["p99"] / ct["p99"] if ct["p99"] else math.nan,
            "cyclictest_above_period": (ct["max"] or 0) > period * 1e6,
            "realtime": summary["realtime"]}


def format_loop_bench(f: dict) -> str:
    c = f["compute_us"]
    return "\n".join([
        f"loop at {f['rate_hz']:g} Hz for {f['seconds']:g} s, SCHED_FIFO priority {f['priority']} (pymunk plant)",
        f"  rtctl wake-up latency   p50 {f['p50_us']:8.1f}  p99 {f['p99_us']:8.1f}  p99.9 {f['p99.9_us']:8.1f}"
        f"  max {f['max_us']:8.1f} us",
        f"  rtctl compute time      p50 {c['p50']:8.1f}  p99 {c['p99']:8.1f}  max {c['max']:8.1f} us",
        f"  cyclictest latency      p50 {f['cyclictest_p50_us']:8.1f}  p99 {f['cyclictest_p99_us']:8.1f}"
        f"  {'':17}max {f['cyclictest_max_us'] or math.nan:8.1f} us",
        f"  p99 ratio rtctl / cyclictest {f['p99_ratio']:.2f} (target <= 1.5); "
        f"{f['overruns']} overruns in {f['ticks']} ticks; cyclictest "
        f"{'saw' if f['cyclictest_above_period'] else 'did not see'} a latency above the period",
    ])
