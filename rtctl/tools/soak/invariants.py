"""The soak's verdict: invariants over what the harness measured, each one pass or fail with one line.

Every check returns {"name", "ok", "detail", "figures"}: ``detail`` is one
line a report (or a CI log) can show as it is, naming what failed and by how
much; ``figures`` the numbers behind it.  A bound the campaign sets but the
soak could not measure (no process ran long enough to fit a slope, too few
windows to compare thirds) fails: a soak that measured nothing has shown
nothing, and a PASS would say otherwise.  A bound the campaign leaves out is
not checked.

Units of the bounds: rss_mb_per_hour in MB (10^6 bytes) per hour,
fds_per_hour and threads_per_hour in entries per hour; latency_ratio and
rms_ratio are ratios of medians (last third of the windows over the first);
wake_p99_us in microseconds.
"""
from __future__ import annotations

import math

import numpy as np

from rtctl.tools.soak.trend import MIN_SEGMENT, growth, segment_slopes

MB = 1e6
# (bound key, sample key, scale from the sample's unit to the bound's, what it is)
GROWTH = (("rss_mb_per_hour", "rss_bytes", 1 / MB, "RSS", "MB/h"),
          ("fds_per_hour", "fds", 1.0, "open fds", "/h"),
          ("threads_per_hour", "threads", 1.0, "threads", "/h"))


def invariant(name: str, ok: bool, detail: str, figures: dict | None = None) -> dict:
    return {"name": name, "ok": bool(ok), "detail": detail, "figures": figures or {}}


# ---------------------------------------------------------------------------------------------- growth
def growth_figures(samples: list[dict], skip_s: float = 0.0) -> dict:
    """Each quantity's growth per hour in the bounds' units (the worst process), and per process."""
    figures: dict = {"skip_s": skip_s, "samples": len(samples)}
    per_process: list[dict] = []
    for bound, key, scale, _, _ in GROWTH:
        figures[bound] = growth(samples, key, skip_s) * scale
        for i, seg in enumerate(segment_slopes(samples, key, skip_s)):     # the same processes, in order
            if i == len(per_process):
                per_process.append({k: seg[k] for k in ("pid", "from_s", "to_s", "n")})
            per_process[i][bound] = seg["slope_per_hour"] * scale
    cpu = [s["slope_per_hour"] for s in segment_slopes(samples, "cpu_s", skip_s) if math.isfinite(s["slope_per_hour"])]
    figures["cpu_percent"] = max(cpu) / 36.0 if cpu else math.nan     # CPU s per hour -> % of one core
    figures["segments"] = per_process
    return figures


def check_growth(samples: list[dict], bounds: dict, skip_s: float | None = None) -> dict:
    """RSS, fds and threads per hour, each process after its warm-up (``skip_s``, default
    bounds["warmup_s"] or 0), against bounds rss_mb_per_hour, fds_per_hour, threads_per_hour."""
    skip = float(bounds.get("warmup_s", 0.0) if skip_s is None else skip_s)
    figures = growth_figures(samples, skip)
    problems, shown = [], []
    for bound, _, _, what, unit in GROWTH:
        if bound not in bounds:
            continue
        value, limit = figures[bound], float(bounds[bound])
        if not math.isfinite(value):
            problems.append(f"{what} growth not measured: no process has {MIN_SEGMENT} samples "
                            f"{skip:g} s after its start")
        elif value > limit:
            problems.append(f"{what} grows {value:.3g} {unit} > {limit:g} {unit}")
        else:
            shown.append(f"{what} {value:.3g} {unit} <= {limit:g}")
    if problems:
        return invariant("growth", False, "; ".join(problems), figures)
    return invariant("growth", True, "; ".join(shown) or "no growth bounds set", figures)


# ---------------------------------------------------------------------------------------------- stability
def thirds(values: list[float]) -> tuple[float, float]:
    """The medians of the first and the last third of ``values`` (NaN ignored)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    third = x.size // 3
    if third == 0:
        return math.nan, math.nan
    return float(np.median(x[:third])), float(np.median(x[-third:]))


def ratio(first: float, last: float) -> float:
    """last / first; 1 when both are 0 (a simulated clock's latency), inf when only first is."""
    if first == 0.0:
        return 1.0 if last == 0.0 else math.inf
    return last / first


def check_stability(windows: list[dict], bounds: dict) -> dict:
    """Latency p99 and tracking RMS per window do not drift: the median of the last third of the
    windows over the first third's, at most bounds["latency_ratio"] and (per joint, windows with
    rows in run only) bounds["rms_ratio"]; every window's p99 at most bounds["wake_p99_us"]."""
    figures: dict = {"windows": len(windows)}
    problems, shown = [], []
    timed = [w for w in windows if w["rows"]]
    if "latency_ratio" in bounds:
        first, last = thirds([w["wake_p99_us"] for w in timed])
        r = ratio(first, last)
        figures.update(wake_p99_first_us=first, wake_p99_last_us=last, latency_ratio=r)
        _judge(problems, shown, "wake p99", r, float(bounds["latency_ratio"]),
               f"{last:.1f} us / {first:.1f} us", len(timed))
    if "rms_ratio" in bounds:
        ran = [w for w in windows if w.get("run_rows")]
        n_joints = max((len(w["rms"]) for w in ran), default=0)
        figures["rms_ratio"] = []
        for j in range(n_joints):
            first, last = thirds([w["rms"][j] for w in ran if j < len(w["rms"])])
            r = ratio(first, last)
            figures["rms_ratio"].append(r)
            _judge(problems, shown, f"joint {j + 1} RMS", r, float(bounds["rms_ratio"]),
                   f"{last:.3e} / {first:.3e} rad", len(ran))
        if not n_joints:
            problems.append("tracking RMS not measured: no window has rows in state run")
    if "wake_p99_us" in bounds:
        limit = float(bounds["wake_p99_us"])
        p99 = [(w["wake_p99_us"], i) for i, w in enumerate(windows) if w["rows"] and math.isfinite(w["wake_p99_us"])]
        worst, at = max(p99, default=(math.nan, -1))
        figures.update(wake_p99_worst_us=worst, wake_p99_worst_window=at)
        if not p99:
            problems.append("wake p99 not measured: no window has timing")
        elif worst > limit:
            w = windows[at]
            problems.append(f"wake p99 {worst:.1f} us > {limit:g} us in window {at} "
                            f"({w['start_s']:g}-{w['end_s']:g} s)")
        else:
            shown.append(f"wake p99 <= {worst:.1f} us <= {limit:g} us")
    if problems:
        return invariant("stability", False, "; ".join(problems), figures)
    return invariant("stability", True, "; ".join(shown) or "no stability bounds set", figures)


def _judge(problems: list, shown: list, what: str, r: float, limit: float, values: str, n: int) -> None:
    if math.isnan(r):
        problems.append(f"{what} drift not measured: {n} windows, need 3")
    elif r > limit:
        problems.append(f"{what} last third / first third {r:.2f} > {limit:g} ({values})")
    else:
        shown.append(f"{what} ratio {r:.2f} <= {limit:g}")


# ---------------------------------------------------------------------------------------------- events
def check_events(events: list[dict]) -> dict:
    """Every event of the schedule had the reaction it expected (the harness sets each one's ok)."""
    failed = [i for i, e in enumerate(events) if e.get("ok") is not True]
    figures = {"events": len(events), "failed": len(failed), "first_failed": failed[0] if failed else None}
    if not failed:
        return invariant("events", True, f"all {len(events)} events as expected", figures)
    i = failed[0]
    e = events[i]
    at = e.get("at_s")
    when = f" at {at:g} s" if isinstance(at, (int, float)) else ""
    detail = e.get("detail") or ("not judged" if e.get("ok") is None else "failed")
    more = f" ({len(failed) - 1} more failed)" if len(failed) > 1 else ""
    return invariant("events", False, f"event {e.get('index', i)} ({e.get('kind', '?')}{when}): {detail}{more}",
                     figures)


# ---------------------------------------------------------------------------------------------- segments
def check_segments(segments: list[dict]) -> dict:
    """Each run segment's telemetry is contiguous from its start (its "contiguous": a bool, or the
    dict of rtctl.tools.soak.windows.contiguity) and lost at most its "lost_allowed" rows (a
    SIGKILL may lose the tail the writer had not flushed)."""
    problems = []
    for i, seg in enumerate(segments):
        name = f"segment {seg.get('index', i)} (pid {seg.get('pid', '?')})"
        why = _segment_problem(seg)
        if why:
            problems.append(f"{name}: {why}")
    figures = {"segments": len(segments), "failed": len(problems),
               "lost_rows": sum(int(s.get("lost_rows") or 0) for s in segments)}
    if problems:
        more = f" ({len(problems) - 1} more)" if len(problems) > 1 else ""
        return invariant("segments", False, problems[0] + more, figures)
    return invariant("segments", True, f"{len(segments)} segments contiguous, {figures['lost_rows']} rows lost "
                                       f"within what each allows", figures)


def _segment_problem(seg: dict) -> str | None:
    cont = seg.get("contiguous")
    if isinstance(cont, dict):
        if not cont.get("from_start", False):
            return f"telemetry starts at t = {cont.get('first_t')} s, not at tick 0"
        if cont.get("lost") or cont.get("duplicated"):
            return f"telemetry has {cont.get('lost')} ticks missing inside, {cont.get('duplicated')} duplicated"
    elif cont is not True:
        return seg.get("detail") or "telemetry not contiguous from its start"
    lost, allowed = seg.get("lost_rows"), int(seg.get("lost_allowed") or 0)
    if lost is None:
        return "lost rows not measured"
    if lost > allowed:
        return f"{lost} rows lost, {allowed} allowed"
    return None


# ---------------------------------------------------------------------------------------------- frames
def frame_counts(counters: dict, prefix: str) -> dict[str, int]:
    """{kind: n} of the counters named ``prefix`` + kind (the master's ``sent_``, the drives' ``received_``)."""
    return {k[len(prefix):]: int(v) for k, v in counters.items() if k.startswith(prefix)}


def frame_delta(after: dict[str, int], before: dict[str, int]) -> dict[str, int]:
    """What a count per kind grew by from ``before`` to ``after`` (a kind missing is 0)."""
    return {k: after.get(k, 0) - before.get(k, 0) for k in sorted(set(after) | set(before))
            if after.get(k, 0) != before.get(k, 0)}


def check_frames(segments: list[dict] | None) -> dict:
    """The daemon and the emulated drives agree on every frame they exchanged: per segment, each kind's
    count the daemon sent (its summary's ``sent_*``) equals what the drives received in it.

    ``segments``: one entry per daemon process, ``{"segment": k, "sent": {kind: n}, "received":
    {kind: n}}`` (``"settled": False``: the drives' counts were still changing when read, said with a
    mismatch), or ``{"segment": k, "not_compared": why}`` (no summary, drives replaced, ...): listed
    in the figures and the detail, never skipped silently.  None: real drives, no record to compare
    with (not applicable).  No segment compared fails: a soak that compared nothing has shown nothing."""
    if segments is None:
        return invariant("frames", True, "real drives: no emulator record, not applicable", {"applicable": False})
    compared = [s for s in segments if "not_compared" not in s]
    skipped = [{"segment": s["segment"], "reason": s["not_compared"]} for s in segments if "not_compared" in s]
    kinds: dict[str, dict[str, int]] = {}
    mismatches = []
    for seg in compared:
        sent, received = seg["sent"], seg["received"]
        for kind in sorted(set(sent) | set(received)):
            n_sent, n_received = sent.get(kind, 0), received.get(kind, 0)
            total = kinds.setdefault(kind, {"sent": 0, "received": 0})
            total["sent"] += n_sent
            total["received"] += n_received
            if n_sent != n_received:
                mismatches.append({"segment": seg["segment"], "kind": kind, "sent": n_sent, "received": n_received,
                                   "settled": seg.get("settled", True)})
    figures = {"applicable": True, "compared": [s["segment"] for s in compared], "not_compared": skipped,
               "kinds": dict(sorted(kinds.items())), "mismatches": mismatches}
    unchecked = ("; not compared: " + ", ".join(f"segment {s['segment']} ({s['reason']})" for s in skipped)
                 if skipped else "")
    if mismatches:
        m = mismatches[0]
        extra = len(mismatches) - 1
        more = f" ({extra} more mismatch{'es' if extra > 1 else ''})" if extra else ""
        unsettled = "" if m["settled"] else " (their counts were still changing when read after it ended)"
        return invariant("frames", False, f"segment {m['segment']}: {m['kind']}: the daemon sent {m['sent']}, the "
                                          f"drives received {m['received']}{unsettled}{more}", figures)
    if not compared:
        return invariant("frames", False, "no segment could be compared" + unchecked, figures)
    frames = sum(k["sent"] for k in kinds.values())
    return invariant("frames", True, f"{len(compared)} segments: the drives received each of the {frames} frames "
                                     f"the daemon sent, per kind ({', '.join(kinds)}){unchecked}", figures)


def first_failure(invariants: list[dict]) -> str | None:
    """"name: detail" of the first invariant that failed, or None when all passed."""
    for inv in invariants:
        if not inv["ok"]:
            return f"{inv['name']}: {inv['detail']}"
    return None
