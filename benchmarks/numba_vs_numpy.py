"""The Numba DNBS step against the test suite's plain-numpy reference: ``python benchmarks/numba_vs_numpy.py``.

Times one DNBS step for all joints of the default run, called from Python,
in the Numba kernel and in ``tests/dnbs_reference.py`` (the oracle the
tests check the kernel against), and prints both medians and their ratio.
Runs against the installed rtctl; the reference comes from this checkout.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from rtctl.control import controller_class
from rtctl.model.trajectory import REF_WIDTH
from rtctl.runtime.config import default_config_path, load_run

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from dnbs_reference import ReferenceDNBS  # noqa: E402  (the test oracle, from the checkout)


def median_us(fn, n: int) -> float:
    samples = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        samples[i] = time.perf_counter_ns() - t0
    return float(np.median(samples)) / 1e3


def figures(n: int) -> dict:
    cfg = load_run(default_config_path())
    if cfg.controller.name != "dnbs":
        raise SystemExit(f"the default run's controller is {cfg.controller.name}, not dnbs")
    ctl = controller_class("dnbs")(cfg.robot, cfg.controller.params, cfg.loop.period)
    ctl.warmup()
    reference = ReferenceDNBS(ctl)
    rng = np.random.default_rng(1)
    nj = cfg.robot.n_joints
    q, dq, ref, tau = rng.normal(0, 0.3, nj), rng.normal(0, 0.3, nj), rng.normal(0, 0.3, (nj, REF_WIDTH)), np.zeros(nj)
    numba = median_us(lambda: ctl.step(q, dq, ref, tau), n)
    numpy = median_us(lambda: reference.step(q, dq, ref), max(200, n // 20))
    return {"n_joints": nj, "numba_step_us": numba, "numpy_step_us": numpy, "numba_vs_numpy_x": numpy / numba}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=20000, help="Numba calls timed (numpy: a twentieth)")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    args = p.parse_args()
    f = figures(args.calls)
    print(f"DNBS step, {f['n_joints']} joints: Numba median {f['numba_step_us']:.2f} us, numpy reference "
          f"{f['numpy_step_us']:.2f} us: {f['numba_vs_numpy_x']:.1f}x faster")
    if args.json:
        Path(args.json).write_text(json.dumps(f, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
