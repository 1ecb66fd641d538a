"""Watchdogs: per-tick health checks that turn trouble into :class:`Fault` data.

Each check is cheap and allocation-free on a healthy tick.  A check that
trips returns a Fault (built only then); the loop latches the first one and
performs the safe stop.  Nothing here clears a fault.

Checks: deadline overruns (a leaky counter, +1 per overrun and -1 per good
tick, and a limit of consecutive overruns), torque saturation held for too
long (a warning or a fault, by config), non-finite torque commands, a
controller whose internal state went non-finite, and a driver fault.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.config import WatchdogConfig


@dataclass(frozen=True)
class Fault:
    """Why, when and where the run stopped (or was warned)."""
    reason: str          # overrun, saturation, nonfinite_torque, nonfinite_state, driver_fault
    tick: int
    t: float             # s, time of the tick
    detail: str
    joint: int | None = None   # counted from 1

    def as_dict(self) -> dict:
        return {"reason": self.reason, "tick": self.tick, "t": self.t, "joint": self.joint, "detail": self.detail}

    def __str__(self) -> str:
        where = f" on joint {self.joint}" if self.joint else ""
        return f"{self.reason}{where} at tick {self.tick} (t = {self.t:.4f} s): {self.detail}"


@njit(cache=True)
def _watch_torque(tau_cmd, limit, sat_ticks, sat_limit_ticks):
    """0 if healthy; -(i+1) if joint i's command is not finite; i+1 if joint i
    has been commanded at or beyond its limit for sat_limit_ticks ticks."""
    code = 0
    for i in range(tau_cmd.shape[0]):
        tau = tau_cmd[i]
        if not np.isfinite(tau):
            return -(i + 1)
        if abs(tau) >= limit[i]:
            sat_ticks[i] += 1
            if sat_ticks[i] == sat_limit_ticks and code == 0:
                code = i + 1
        else:
            sat_ticks[i] = 0
    return code


class Watchdogs:
    def __init__(self, cfg: WatchdogConfig, torque_limit: np.ndarray, period: float):
        self.cfg = cfg
        self.period = period
        self.limit = np.asarray(torque_limit, dtype=float)
        self.sat_ticks = np.zeros(self.limit.shape[0], dtype=np.int64)
        self.sat_limit_ticks = max(1, int(round(cfg.saturation_time / period)))
        self.overrun_level = 0
        self.overruns_in_row = 0
        self.overruns = 0
        self.warnings: list[Fault] = []

    def warmup(self) -> None:
        """Compile the torque check on scratch data."""
        _watch_torque(np.zeros_like(self.limit), self.limit, np.zeros_like(self.sat_ticks), self.sat_limit_ticks)

    def check_tick(self, k: int, t: float, tau_cmd: np.ndarray, controller, driver) -> Fault | None:
        """Checks that run before the torque is written."""
        code = _watch_torque(tau_cmd, self.limit, self.sat_ticks, self.sat_limit_ticks)
        if code < 0:
            j = -code
            return Fault("nonfinite_torque", k, t, f"commanded torque is {tau_cmd[j - 1]}", j)
        if code > 0:
            fault = Fault("saturation", k, t, f"commanded at its {self.limit[code - 1]:g} Nm limit for "
                          f"{self.cfg.saturation_time:g} s", code)
            if self.cfg.saturation_action == "fault":
                return fault
            self.warnings.append(fault)
        if not controller.is_finite():
            return Fault("nonfinite_state", k, t, "controller weights or covariances are not finite")
        if driver.fault is not None:
            return Fault("driver_fault", k, t, driver.fault)
        return None

    def check_deadline(self, k: int, t: float, late: bool, missed: int) -> Fault | None:
        """Checks after the tick: was it late, and were whole periods missed?"""
        if not late and missed == 0:
            self.overruns_in_row = 0
            self.overrun_level = max(0, self.overrun_level - 1)
            return None
        self.overruns += 1 + missed
        self.overruns_in_row += 1 + missed
        self.overrun_level += 1 + missed
        if self.overruns_in_row >= self.cfg.max_consecutive_overruns:
            return Fault("overrun", k, t, f"{self.overruns_in_row} deadlines missed in a row")
        if self.overrun_level >= self.cfg.overrun_threshold:
            return Fault("overrun", k, t, f"leaky overrun counter reached {self.overrun_level}")
        return None
