"""Tracking through the MIT protocol against the direct plant: ``python benchmarks/mit_tracking.py``.

Runs a mit_servo run file (on a ``virtual`` bus) against the MIT motor
emulator in a thread of the same process, then the same run on the direct
pymunk backend, and prints per joint the RMS of the measured error and of
the exact angle's (the emulator records the exact q after every step), with
the peak torques.  Works against an installed rtctl (from a checkout or not).

    python benchmarks/mit_tracking.py [CONFIG [DURATION [KEY=VALUE ...]]] [--json PATH]

CONFIG defaults to the installed config/mit_virtual.yaml, DURATION to 2 s.
"""
from __future__ import annotations

import argparse
import json
import time
from importlib import resources

import numpy as np

from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.tools.emulate import build_emulator


def tracking_figures(config: str, duration: float, overrides: tuple[str, ...] = ()) -> dict:
    """The run of ``config`` through the emulated motors, next to the direct pymunk backend."""
    sets = [f"driver.bus.channel=mit_figures_{time.monotonic_ns()}", f"loop.duration={duration}", *overrides]
    cfg = load_run(config, sets)
    parts = runner.build(cfg)
    emulator = build_emulator(config, sets)
    emulator.trace = []
    emulator.start()
    try:
        through = runner.execute(parts, log=lambda message: None)
    finally:
        emulator.stop()
    n = cfg.robot.n_joints
    ref = np.zeros((n, 8))
    err = np.zeros((through["ticks"], n))
    for k in range(through["ticks"]):
        parts.trajectory.evaluate(k, ref)
        err[k] = emulator.trace[k] - ref[:, 0]
    direct_cfg = runner.with_overrides(load_run(config, [*overrides, "driver={backend: pymunk}"]), duration)
    direct = runner.execute(runner.build(direct_cfg), log=lambda message: None)
    return {"mit_rms": [j["rms"] for j in through["joints"]],
            "mit_rms_exact": [float(v) for v in np.sqrt(np.mean(err ** 2, axis=0))],
            "direct_rms": [j["rms"] for j in direct["joints"]],
            "direct_rms_exact": [j["rms_true"] for j in direct["joints"]],
            "mit_max_abs_tau": [j["max_abs_tau"] for j in through["joints"]],
            "direct_max_abs_tau": [j["max_abs_tau"] for j in direct["joints"]],
            "faults": through["faults"] + direct["faults"]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(resources.files("rtctl.bundled_config") / "mit_virtual.yaml"))
    p.add_argument("duration", nargs="?", type=float, default=2.0)
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    args = p.parse_args()
    figures = tracking_figures(args.config, args.duration, tuple(args.overrides))
    for key, value in figures.items():
        print(f"{key:20s} {value}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    return 1 if figures["faults"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
