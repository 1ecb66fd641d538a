"""Watchdogs: per-tick health checks that turn trouble into :class:`Fault` data.

Each check is cheap and allocation-free on a healthy tick.  A check that
trips returns a Fault (built only then); the loop latches the first one and
performs the safe stop.  Nothing here clears a fault.

Checks: deadline overruns (a leaky counter, +1 per overrun and -1 per good
tick, and a limit of consecutive overruns), torque saturation held for too
long (a warning or a fault, by config), non-finite torque commands, a
controller whose internal state went non-finite, joint angles and speeds
outside the robot's limits, a tracking error above its bound, a measurement
whose timestamp stopped advancing, and a driver fault.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.model.errors import ConfigError
from rtctl.runtime.config import WatchdogConfig

REASONS = ("overrun", "saturation", "nonfinite_torque", "nonfinite_state", "joint_limit", "speed_limit",
           "tracking_error", "stale_measurement", "driver_fault", "stop_requested")


@dataclass(frozen=True)
class Fault:
    """Why, when and where the run stopped (or was warned)."""
    reason: str          # one of REASONS
    tick: int
    t: float             # s, time of the tick
    detail: str
    joint: int | None = None   # counted from 1

    def as_dict(self) -> dict:
        return {"reason": self.reason, "tick": self.tick, "t": self.t, "joint": self.joint, "detail": self.detail}

    def __str__(self) -> str:
        where = f" on joint {self.joint}" if self.joint else ""
        return f"{self.reason}{where} at tick {self.tick} (t = {self.t:.4f} s): {self.detail}"


NONFINITE, SATURATED, BELOW, ABOVE, SPEED, TRACKING = 1, 2, 3, 4, 5, 6
MAX_WARNINGS_KEPT = 100


@njit(cache=True)
def _watch(q, dq, ref, limits, e_max, tau_cmd, limit, sat_ticks, sat_limit_ticks):
    """0 if healthy, else kind * 1000 + joint (from 1), kinds above, worst first.

    Saturation: sat_ticks counts, per joint, the ticks in a row commanded at
    or beyond the limit; it trips once, on the tick it reaches sat_limit_ticks.
    """
    code = 0
    for i in range(q.shape[0]):
        tau = tau_cmd[i]
        if not np.isfinite(tau):
            return NONFINITE * 1000 + i + 1
        if q[i] < limits[i, 0]:
            return BELOW * 1000 + i + 1
        if q[i] > limits[i, 1]:
            return ABOVE * 1000 + i + 1
        if abs(dq[i]) > limits[i, 2]:
            return SPEED * 1000 + i + 1
        if abs(ref[i, 0] - q[i]) > e_max[i]:
            return TRACKING * 1000 + i + 1
        if abs(tau) >= limit[i]:
            sat_ticks[i] += 1
            if sat_ticks[i] == sat_limit_ticks and code == 0:
                code = SATURATED * 1000 + i + 1
        else:
            sat_ticks[i] = 0
    return code


class Watchdogs:
    """``joint_limits`` is :meth:`rtctl.model.robot.Robot.joint_limits`; None for no joint limits."""

    def __init__(self, cfg: WatchdogConfig, torque_limit: np.ndarray, period: float,
                 joint_limits: np.ndarray | None = None):
        self.cfg = cfg
        self.period = period
        self.limit = np.asarray(torque_limit, dtype=float)
        n = self.limit.shape[0]
        self.joint_limits = np.tile([-np.inf, np.inf, np.inf], (n, 1)) if joint_limits is None else joint_limits
        if cfg.max_tracking_error and len(cfg.max_tracking_error) != n:
            raise ConfigError(f"watchdogs.max_tracking_error: {len(cfg.max_tracking_error)} values given, "
                              f"the robot has {n} joints")
        self.e_max = np.array(cfg.max_tracking_error) if cfg.max_tracking_error else np.full(n, np.inf)
        self.last_stamp = np.nan
        self.stale = 0
        self.sat_ticks = np.zeros(self.limit.shape[0], dtype=np.int64)
        self.sat_limit_ticks = max(1, int(round(cfg.saturation_time / period)))
        self.overrun_level = 0
        self.overruns_in_row = 0
        self.overruns = 0
        self.warnings: list[Fault] = []   # the first MAX_WARNINGS_KEPT; warning_count counts all
        self.warning_count = 0

    def warmup(self) -> None:
        """Compile the torque check on scratch data."""
        zeros = np.zeros(self.limit.shape[0])
        _watch(zeros, zeros, np.zeros((zeros.shape[0], 4)), self.joint_limits, self.e_max, zeros, self.limit,
               np.zeros_like(self.sat_ticks), self.sat_limit_ticks)

    def check_tick(self, k: int, t: float, meas, ref: np.ndarray, tau_cmd: np.ndarray, controller,
                   driver) -> Fault | None:
        """Checks on what was read and on the controller's answer, before it is written."""
        if driver.fault is not None:
            return Fault("driver_fault", k, t, driver.fault)
        stamp = meas.stamp[0]
        if stamp == self.last_stamp:
            self.stale += 1
            if self.stale >= self.cfg.stale_ticks:
                return Fault("stale_measurement", k, t, f"measurement timestamp stuck at {stamp:.6f} s "
                             f"for {self.stale} ticks")
        else:
            self.stale = 0
            self.last_stamp = stamp
        code = _watch(meas.q, meas.dq, ref, self.joint_limits, self.e_max, tau_cmd, self.limit, self.sat_ticks,
                      self.sat_limit_ticks)
        if code:
            fault = self._explain(code, k, t, meas, ref, tau_cmd)
            if fault.reason != "saturation" or self.cfg.saturation_action == "fault":
                return fault
            self.warning_count += 1
            if len(self.warnings) < MAX_WARNINGS_KEPT:     # a long run must not grow a list forever
                self.warnings.append(fault)
        if not controller.is_finite():
            return Fault("nonfinite_state", k, t, "controller weights or covariances are not finite")
        return None

    def _explain(self, code: int, k: int, t: float, meas, ref, tau_cmd) -> Fault:
        """The Fault for a code of :func:`_watch` (built only when something tripped)."""
        kind, j = divmod(code, 1000)
        i = j - 1
        lim = self.joint_limits[i]
        if kind == NONFINITE:
            return Fault("nonfinite_torque", k, t, f"commanded torque is {tau_cmd[i]}", j)
        if kind == SATURATED:
            return Fault("saturation", k, t, f"commanded at its {self.limit[i]:g} Nm limit for "
                         f"{self.cfg.saturation_time:g} s", j)
        if kind == BELOW:
            return Fault("joint_limit", k, t, f"angle {meas.q[i]:.4f} rad below q_min {lim[0]:g}", j)
        if kind == ABOVE:
            return Fault("joint_limit", k, t, f"angle {meas.q[i]:.4f} rad above q_max {lim[1]:g}", j)
        if kind == SPEED:
            return Fault("speed_limit", k, t, f"speed {meas.dq[i]:.4f} rad/s beyond dq_max {lim[2]:g}", j)
        return Fault("tracking_error", k, t, f"tracking error {ref[i, 0] - meas.q[i]:.4g} rad beyond "
                     f"{self.e_max[i]:g}", j)

    def check_deadline(self, k: int, t: float, late: bool, missed: int) -> Fault | None:
        """Checks after the tick: was it late, and were whole periods missed?"""
        count = int(late) + missed       # this tick, if late, and the periods skipped before it
        if count == 0:
            self.overruns_in_row = 0
            self.overrun_level = max(0, self.overrun_level - 1)
            return None
        self.overruns += count
        self.overruns_in_row += count
        self.overrun_level += count
        if self.overruns_in_row >= self.cfg.max_consecutive_overruns:
            return Fault("overrun", k, t, f"{self.overruns_in_row} deadlines missed in a row")
        if self.overrun_level >= self.cfg.overrun_threshold:
            return Fault("overrun", k, t, f"leaky overrun counter reached {self.overrun_level}")
        return None
