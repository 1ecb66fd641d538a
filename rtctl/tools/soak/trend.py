"""Trends of a soak's process samples: how fast memory, file descriptors and threads grow.

A leak is a slope, not a level: the daemon's RSS after warm-up is whatever
its arrays and JIT caches take, and only its growth per hour says whether it
would run for a month.  The slope is a least-squares fit, so the noise of
single samples (the allocator's steps, a GC) averages out over a long series.

Samples span restarts: every process (pid) is a segment of its own, fitted
on its own after its warm-up, and the growth is the largest slope of any
segment long enough to fit.  One fit over all samples would let a restart's
drop (a new process starts small) cancel the leak of the process before or
after it; and a fresh process's first ramp (imports, JIT compilation, the
first telemetry blocks) is growth that stops, not a leak.
"""
from __future__ import annotations

import math

import numpy as np

MIN_POINTS = 3          # a line through fewer is no trend
MIN_SEGMENT = 5         # samples after warm-up a process needs before its slope counts


def slope_per_hour(t_s, values) -> float:
    """The least-squares slope of ``values`` over ``t_s`` (seconds), per hour; NaN with fewer than
    MIN_POINTS finite points or no spread in time."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray([math.nan if x is None else x for x in values], dtype=float)
    keep = np.isfinite(t) & np.isfinite(v)
    t, v = t[keep], v[keep]
    if t.size < MIN_POINTS:
        return math.nan
    dt = t - t.mean()
    spread = float(np.dot(dt, dt))
    if spread == 0.0:
        return math.nan
    return float(np.dot(dt, v - v.mean())) / spread * 3600.0


def segments(samples: list[dict]) -> list[list[dict]]:
    """The samples split per process: a new segment wherever the pid changes (a restart)."""
    out: list[list[dict]] = []
    for s in samples:
        if out and out[-1][-1]["pid"] == s["pid"]:
            out[-1].append(s)
        else:
            out.append([s])
    return out


def after_warmup(segment: list[dict], skip_s: float) -> list[dict]:
    """The samples of one process at least ``skip_s`` after it started: by its age when the samples
    carry it (procstats.sample), else after the segment's first sample."""
    if not segment:
        return []
    if all(s.get("age_s") is not None for s in segment):
        return [s for s in segment if s["age_s"] >= skip_s]
    first = segment[0]["t_s"]
    return [s for s in segment if s["t_s"] - first >= skip_s]


def segment_slopes(samples: list[dict], key: str, skip_s: float = 0.0) -> list[dict]:
    """Per process: {"pid", "from_s", "to_s", "n" (samples after warm-up), "slope_per_hour" (of
    ``key``, NaN when n < MIN_SEGMENT)}."""
    out = []
    for segment in segments(samples):
        kept = after_warmup(segment, skip_s)
        slope = (slope_per_hour([s["t_s"] for s in kept], [s.get(key) for s in kept])
                 if len(kept) >= MIN_SEGMENT else math.nan)
        out.append({"pid": segment[0]["pid"], "from_s": kept[0]["t_s"] if kept else math.nan,
                    "to_s": kept[-1]["t_s"] if kept else math.nan, "n": len(kept), "slope_per_hour": slope})
    return out


def growth(samples: list[dict], key: str, skip_s: float = 0.0) -> float:
    """The growth of ``key`` per hour: the largest slope of any process long enough to fit
    (:func:`segment_slopes`), NaN when none is."""
    slopes = [s["slope_per_hour"] for s in segment_slopes(samples, key, skip_s) if math.isfinite(s["slope_per_hour"])]
    return max(slopes) if slopes else math.nan
