"""Safe transitions on the pymunk plant (issue 11): ``python benchmarks/safe_transitions.py``.

Drives the loop tick by tick on the simulated clock (rtctl.runtime.loop.Loop.tick, as
rtctl.runtime.runner.execute builds it) and prints three sets of figures, on arm A
(config/default.yaml) and arm B (config/pelican.yaml), both on the pymunk plant:

1. **Stops.**  A stop requested at random instants of the paper trajectory (seeded, within
   1..19 s): the controlled stop under feedback (SS1: the reference comes to rest, the
   controller keeps running, the drives are disabled once every joint has rested).  Per
   instant: whether every joint was at rest (|dq_true| < 0.01 rad/s, the plant's exact
   velocity) in the tick the drives were disabled, |dq_true| then, its largest value over
   the rest window (the last safe_stop.rest_time before the drives were disabled: the ticks
   the loop counted as at rest, on the encoders' velocity), the largest displacement per
   joint from the instant of the command to then, the stop's duration (from the command's
   tick to the tick that disabled the drives), the peak applied torque; a row of the worst
   over all instants.

   Beside it, **the old behaviour, reimplemented here** (the loop no longer has it): from
   the same instant the controller and the watchdogs stop, the last torque written fades
   linearly to zero over 0.2 s (the old ``safe_stop.ramp_time``) open-loop, written straight
   to the driver while the plant integrates, as the old loop's RAMPING state did (its first
   tick writes 79/80 of the last command, its 80th writes zero and disables the drives);
   the same figures in the same table.

2. **Starts away from the reference.**  The arm at rest 0.5 rad off the trajectory's start
   on both joints (``driver.initial_q=[0.5,0.5]``) and at the pose a restart found it in
   (``[0.92,-0.86]``), with ``motion.start: run`` (the approach, then the trajectory), run
   until ``--after`` s of trajectory: the saturated ticks per joint (|command| >= torque
   limit), every fault latched, the time until the state became run, and the approach's
   peak reference speed and acceleration against the motion limits.  The tracking-error
   bound is config/daemon.yaml's ``watchdogs.max_tracking_error`` (a benchmark default when
   it sets none, said so in the output), so that a tracking-error fault can latch.  For
   comparison, the same starts with ``motion.start: step`` (the trajectory from tick 0
   wherever the arm is, as every run did before the approach existed), without the bound.

3. **The paper's experiment** (config/default.yaml, 20 s, through runner.execute): the RMS
   per joint as measured now, printed beside the README's figures.

    python benchmarks/safe_transitions.py [--quick] [--instants N] [--seed S] [--after S] [--json PATH]

``--quick``: 4 instants and 1 s of trajectory after an approach (about a tenth of the time).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from collections import deque
from importlib import resources

import numpy as np

from rtctl.model.trajectory import REF_DDQ, REF_DQ, REF_Q
from rtctl.runtime import runner
from rtctl.runtime.clock import SimulatedClock
from rtctl.runtime.config import load_run
from rtctl.runtime.loop import Loop, lifecycle
from rtctl.runtime.motion import Motion, motion_limits
from rtctl.runtime.states import APPROACH, ENABLED, RUN, STATE_NAMES
from rtctl.runtime.stats import TrackingStats

CONFIG = resources.files("rtctl.bundled_config")
ARMS = (("A", "default.yaml"), ("B", "pelican.yaml"))
PLANT = "driver.backend=pymunk"
REST_SPEED = 0.01            # rad/s: the "at rest"
OLD_RAMP_TIME = 0.2          # s: the old safe_stop.ramp_time (config/daemon.yaml's)
STOP_WINDOW = (1.0, 19.0)    # s: where the stop instants are drawn
STARTS = (("0.5 rad off", (0.5, 0.5)), ("post-restart", (0.92, -0.86)))
FALLBACK_TRACKING_BOUND = 0.1   # rad per joint, when config/daemon.yaml sets no bound
README_RMS = (9.4523e-06, 2.7084e-05)   # rad: README.md's "What rtctl run prints", joints 1 and 2
MAX_SECONDS = 40.0           # s: no single simulated run goes on longer than this


# ------------------------------------------------------------------ building a loop
class Bench:
    """One run's parts and loop, built as runner.execute builds them, on the simulated clock."""

    def __init__(self, config: str, sets: list[str]):
        self.cfg = load_run(str(CONFIG / config), [PLANT, f"loop.duration={MAX_SECONDS}", *sets])
        self.parts = runner.build(self.cfg)
        self.period = period = self.cfg.loop.period
        self.driver = self.parts.driver
        motion = Motion(self.parts.trajectory, period, *motion_limits(self.cfg.motion, self.cfg.robot))
        self.loop = Loop(self.driver, self.parts.controller, motion, self.parts.watchdogs,
                         SimulatedClock(period), TrackingStats(self.driver.torque_limit, period,
                                                              self.parts.n_ticks),
                         life=lifecycle(self.cfg, period, wait=False))
        self.parts.controller.warmup()
        self.loop.warmup()
        self.k = 0

    def tick(self) -> None:
        """One tick of the loop (what Loop.run does with a simulated clock, less the record)."""
        self.loop.tick(self.k)
        self.loop.ticks += 1
        self.k += 1

    def ticks_for(self, seconds: float) -> int:
        return round(seconds / self.period)


# ------------------------------------------------------------------ 1. stops
class StopTrace:
    """What a stop did, from the tick of the command (k0) to the tick the drives were disabled;
    ``window``: how many of the last ticks' |dq_true| to keep (the loop's rest_time, in ticks)."""

    def __init__(self, n: int, window: int):
        self.q0 = None
        self.displacement = np.zeros(n)
        self.peak_tau = np.zeros(n)
        self.last_speeds = deque(maxlen=max(window, 1))

    def add(self, meas, applied) -> None:
        if self.q0 is None:
            self.q0 = meas.q_true.copy()
        np.maximum(self.displacement, np.abs(meas.q_true - self.q0), out=self.displacement)
        np.maximum(self.peak_tau, np.abs(applied), out=self.peak_tau)
        self.last_speeds.append(np.abs(meas.dq_true))

    def figures(self, meas, k0: int, k_off: int | None, period: float, action: str) -> dict:
        dq_off = np.abs(meas.dq_true) if k_off is not None else np.full(len(self.peak_tau), math.nan)
        return {"at_rest": bool(np.all(dq_off < REST_SPEED)), "dq_off": dq_off.tolist(),
                "dq_window": np.max(self.last_speeds, axis=0).tolist(),
                "displacement": self.displacement.tolist(),
                "duration": math.nan if k_off is None else (k_off - k0) * period,
                "peak_tau": self.peak_tau.tolist(), "action": action}


def ss1_stop(config: str, t_stop: float) -> dict:
    """The controlled stop under feedback, requested at ``t_stop`` (s) of the paper's run."""
    b = Bench(config, [])
    k0, limit = b.ticks_for(t_stop), b.ticks_for(MAX_SECONDS)
    trace = StopTrace(b.driver.n_joints, b.loop.life.rest_ticks)
    k_off = None
    with b.driver as d:
        d.enable()
        while b.k < k0:
            b.tick()
        b.loop.request_stop()
        while b.k < limit:
            k = b.k
            b.tick()
            trace.add(b.loop.meas, d.applied)
            if b.loop.state not in ENABLED:
                k_off = k
                break
    return trace.figures(b.loop.meas, k0, k_off, b.period, str(b.loop.action))


def open_loop_fade(config: str, t_stop: float) -> dict:
    """The old SS1, reimplemented: from ``t_stop`` the controller and the watchdogs are off and the
    last torque written fades linearly to zero over OLD_RAMP_TIME, open-loop, then torque off."""
    b = Bench(config, [])
    k0, ramp = b.ticks_for(t_stop), b.ticks_for(OLD_RAMP_TIME)
    trace = StopTrace(b.driver.n_joints, b.loop.life.rest_ticks)
    meas, tau = b.loop.meas, np.zeros(b.driver.n_joints)
    with b.driver as d:
        d.enable()
        while b.k < k0:
            b.tick()
        start = d.command.copy()           # the last torque written (clamped), as the old loop took it
        for k in range(k0, k0 + ramp):
            d.read(meas)
            left = k0 + ramp - 1 - k
            np.multiply(start, left / ramp, out=tau)
            d.write(tau)
            trace.add(meas, d.applied)
            if left == 0:
                d.disable()
    return trace.figures(meas, k0, k0 + ramp - 1, b.period, "fade")


def stop_instants(n: int, seed: int) -> list[float]:
    """``n`` instants (s) drawn uniformly in STOP_WINDOW, seeded, sorted."""
    return sorted(float(t) for t in np.random.default_rng(seed).uniform(*STOP_WINDOW, n))


def worst(rows: list[dict]) -> dict:
    """The summary of a table: every stop at rest?, and the max of each figure over the instants."""
    def vmax(key):
        return np.max([r[key] for r in rows], axis=0).tolist()
    return {"at_rest": f"{sum(r['at_rest'] for r in rows)}/{len(rows)}", "dq_off": vmax("dq_off"),
            "dq_window": vmax("dq_window"),
            "displacement": vmax("displacement"), "duration": max(r["duration"] for r in rows),
            "peak_tau": vmax("peak_tau"),
            "action": ",".join(sorted({r["action"] for r in rows}))}


# ------------------------------------------------------------------ 2. starts
def tracking_bound(n: int) -> tuple[list[float], str]:
    """config/daemon.yaml's tracking-error bound, or the benchmark's own when it sets none."""
    bound = load_run(str(CONFIG / "daemon.yaml")).watchdogs.max_tracking_error
    if bound:
        return list(bound), "config/daemon.yaml"
    return [FALLBACK_TRACKING_BOUND] * n, "benchmark default (config/daemon.yaml sets none)"


def start_away(config: str, pose: tuple[float, ...], after: float, mode: str, bound: list[float] | None) -> dict:
    """A run starting at rest at ``pose`` under ``motion.start: mode``, until ``after`` s of the
    trajectory have run (or MAX_SECONDS)."""
    sets = [f"driver.initial_q=[{','.join(map(str, pose))}]", f"motion.start={mode}"]
    if bound:
        sets.append(f"watchdogs.max_tracking_error=[{','.join(map(str, bound))}]")
    b = Bench(config, sets)
    n, loop, limit = b.driver.n_joints, b.loop, b.ticks_for(MAX_SECONDS)
    saturated = np.zeros(n, dtype=int)
    peak_dq, peak_ddq, peak_e = np.zeros(n), np.zeros(n), np.zeros(n)
    first_run, approach_ticks = None, 0
    with b.driver as d:
        d.enable()
        while b.k < limit and loop.state in ENABLED:
            if first_run is not None and b.k >= first_run + b.ticks_for(after):
                break
            b.tick()
            saturated += np.abs(d.command) >= d.torque_limit
            np.maximum(peak_e, np.abs(loop.ref[:, REF_Q] - loop.meas.q_true), out=peak_e)
            if loop.state == APPROACH:
                approach_ticks += 1
                np.maximum(peak_dq, np.abs(loop.ref[:, REF_DQ]), out=peak_dq)
                np.maximum(peak_ddq, np.abs(loop.ref[:, REF_DDQ]), out=peak_ddq)
            if loop.state == RUN and first_run is None:
                first_run = b.k - 1
    return {"saturated_ticks": saturated.tolist(), "ticks": b.k,
            "faults": [f"{f.reason}@{f.t:.3f}s" for f in loop.faults],
            "tracking_fault": any(f.reason == "tracking_error" for f in loop.faults),
            "state": STATE_NAMES[loop.state],
            "t_run": math.nan if first_run is None else first_run * b.period, "approach_ticks": approach_ticks,
            "peak_ref_speed": peak_dq.tolist(), "speed_limit": loop.motion.speed.tolist(),
            "peak_ref_acceleration": peak_ddq.tolist(), "acceleration_limit": loop.motion.acceleration.tolist(),
            "peak_error": peak_e.tolist()}


# ------------------------------------------------------------------ 3. the paper's experiment
def paper_experiment() -> dict:
    cfg = runner.with_overrides(load_run(str(CONFIG / "default.yaml"), [PLANT]), 20.0)
    summary = runner.execute(runner.build(cfg), log=lambda message: None)
    return {"rms": [j["rms"] for j in summary["joints"]], "readme_rms": list(README_RMS),
            "ticks": summary["ticks"], "faults": summary["faults"]}


# ------------------------------------------------------------------ printing
def vec(values, fmt: str = ".3g") -> str:
    return " / ".join(format(v, fmt) for v in values)


def table(headers: list[str], rows: list[list[str]]) -> str:
    width = [max(len(str(c)) for c in col) for col in zip(headers, *rows)]
    lines = ["  ".join(str(c).rjust(w) for c, w in zip(r, width)) for r in [headers, *rows]]
    lines.insert(1, "  ".join("-" * w for w in width))
    return "\n".join(lines)


STOP_HEADERS = ["t_cmd [s]", "at rest", "|dq_true| off j1/j2 [rad/s]", "max |dq_true| rest window j1/j2",
                "max displ. j1/j2 [rad]",
                "duration [s]", "peak |tau| j1/j2 [Nm]", "action"]


def stop_row(label: str, r: dict) -> list[str]:
    rest = r["at_rest"] if isinstance(r["at_rest"], str) else ("yes" if r["at_rest"] else "NO")
    return [label, rest, vec(r["dq_off"], ".2e"), vec(r["dq_window"], ".2e"), vec(r["displacement"], ".4f"), f"{r['duration']:.4f}",
            vec(r["peak_tau"], ".1f"), r["action"]]


def print_stops(figures: dict) -> None:
    for arm, by in figures.items():
        old = f"old: open-loop linear fade over {OLD_RAMP_TIME} s, then torque off (reimplemented here)"
        for kind, title in (("ss1", "SS1 under feedback (now)"), ("fade", old)):
            rows = [stop_row(f"{r['t']:.3f}", r) for r in by[kind]]
            rows.append(stop_row("max", by[kind + "_worst"]))
            print(f"\nStop, arm {arm}, {title}")
            print(table(STOP_HEADERS, rows))
    print("\nStop summary (max over the instants)")
    rows = [[f"arm {arm}", kind, *stop_row("", by[kind + "_worst"])[1:]]
            for arm, by in figures.items() for kind in ("ss1", "fade")]
    print(table(["arm", "stop", *STOP_HEADERS[1:]], rows))


def within_limits(r: dict) -> bool:
    """The approach's reference kept to the motion limits (to rounding)."""
    return all(p <= lim * (1 + 1e-9) for key, limit in (("peak_ref_speed", "speed_limit"),
                                                         ("peak_ref_acceleration", "acceleration_limit"))
               for p, lim in zip(r[key], r[limit]))


def approach_columns(r: dict) -> list[str]:
    if not r["approach_ticks"]:
        return ["no approach", "-", "-"]
    return [f"{vec(r['peak_ref_speed'], '.4g')} ({vec(r['speed_limit'], 'g')})",
            f"{vec(r['peak_ref_acceleration'], '.4g')} ({vec(r['acceleration_limit'], 'g')})",
            "yes" if within_limits(r) else "NO"]


def print_starts(figures: dict, bound: list[float], source: str) -> None:
    print(f"\nStarts away from the reference (tracking-error bound {vec(bound)} rad, {source}; "
          "step rows: no bound)")
    headers = ["arm", "start", "motion.start", "saturated ticks j1/j2", "of ticks", "faults latched", "t to run [s]",
               "peak |dq_ref| j1/j2 (limit) [rad/s]", "peak |ddq_ref| j1/j2 (limit) [rad/s^2]", "within",
               "max |q_ref - q_true| j1/j2 [rad]"]
    rows = []
    for r in figures:
        rows.append([f"arm {r['arm']}", f"{r['start']} {vec(r['pose'], 'g')}", r["mode"],
                     vec(r["saturated_ticks"], "d"), str(r["ticks"]), ", ".join(r["faults"]) or "none",
                     f"{r['t_run']:.4f}",
                     *approach_columns(r),
                     vec(r["peak_error"], ".3g")])
    print(table(headers, rows))


def print_paper(p: dict) -> None:
    print("\nThe paper's experiment (config/default.yaml, pymunk, 20 s)")
    rows = [[str(j + 1), f"{m:.4e}", f"{r:.4e}", f"{m - r:+.1e}"]
            for j, (m, r) in enumerate(zip(p["rms"], p["readme_rms"]))]
    print(table(["joint", "RMS measured [rad]", "README [rad]", "difference"], rows))
    print(f"ticks {p['ticks']}, faults: {p['faults'] or 'none'}")


# ------------------------------------------------------------------ main
def measure(instants: list[float], after: float) -> dict:
    stops = {}
    for arm, config in ARMS:
        by = {"ss1": [], "fade": []}
        for t in instants:
            by["ss1"].append({"t": t, **ss1_stop(config, t)})
            by["fade"].append({"t": t, **open_loop_fade(config, t)})
        by["ss1_worst"], by["fade_worst"] = worst(by["ss1"]), worst(by["fade"])
        stops[arm] = by
    rest_ticks = Bench(ARMS[0][1], []).loop.life.rest_ticks
    bound, source = tracking_bound(2)
    starts = []
    for arm, config in ARMS:
        for name, pose in STARTS:
            for mode, b in (("run", bound), ("step", None)):
                starts.append({"arm": arm, "start": name, "pose": list(pose), "mode": mode,
                               **start_away(config, pose, after, mode, b)})
    return {"instants": instants, "rest_ticks": rest_ticks, "stops": stops, "tracking_bound": bound, "tracking_bound_source": source,
            "starts": starts, "paper": paper_experiment()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="4 instants, 1 s of trajectory after a start")
    p.add_argument("--instants", type=int, default=None, help="stop instants (default 20, --quick 4)")
    p.add_argument("--seed", type=int, default=11, help="seed of the stop instants")
    p.add_argument("--after", type=float, default=None, help="s of trajectory run after a start's approach "
                                                              "(default 2, --quick 1)")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    args = p.parse_args()
    n = args.instants if args.instants is not None else (4 if args.quick else 20)
    after = args.after if args.after is not None else (1.0 if args.quick else 2.0)
    began = time.perf_counter()
    instants = stop_instants(n, args.seed)
    figures = measure(instants, after)
    print(f"{n} stop instants in {STOP_WINDOW[0]:g}..{STOP_WINDOW[1]:g} s (seed {args.seed}), plant pymunk; "
          f"at rest: every |dq_true| < {REST_SPEED} rad/s in the tick the drives were disabled; rest window: "
          f"that tick and the {figures['rest_ticks'] - 1} before it")
    print_stops(figures["stops"])
    print_starts(figures["starts"], figures["tracking_bound"], figures["tracking_bound_source"])
    print_paper(figures["paper"])
    print(f"\n({time.perf_counter() - began:.0f} s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
