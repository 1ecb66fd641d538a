"""A recording cut into windows of run time: latency, late and missing ticks, tracking per window.

A soak's question is whether hour five looks like hour one.  Whole-run
percentiles answer a different one (how bad was the worst moment), so the
recording is cut into windows of ``window_s`` seconds of run time (the t
column, ticks x period) and each window gets its own figures; the
invariants then compare the windows (rtctl.tools.soak.invariants).

Windows are whole numbers of ticks counted from the recording's first
tick, so a window's row count is exact: ``window_s / period`` rows when no
tick is missing.  A window with no rows at all (a stall longer than a
window) is kept, with its figures NaN, so the gap shows.

:func:`contiguity` checks one run segment's rows: every tick from the first
to the last exactly once.  A tick absent from t is either one the loop
skipped (it woke a whole period late and went on with the tick due then:
the row after the gap says so, its wake_us covers the gap) or a row the
recording lost.
"""
from __future__ import annotations

import math

import numpy as np

from rtctl.model.errors import RtctlError
from rtctl.runtime.states import RUN
from rtctl.tools.report import period_of

MAX_GAPS_LISTED = 10


def tick_period(rec, period: float | None = None) -> float:
    """``period`` (s) when given, else the recording's own (its run metadata, else its t steps)."""
    value = float(period) if period is not None else period_of(rec)
    if not (math.isfinite(value) and value > 0):
        raise RtctlError(f"recording {_name(rec)}: no tick period (give one: a CSV does not record it)")
    return value


def ticks(rec, period: float) -> np.ndarray:
    """Each row's tick number, t / period rounded (t is k * period, written as a float)."""
    return np.rint(rec.column("t") / period).astype(np.int64)


def windows(rec, window_s: float, period: float | None = None) -> list[dict]:
    """The figures of each window of ``window_s`` s of run time of recording ``rec``, in time order:
    {"start_s", "end_s", "rows", "wake_p50_us", "wake_p99_us", "wake_max_us", "compute_p99_us",
    "skipped" (ticks of the window absent from t), "late" (rows with wake_us > period: the loop
    woke after the tick's deadline), "rms" (per joint, q_ref - q_meas over the rows in state run;
    NaN without any), "run_rows"}."""
    period = tick_period(rec, period)
    per = max(1, int(round(window_s / period)))
    if rec.rows.shape[0] == 0:
        return []
    k = ticks(rec, period)
    order = np.argsort(k, kind="stable")
    k = k[order]
    first, last = int(k[0]), int(k[-1])
    bounds = np.searchsorted(k, np.arange(first, last + per + 1, per))
    columns = _Columns(rec, order)
    out = []
    for w in range(len(bounds) - 1):
        a, b = int(bounds[w]), int(bounds[w + 1])
        start = first + w * per
        if start > last:
            break
        span = min(per, last - start + 1)           # the last window ends at the last tick
        out.append(_window(columns, slice(a, b), k[a:b], start, per, span, period))
    return out


class _Columns:
    """The columns the windows read, in tick order."""

    def __init__(self, rec, order: np.ndarray):
        def col(name):
            return rec.column(name)[order] if name in rec.columns else np.full(order.size, math.nan)
        self.wake = col("wake_us")
        self.compute = col("compute_us")
        self.run = col("state") == RUN if "state" in rec.columns else np.ones(order.size, dtype=bool)
        self.errors = [col(f"q{i}_ref") - col(f"q{i}_meas") for i in range(1, rec.n_joints + 1)]


def _window(c: _Columns, rows: slice, k: np.ndarray, start: int, per: int, span: int, period: float) -> dict:
    wake, compute, run = c.wake[rows], c.compute[rows], c.run[rows]
    p50, p99 = _percentiles(wake, (50, 99))
    unique = int(np.unique(k).size)
    return {"start_s": start * period, "end_s": (start + per) * period, "rows": int(k.size),
            "wake_p50_us": p50, "wake_p99_us": p99, "wake_max_us": _max(wake),
            "compute_p99_us": _percentiles(compute, (99,))[0],
            "skipped": span - unique, "late": int(np.count_nonzero(wake > period * 1e6)),
            "rms": [_rms(e[rows][run]) for e in c.errors], "run_rows": int(np.count_nonzero(run))}


def _percentiles(x: np.ndarray, q: tuple) -> list[float]:
    x = x[np.isfinite(x)]
    return [float(v) for v in np.percentile(x, q)] if x.size else [math.nan] * len(q)


def _max(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else math.nan


def _rms(e: np.ndarray) -> float:
    return math.sqrt(float(np.mean(e * e))) if e.size else math.nan


def contiguity(rec, period: float | None = None) -> dict:
    """Whether recording ``rec`` (one run segment) holds every tick once, from its first to its last:
    {"rows", "first_t", "last_t", "missing" (ticks between the first and the last absent from t),
    "skipped" (of them, those the loop skipped itself: the next row's wake_us covers its gap),
    "lost" (the rest: rows the recording lost), "duplicated" (rows of a tick already seen, or
    going back in time), "gaps" (the first few: {"after_t", "ticks", "skipped_by_loop"}),
    "from_start" (the first row is tick 0), "contiguous" (from the start, nothing lost or
    duplicated)}."""
    period = tick_period(rec, period)
    n = rec.rows.shape[0]
    if n == 0:
        return {"rows": 0, "first_t": math.nan, "last_t": math.nan, "missing": 0, "skipped": 0, "lost": 0,
                "duplicated": 0, "gaps": [], "from_start": False, "contiguous": False}
    k = ticks(rec, period)
    step = np.diff(k)
    duplicated = int(np.count_nonzero(step <= 0))
    gap_at = np.nonzero(step > 1)[0]
    width = step[gap_at] - 1
    wake = rec.column("wake_us")[gap_at + 1] if "wake_us" in rec.columns else np.zeros(gap_at.size)
    by_loop = np.floor(np.nan_to_num(wake) / (period * 1e6) + 1e-6) >= width
    missing, skipped = int(width.sum()), int(width[by_loop].sum())
    t = rec.column("t")
    gaps = [{"after_t": float(t[i]), "ticks": int(w), "skipped_by_loop": bool(s)}
            for i, w, s in zip(gap_at[:MAX_GAPS_LISTED], width, by_loop)]
    from_start = int(k[0]) == 0
    return {"rows": int(n), "first_t": float(t[0]), "last_t": float(t[-1]), "missing": missing,
            "skipped": skipped, "lost": missing - skipped, "duplicated": duplicated, "gaps": gaps,
            "from_start": from_start, "contiguous": from_start and missing == skipped and duplicated == 0}


def _name(rec) -> str:
    return str(rec.paths[0]) if getattr(rec, "paths", None) else "(rows)"
