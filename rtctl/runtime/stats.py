"""Tracking statistics gathered online, one allocation-free update per tick.

The paper's criterion, eq. 27, is  sqrt((1/t) sum_k e1(k)^2 T)  over t = n T,
i.e. the root mean square of the position error e1 = x1d - x1.  The paper's
Table 1 is headed "mean square error"; both the RMS and its square are kept.
The error is taken on the measured (encoder) angle, as on the real robot; on
a simulated plant the error of the true angle is kept too.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rtctl.drivers.base import Measurement

SUM_E2, SUM_E2_TAIL, SUM_E2_TRUE, MAX_E, MAX_TAU, SAT, N_ACC = 0, 1, 2, 3, 4, 5, 6


@njit(cache=True)
def _accumulate(acc, in_tail, ref, q, q_true, tau_cmd, tau, limit):
    for i in range(q.shape[0]):
        e = ref[i, 0] - q[i]
        acc[i, SUM_E2] += e * e
        if in_tail:
            acc[i, SUM_E2_TAIL] += e * e
        et = ref[i, 0] - q_true[i]
        acc[i, SUM_E2_TRUE] += et * et
        acc[i, MAX_E] = max(acc[i, MAX_E], abs(e))
        acc[i, MAX_TAU] = max(acc[i, MAX_TAU], abs(tau[i]))
        if abs(tau_cmd[i]) >= limit[i]:
            acc[i, SAT] += 1.0


class TrackingStats:
    """Per-joint error and torque figures of a run of ``n_ticks`` ticks.

    ``tail_s`` seconds at the end form a window whose RMS shows whether the
    error grows (it should be no worse than the whole run's).
    """

    def __init__(self, torque_limit: np.ndarray, period: float, n_ticks: int | None, tail_s: float = 5.0):
        self.limit = np.asarray(torque_limit, dtype=float)
        self.period = period
        # an endless run has no last 5 s to speak of: its tail stays empty (NaN)
        self.tail_start = max(0, n_ticks - int(round(tail_s / period))) if n_ticks else 2 ** 62
        self.acc = np.zeros((self.limit.shape[0], N_ACC))
        self.ticks = 0
        self.tail_ticks = 0

    def accumulate(self, k: int, ref: np.ndarray, meas: Measurement, tau_cmd: np.ndarray,
                   tau: np.ndarray) -> None:
        in_tail = k >= self.tail_start
        _accumulate(self.acc, in_tail, ref, meas.q, meas.q_true, tau_cmd, tau, self.limit)
        self.ticks += 1
        self.tail_ticks += in_tail

    def joints(self) -> list[dict]:
        """One dict per joint: rms (eq. 27), ms (its square), max_abs_err, max_abs_tau,
        sat_fraction, rms_true (true angle; NaN without a plant) and rms_tail."""
        n = max(self.ticks, 1)
        out = []
        for a in self.acc:
            rms = math.sqrt(a[SUM_E2] / n)
            out.append({
                "rms": rms,
                "ms": rms * rms,
                "max_abs_err": float(a[MAX_E]),
                "max_abs_tau": float(a[MAX_TAU]),
                "sat_fraction": float(a[SAT] / n),
                "rms_true": math.sqrt(a[SUM_E2_TRUE] / n),
                "rms_tail": math.sqrt(a[SUM_E2_TAIL] / self.tail_ticks) if self.tail_ticks else math.nan,
            })
        return out
