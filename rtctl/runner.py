"""Orchestration of one run: build every part from the config, run, summarise.

The run's life: build (validate everything, construct driver, controller,
trajectory) -> warm up (compile every kernel, so no compilation happens
inside the loop) -> open and enable the drives -> loop -> disable and close
the drives, flush the telemetry, whatever happened in between.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from drivers import driver_class
from drivers.base import Driver
from rtctl import weights
from rtctl.clock import RealtimeClock, SimulatedClock
from rtctl.config import RunConfig
from rtctl.controllers import controller_class
from rtctl.controllers.base import Controller
from rtctl.loop import Loop
from rtctl.stats import TrackingStats
from rtctl.telemetry import TelemetryWriter, columns_for
from rtctl.trajectory import Trajectory, build_trajectory
from rtctl.watchdogs import Watchdogs


@dataclass
class Parts:
    cfg: RunConfig
    driver: Driver
    controller: Controller
    trajectory: Trajectory
    n_ticks: int


def with_overrides(cfg: RunConfig, duration: float | None = None, realtime: bool = False,
                   telemetry: str | None = None) -> RunConfig:
    """Apply the CLI's --duration, --realtime and --telemetry to a loaded config."""
    loop = cfg.loop
    if duration is not None:
        if not (duration > 0 and math.isfinite(duration)):
            from rtctl.errors import ConfigError
            raise ConfigError(f"--duration: must be > 0 s, got {duration}")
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
    n_ticks = max(1, int(round(cfg.loop.duration / period)))
    return Parts(cfg, driver, controller, trajectory, n_ticks)


def execute(parts: Parts, started: float | None = None, load_weights: str | None = None,
            save_weights: str | None = None) -> dict:
    """Run the built parts; return the run summary (see README, --summary-json).

    ``load_weights`` starts the controller from a saved memory (a warm start);
    ``save_weights`` stores its memory at the end of the run.
    """
    started = time.perf_counter() if started is None else started
    cfg, driver, controller = parts.cfg, parts.driver, parts.controller
    period = cfg.loop.period
    clock = RealtimeClock(period) if cfg.loop.clock == "realtime" else SimulatedClock(period)
    stats = TrackingStats(driver.torque_limit, period, parts.n_ticks)
    watchdogs = Watchdogs(cfg.watchdogs, driver.torque_limit, period)
    controller.warmup()
    if load_weights:
        weights.load_weights(load_weights, controller)
    telemetry = None
    if cfg.telemetry.path:
        telemetry = TelemetryWriter(cfg.telemetry.path, columns_for(driver.n_joints),
                                    chunk_rows=cfg.telemetry.chunk_rows, fsync=cfg.telemetry.fsync)
    try:
        loop = Loop(driver, controller, parts.trajectory, watchdogs, clock, stats, telemetry)
        loop.warmup()
        with driver:
            driver.enable()
            result = loop.run(parts.n_ticks)
    finally:
        driver.close()
        if telemetry is not None:
            telemetry.close()
    if save_weights:
        weights.save_weights(save_weights, controller)
    wall = time.perf_counter() - result.first_tick_at
    simulated = result.ticks * period
    return {
        "ticks": result.ticks,
        "period_s": period,
        "faults": [result.fault.as_dict()] if result.fault else [],
        "warnings": [w.as_dict() for w in watchdogs.warnings],
        "overruns": watchdogs.overruns,
        "joints": stats.joints(),
        "startup_s": result.first_tick_at - started,
        "wall_s": wall,
        "sim_speed_x": simulated / wall if wall > 0 else math.inf,
        "robot": cfg.robot.name,
        "driver": cfg.driver.name,
        "controller": cfg.controller.name,
        "trajectory": cfg.trajectory.name,
        "clock": cfg.loop.clock,
        "warm_start": bool(load_weights),
    }
