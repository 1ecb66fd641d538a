"""Orchestration of one run: build every part from the config, run, summarise.

The run's life: build (validate everything, construct driver, controller,
trajectory) -> warm up (compile every kernel, so no compilation happens
inside the loop) -> open and enable the drives -> loop -> disable and close
the drives, flush the telemetry, whatever happened in between.
"""
from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, replace

from rtctl.control import controller_class
from rtctl.control.base import Controller
from rtctl.drivers import driver_class
from rtctl.drivers.base import Driver
from rtctl.model.errors import ConfigError
from rtctl.model.trajectory import Trajectory, build_trajectory
from rtctl.runtime import weights
from rtctl.runtime.clock import RealtimeClock, SimulatedClock
from rtctl.runtime.config import RunConfig
from rtctl.runtime.loop import EXTRA_COLUMNS, Loop
from rtctl.runtime.notify import Notifier
from rtctl.runtime.realtime import RealtimeSetup
from rtctl.runtime.stats import TrackingStats
from rtctl.runtime.supervisor import Supervisor
from rtctl.runtime.telemetry import TelemetryWriter, columns_for
from rtctl.runtime.watchdogs import Watchdogs


@dataclass
class Parts:
    cfg: RunConfig
    driver: Driver
    controller: Controller
    trajectory: Trajectory
    watchdogs: Watchdogs
    n_ticks: int | None          # None: run until stopped


def with_overrides(cfg: RunConfig, duration: float | None = None, realtime: bool = False,
                   telemetry: str | None = None) -> RunConfig:
    """Apply the CLI's --duration, --realtime and --telemetry to a loaded config."""
    loop = cfg.loop
    if duration is not None:
        if not duration > 0:     # inf is allowed: run until stopped
            raise ConfigError(f"--duration: must be > 0 s (or inf), got {duration}")
        loop = replace(loop, duration=duration)
    if realtime:
        loop = replace(loop, clock="realtime")
    tel = replace(cfg.telemetry, path=telemetry) if telemetry is not None else cfg.telemetry
    return replace(cfg, loop=loop, telemetry=tel)


def build(cfg: RunConfig) -> Parts:
    """Construct every part (nothing is opened, nothing compiled): the deep check."""
    period = cfg.loop.period
    driver = driver_class(cfg.driver.name)(cfg.robot, period, cfg.driver.params)
    controller = controller_class(cfg.controller.name)(cfg.robot, cfg.controller.params, period)
    trajectory = build_trajectory(cfg.trajectory.params, cfg.robot.n_joints, period)
    watchdogs = Watchdogs(cfg.watchdogs, driver.torque_limit, period, cfg.robot.joint_limits())
    n_ticks = None if math.isinf(cfg.loop.duration) else max(1, int(round(cfg.loop.duration / period)))
    return Parts(cfg, driver, controller, trajectory, watchdogs, n_ticks)


def _log(message: str) -> None:
    print(f"rtctl: {message}", file=sys.stderr, flush=True)


@contextmanager
def _stop_on_signals(loop: Loop):
    """SIGTERM and SIGINT ask the loop for a controlled stop (SS1) instead of killing it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, lambda *_: loop.request_stop()) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def execute(parts: Parts, started: float | None = None, load_weights: str | None = None,
            save_weights: str | None = None, log=_log) -> dict:
    """Run the built parts; return the run summary (see README, --summary-json).

    ``load_weights`` starts the controller from a saved memory (a warm start);
    ``save_weights`` stores its memory at the end of the run.  Whatever
    happens, the drives are disabled, the threads stopped and the telemetry
    flushed.
    """
    started = time.perf_counter() if started is None else started
    cfg, driver, controller = parts.cfg, parts.driver, parts.controller
    period, realtime = cfg.loop.period, cfg.loop.clock == "realtime"
    notifier = Notifier.from_environment()
    notifier.status("warming up: compiling kernels")
    controller.warmup()
    if load_weights:
        weights.load_weights(load_weights, controller)
    telemetry = supervisor = setup = loop = None
    grants = []
    try:
        if cfg.telemetry.path:
            telemetry = TelemetryWriter(time.strftime(os.path.expandvars(cfg.telemetry.path)),
                                        columns_for(driver.n_joints, EXTRA_COLUMNS),
                                        chunk_rows=cfg.telemetry.chunk_rows, fsync=cfg.telemetry.fsync)
        clock = RealtimeClock(period, cfg.realtime.spin_margin_us * 1e-6) if realtime else SimulatedClock(period)
        loop = Loop(driver, controller, parts.trajectory, parts.watchdogs, clock,
                    TrackingStats(driver.torque_limit, period, parts.n_ticks), telemetry,
                    ramp_ticks=int(round(cfg.safe_stop.ramp_time / period)),
                    fault_ramps=cfg.safe_stop.on_fault == "ss1")
        loop.warmup()
        if realtime:
            supervisor = Supervisor(loop, notifier, log, os.path.expandvars(cfg.status.socket))
            supervisor.start()
            setup = RealtimeSetup(cfg.realtime)
        with driver, _stop_on_signals(loop):
            driver.enable()
            if setup is not None:
                # the loop thread takes SCHED_FIFO; the helpers that share its GIL run just below it
                grants = setup.enter([t.thread for t in (supervisor, telemetry) if t is not None])
                for grant in grants:
                    log(str(grant))
            notifier.ready(f"running {cfg.name or cfg.controller.name} on {cfg.robot.name}")
            result = loop.run(parts.n_ticks)
    finally:
        driver.close()
        if setup is not None:
            setup.exit()
        if supervisor is not None:
            supervisor.stop()
        stop = loop.stop.reason if loop is not None and loop.stop else "run complete"
        notifier.stopping(f"stopped: {stop}")
        notifier.close()
        if telemetry is not None:
            telemetry.close()
    if save_weights:
        weights.save_weights(save_weights, controller)
    return _summary(parts, result, loop, started, load_weights, grants)


def _summary(parts: Parts, result, loop: Loop, started: float, load_weights, grants) -> dict:
    cfg, period = parts.cfg, parts.cfg.loop.period
    wall = time.perf_counter() - result.first_tick_at
    return {
        "ticks": result.ticks,
        "period_s": period,
        "faults": [result.fault.as_dict()] if result.fault else [],
        "stop": result.stop.as_dict() if result.stop else None,
        "warnings": [w.as_dict() for w in parts.watchdogs.warnings],
        "warning_count": parts.watchdogs.warning_count,
        "overruns": parts.watchdogs.overruns,
        "joints": loop.stats.joints(),
        "timing": loop.timing.summary(),
        "realtime": [{"item": g.item, "granted": g.granted, "detail": g.detail} for g in grants],
        "startup_s": result.first_tick_at - started,
        "wall_s": wall,
        "sim_speed_x": result.ticks * period / wall if wall > 0 else math.inf,
        "robot": cfg.robot.name,
        "driver": cfg.driver.name,
        "controller": cfg.controller.name,
        "trajectory": cfg.trajectory.name,
        "clock": cfg.loop.clock,
        "warm_start": bool(load_weights),
    }
