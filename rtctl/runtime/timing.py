"""Per-tick timing of the loop: wake-up latency, compute time, tick period.

Each quantity goes into a fixed log-spaced histogram (0.1 us to 10 s, 2 %
wide bins) by one Numba call per tick, so a run of any length costs the same
memory and the summary's percentiles are within a bin (2 %) of exact; the
maximum is exact.

  wake_us     how late the loop woke after the start of the tick it waited for,
              skipped periods included (real time only; cyclictest's latency)
  compute_us  from the tick's start to its end (read, control, write, record)
  period_us   from the previous tick's start to this one's
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

QUANTITIES = ("wake_us", "compute_us", "period_us")
LO_US, HI_US, BINS = 0.1, 1.0e7, 931     # log10 range 8 decades / 931 bins ~ 2 % per bin
_LOG_LO = math.log10(LO_US)
_STEP = (math.log10(HI_US) - _LOG_LO) / BINS


@njit(cache=True)
def _add(hist, maxima, counts, q, value_us):
    if value_us > maxima[q]:
        maxima[q] = value_us
    counts[q] += 1
    if value_us <= LO_US:
        hist[q, 0] += 1
        return
    b = int((math.log10(value_us) - _LOG_LO) / _STEP)
    hist[q, min(b, BINS - 1)] += 1


@njit(cache=True)
def _add_tick(hist, maxima, counts, wake_us, compute_us, period_us):
    """All three quantities of one tick in one call; period_us < 0: none (the first tick)."""
    _add(hist, maxima, counts, 0, wake_us)
    _add(hist, maxima, counts, 1, compute_us)
    if period_us >= 0.0:
        _add(hist, maxima, counts, 2, period_us)


class TickTiming:
    """Histograms of the three timing quantities (see module doc)."""

    def __init__(self):
        n = len(QUANTITIES)
        self.hist = np.zeros((n, BINS), dtype=np.int64)
        self.maxima = np.zeros(n)
        self.counts = np.zeros(n, dtype=np.int64)
        _add_tick(np.zeros((n, BINS), dtype=np.int64), np.zeros(n), np.zeros(n, dtype=np.int64),
                  1.0, 1.0, 1.0)  # compile now, not in the first tick

    def add(self, wake_us: float, compute_us: float, period_us: float | None) -> None:
        _add_tick(self.hist, self.maxima, self.counts, wake_us, compute_us, -1.0 if period_us is None else period_us)

    def percentile(self, q: int, p: float) -> float:
        """The p-th percentile (0-100) of quantity q, as the upper edge of its bin (us)."""
        n = self.counts[q]
        if n == 0:
            return math.nan
        rank = max(1, math.ceil(p / 100.0 * n))
        b = int(np.searchsorted(np.cumsum(self.hist[q]), rank))
        return min(10 ** (_LOG_LO + (b + 1) * _STEP), self.maxima[q])

    def summary(self) -> dict:
        """``{quantity: {p50, p99, p99.9, max, n}}`` in microseconds."""
        return {name: {"p50": self.percentile(i, 50), "p99": self.percentile(i, 99),
                       "p99.9": self.percentile(i, 99.9), "max": float(self.maxima[i]) if self.counts[i] else math.nan,
                       "n": int(self.counts[i])}
                for i, name in enumerate(QUANTITIES)}
