"""The control loop: one implementation for simulation and for the robot.

Every tick k, in this order:
  1. wait for tick k's start (the clock; a late start skips whole periods);
  2. read the measurement of all joints (the driver);
  3. evaluate the reference for tick k (the trajectory);
  4. compute the torque command (the controller);
  5. run the watchdogs; on a fault the drives are disabled in this same
     tick (STO: torque off) and the command is not written;
  6. write the command (the driver clamps it to the drives' limits);
  7. copy the tick into the telemetry block and the running statistics.

Row k of the telemetry therefore holds the measurement read at the start of
tick k and the torque applied from then until tick k+1.  Nothing in the tick
allocates: every array is made before the first tick, and the copies are
Numba kernels.
"""
from __future__ import annotations

import time

from dataclasses import dataclass

import numpy as np
from numba import njit

from drivers.base import Driver, Measurement
from rtctl.controllers.base import Controller
from rtctl.stats import TrackingStats
from rtctl.telemetry import JOINT_FIELDS, TelemetryWriter
from rtctl.trajectory import REF_WIDTH, Trajectory
from rtctl.watchdogs import Fault, Watchdogs


def column_index(columns: list[str], n_joints: int) -> np.ndarray:
    """(len(JOINT_FIELDS), n_joints) column numbers of each per-joint quantity in ``columns``."""
    where = {name: i for i, name in enumerate(columns)}
    return np.array([[where[q.format(j + 1)] for j in range(n_joints)] for q in JOINT_FIELDS],
                    dtype=np.int64)


@njit(cache=True)
def _record(block, r, t, cols, ref, q, dq, q_true, dq_true, tau_cmd, tau):
    row = block[r]
    row[0] = t
    for i in range(q.shape[0]):
        row[cols[0, i]] = ref[i, 0]
        row[cols[1, i]] = q[i]
        row[cols[2, i]] = dq[i]
        row[cols[3, i]] = q_true[i]
        row[cols[4, i]] = dq_true[i]
        row[cols[5, i]] = tau_cmd[i]
        row[cols[6, i]] = tau[i]


@dataclass
class LoopResult:
    ticks: int                 # ticks executed
    fault: Fault | None        # the latched fault, None for a clean run
    first_tick_at: float       # perf_counter() when tick 0 started


class Loop:
    """Runs ``driver`` under ``controller`` along ``trajectory`` for a number of ticks."""

    def __init__(self, driver: Driver, controller: Controller, trajectory: Trajectory,
                 watchdogs: Watchdogs, clock, stats: TrackingStats,
                 telemetry: TelemetryWriter | None = None):
        n = driver.n_joints
        self.driver, self.controller, self.trajectory = driver, controller, trajectory
        self.watchdogs, self.clock, self.stats, self.telemetry = watchdogs, clock, stats, telemetry
        self.period = clock.period
        self.meas = Measurement(n)
        self.ref = np.zeros((n, REF_WIDTH))
        self.tau_cmd = np.zeros(n)
        self.cols = column_index(telemetry.columns, n) if telemetry else None
        self.fault: Fault | None = None

    def warmup(self) -> None:
        """Compile the tick's kernels on scratch data, so that tick 0 compiles nothing."""
        n = self.driver.n_joints
        scratch_stats = TrackingStats(self.stats.limit, self.period, 1)
        scratch_stats.accumulate(0, self.ref, self.meas, self.tau_cmd, self.tau_cmd)
        self.trajectory.evaluate(0, self.ref)
        self.watchdogs.warmup()
        if self.telemetry is not None:
            block = np.zeros((1, len(self.telemetry.columns)))
            _record(block, 0, 0.0, self.cols, self.ref, self.meas.q, self.meas.dq, self.meas.q_true,
                    self.meas.dq_true, self.tau_cmd, np.zeros(n))

    def run(self, n_ticks: int) -> LoopResult:
        """Run ticks 0 .. n_ticks-1 (fewer on a fault).  The driver must be enabled."""
        clock, wd = self.clock, self.watchdogs
        clock.start()
        first = time.perf_counter()
        k = ticks = 0
        skipped = 0
        while k < n_ticks:
            skipped = clock.wait(k)
            if skipped:
                k += skipped  # whole periods already past: skip them, never burst to catch up
                if k >= n_ticks:
                    break
            fault = self._tick(k)
            ticks += 1
            fault = fault or wd.check_deadline(k, k * self.period, clock.late(k), skipped)
            if fault is not None:
                self._safe_stop(fault)
                break
            k += 1
        return LoopResult(ticks=ticks, fault=self.fault, first_tick_at=first)

    def _tick(self, k: int) -> Fault | None:
        driver, meas, ref, tau_cmd = self.driver, self.meas, self.ref, self.tau_cmd
        t = k * self.period
        driver.read(meas)
        self.trajectory.evaluate(k, ref)
        self.controller.step(meas.q, meas.dq, ref, tau_cmd)
        fault = self.watchdogs.check_tick(k, t, tau_cmd, self.controller, driver)
        if fault is not None:
            driver.disable()           # STO: torque off in this same tick
        else:
            driver.write(tau_cmd)
        self.stats.accumulate(k, ref, meas, tau_cmd, driver.applied)
        tel = self.telemetry
        if tel is not None:
            _record(tel.block, tel.row, t, self.cols, ref, meas.q, meas.dq, meas.q_true, meas.dq_true,
                    tau_cmd, driver.applied)
            tel.advance()
        return fault

    def _safe_stop(self, fault: Fault) -> None:
        self.fault = fault
        self.driver.disable()
