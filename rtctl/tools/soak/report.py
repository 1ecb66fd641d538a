"""The soak's report: the whole result as JSON, and one Markdown page with its figures.

``report.json`` is the result dict as the harness made it (strict JSON: NaN
and infinities as null, paths as strings), for a CI job or a later
comparison of two soaks.  ``report.md`` is for a person: the verdict first
(PASS, or FAIL and the first invariant that failed), then the invariants,
the event timeline, the run segments (one per daemon process), the frames
the daemon sent against those the drives received (per kind, and the
segments not compared), the windows and the resources' growth, then the
figures.

The figures are PNGs beside the page, linked by relative names, so the
folder moves as one.  matplotlib is an optional extra (``pip install
'rtctl[plot]'``), imported inside :func:`write_figures` through its object
interface and the Agg canvas (as rtctl.tools.plot does); without it the page
is written without figures and says why.

Windows are drawn against the soak's time when they carry it: "soak_s" (the
window's start on it), or "segment" (the index of their run segment, whose
"started_s" is added to their own start_s); else against their own run time.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rtctl.runtime.jsonfile import write_json
from rtctl.tools.plot import save_figures
from rtctl.tools.report import to_markdown
from rtctl.tools.soak.invariants import GROWTH, growth_figures

JSON_NAME, PAGE_NAME = "report.json", "report.md"
FIGURES = {"rms": "Tracking RMS per window", "latency": "Wake-up latency per window",
           "resources": "Memory, open files and threads (restarts dashed)", "events": "Event timeline"}


def write_report(result: dict, out_dir) -> list[Path]:
    """Write report.json, report.md and the figures of ``result`` into ``out_dir`` (created); return
    the files written, the JSON and the page first."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_path, page_path = out / JSON_NAME, out / PAGE_NAME
    write_json(str(json_path), plain(result))
    try:
        figures, why = write_figures(result, out), None
    except ImportError:
        figures, why = [], "matplotlib is not installed (pip install 'rtctl[plot]')"
    blocks = page(result) + [("h2", "Figures")]
    if why:
        blocks.append(("p", f"No figures: {why}."))
    blocks += [("image", FIGURES[p.stem], p.name) for p in figures]
    page_path.write_text(to_markdown(blocks), encoding="utf-8")
    return [json_path, page_path, *figures]


def plain(value):
    """``value`` with what JSON cannot hold made plain: arrays, tuples and sets as lists, anything else
    that is not a JSON value (a path, an enum) as its text; NaN and infinities are left to
    jsonfile.json_safe (null)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if value is None or isinstance(value, (str, int, float, np.generic)):
        return value
    return str(value)


# ---------------------------------------------------------------------------------------------- the page
def verdict(result: dict) -> str:
    if result.get("ok"):
        return "PASS"
    return "FAIL: " + (result.get("first_failure") or ("interrupted" if result.get("interrupted") else "no verdict"))


def page(result: dict) -> list[tuple]:
    """The page as rtctl.tools.report's blocks (rendered by its to_markdown)."""
    return [("h1", f"rtctl soak: {result.get('campaign', '?')}"), ("p", f"**{verdict(result)}**"),
            ("list", _header(result)), *_invariants(result), *_events(result), *_segments(result),
            *_frames(result), *_windows(result), *_resources(result)]


def _header(result: dict) -> list[str]:
    items = [f"campaign: {result.get('campaign', '?')}", f"started (UTC): {result.get('started_utc', '?')}",
             f"duration: {_num(result.get('duration_s'), '.1f')} s of schedule, {_num(result.get('wall_s'), '.1f')} s "
             f"wall clock"]
    if result.get("interrupted"):
        items.append("interrupted: the soak was stopped before its schedule ended")
    counts = [f"{len(result.get(k) or [])} {k}" for k in ("events", "segments", "windows", "samples")]
    return items + [", ".join(counts)]


def _invariants(result: dict) -> list[tuple]:
    rows = [[inv["name"], "pass" if inv["ok"] else "FAIL", inv["detail"]] for inv in result.get("invariants") or []]
    return [("h2", "Invariants"), _table_or(["invariant", "ok", "detail"], rows, "No invariants checked.")]


def _events(result: dict) -> list[tuple]:
    header = ["#", "time [s]", "kind", "params", "expected", "observed", "reaction [s]", "ok", "detail"]
    rows = [[e.get("index", i), _num(e.get("at_s"), ".1f"), e.get("kind", "?"), _pairs(e.get("params")),
             _pairs(e.get("expect")), _pairs(e.get("observed")), _num(e.get("reaction_s"), ".3f"),
             _ok(e.get("ok")), e.get("detail") or ""]
            for i, e in enumerate(result.get("events") or [])]
    return [("h2", "Events"), _table_or(header, rows, "No events scheduled.")]


def _segments(result: dict) -> list[tuple]:
    header = ["#", "pid", "start [s]", "end [s]", "exit code", "rows", "lost rows", "lost allowed", "contiguous"]
    rows = []
    for i, s in enumerate(result.get("segments") or []):
        cont = s.get("contiguous")
        if isinstance(cont, dict):
            cont = cont.get("contiguous")
        rows.append([s.get("index", i), s.get("pid", "-"), _num(s.get("started_s"), ".1f"),
                     _num(s.get("ended_s"), ".1f"), _text(s.get("exit_code")), _text(s.get("rows")),
                     _text(s.get("lost_rows")), _text(s.get("lost_allowed", 0)), _ok(cont)])
    return [("h2", "Run segments"), _table_or(header, rows, "No daemon process ran.")]


def _frames(result: dict) -> list[tuple]:
    """The invariant frames' figures: per kind the totals compared, the mismatches, the segments not compared."""
    inv = next((i for i in result.get("invariants") or [] if i["name"] == "frames"), None)
    blocks: list[tuple] = [("h2", "Frames sent and received")]
    figures = (inv or {}).get("figures") or {}
    if not figures.get("applicable"):
        return blocks + [("p", inv["detail"] if inv else "Not checked.")]
    rows = [[kind, t["sent"], t["received"], _ok(t["sent"] == t["received"])]
            for kind, t in (figures.get("kinds") or {}).items()]
    compared = figures.get("compared") or []
    which = f"segment{'s' if len(compared) != 1 else ''} {', '.join(str(k) for k in compared)}" if compared else \
        "no segment"
    blocks += [("p", f"Totals over the segments compared ({which}): the daemon's sent_* counts against the "
                     f"emulated drives' received_* between each segment's start and end."),
               _table_or(["kind", "sent by the daemon", "received by the drives", "agree"], rows,
                         "No frames compared.")]
    if figures.get("mismatches"):
        blocks.append(("table", ["segment", "kind", "sent", "received", "drives' counts settled"],
                       [[m["segment"], m["kind"], m["sent"], m["received"], _ok(m.get("settled"))]
                        for m in figures["mismatches"]]))
    skipped = [f"segment {s['segment']}: {s['reason']}" for s in figures.get("not_compared") or []]
    if skipped:
        blocks += [("p", "Not compared:"), ("list", skipped)]
    return blocks


def _windows(result: dict) -> list[tuple]:
    windows = result.get("windows") or []
    n_joints = max((len(w.get("rms") or []) for w in windows), default=0)
    with_segment = any("segment" in w for w in windows)
    with_soak = any(w.get("soak_s") is not None for w in windows)
    header = (["#"] + (["segment"] if with_segment else []) + (["soak time [s]"] if with_soak else [])
              + ["run time [s]", "rows", "run rows", "wake p50 [us]", "wake p99 [us]", "wake max [us]",
                 "compute p99 [us]", "late", "skipped"]
              + [f"RMS {j + 1} [rad]" for j in range(n_joints)])
    rows = []
    for i, w in enumerate(windows):
        rms = list(w.get("rms") or []) + [None] * n_joints
        rows.append([i] + ([_text(w.get("segment"))] if with_segment else [])
                    + ([_num(w.get("soak_s"), ".1f")] if with_soak else [])
                    + [f"{w['start_s']:g}-{w['end_s']:g}", w["rows"], w.get("run_rows", "-"),
                       _num(w["wake_p50_us"], ".1f"), _num(w["wake_p99_us"], ".1f"), _num(w["wake_max_us"], ".1f"),
                       _num(w["compute_p99_us"], ".1f"), w["late"], w["skipped"]]
                    + [_num(r, ".3e") for r in rms[:n_joints]])
    return [("h2", "Windows"), _table_or(header, rows, "No recording was cut into windows.")]


def _resources(result: dict) -> list[tuple]:
    samples = result.get("samples") or []
    growth = next((inv for inv in result.get("invariants") or [] if inv["name"] == "growth"), None)
    skip = float((growth or {}).get("figures", {}).get("skip_s", result.get("warmup_s", 0.0)) or 0.0)
    blocks: list[tuple] = [("h2", "Memory, open files, threads")]
    if not samples:
        return blocks + [("p", "No process samples.")]
    figures = growth_figures(samples, skip)
    units = [f"{what} [{unit}]" for _, _, _, what, unit in GROWTH]
    rows = [[seg["pid"], _num(seg["from_s"], ".0f"), _num(seg["to_s"], ".0f"), seg["n"]]
            + [_num(seg[bound], ".3g") for bound, *_ in GROWTH] for seg in figures["segments"]]
    rows.append(["worst", "", "", ""] + [_num(figures[bound], ".3g") for bound, *_ in GROWTH])
    note = (f"Least-squares slopes per process, {skip:g} s after each start (warm-up left out); processes with "
            f"fewer than 5 samples after it have none. CPU: {_num(figures['cpu_percent'], '.1f')} % of one core "
            f"(the busiest process).")
    return blocks + [("table", ["pid", "from [s]", "to [s]", "samples"] + units, rows), ("p", note)]


def _table_or(header: list[str], rows: list[list], none: str) -> tuple:
    return ("table", header, rows) if rows else ("p", none)


def _num(value, fmt: str) -> str:
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        return "-" if value is None else str(value)
    return format(float(value), fmt) if math.isfinite(value) else ("-" if math.isnan(value) else str(float(value)))


def _text(value) -> str:
    return "-" if value is None else str(value)


def _ok(value) -> str:
    return {True: "yes", False: "NO", None: "-"}.get(value, str(value))


def _pairs(d) -> str:
    if not d:
        return ""
    if not isinstance(d, dict):
        return str(d)
    return ", ".join(f"{k}={_num(v, 'g') if isinstance(v, float) else v}" for k, v in d.items())


# ---------------------------------------------------------------------------------------------- figures
def write_figures(result: dict, out: Path) -> list[Path]:
    """The PNGs of ``result`` that have data to draw, in FIGURES' order; ImportError without matplotlib."""
    from matplotlib.figure import Figure  # optional extra; the Figure object API, never pyplot

    makers = {"rms": _rms_figure, "latency": _latency_figure, "resources": _resources_figure,
              "events": _events_figure}
    return save_figures(out, FIGURES, lambda name: makers[name](result, Figure))


def window_times(result: dict) -> np.ndarray:
    """Each window's middle on the soak's time when it says where it falls, else its own run time."""
    started = {s.get("index", i): s.get("started_s") for i, s in enumerate(result.get("segments") or [])}
    out = []
    for w in result.get("windows") or []:
        mid = (w["start_s"] + w["end_s"]) / 2
        if w.get("soak_s") is not None:
            mid = w["soak_s"] + (w["end_s"] - w["start_s"]) / 2
        elif started.get(w.get("segment")) is not None:
            mid += started[w["segment"]]
        out.append(mid)
    return np.asarray(out, dtype=float)


def _values(rows, key) -> np.ndarray:
    return np.asarray([math.nan if r.get(key) is None else r[key] for r in rows], dtype=float)


def _rms_figure(result: dict, Figure):
    windows = [w for w in result.get("windows") or []]
    if not any(w.get("run_rows") for w in windows):
        return None
    t = window_times(result)
    fig = Figure(figsize=(10, 4))
    ax = fig.add_subplot()
    n_joints = max(len(w.get("rms") or []) for w in windows)
    for j in range(n_joints):
        rms = np.asarray([w["rms"][j] if j < len(w.get("rms") or []) and w["rms"][j] is not None else math.nan
                          for w in windows], dtype=float)
        _per_segment(ax, windows, t, rms, f"C{j}", f"joint {j + 1}")
    _log_if_positive(ax)
    ax.set(xlabel="time [s]", ylabel="RMS of q_ref - q_meas [rad]", title=FIGURES["rms"])
    ax.legend()
    ax.grid(True, alpha=0.3)
    return fig


def _latency_figure(result: dict, Figure):
    windows = [w for w in result.get("windows") or []]
    if not any(w["rows"] for w in windows):
        return None
    t = window_times(result)
    fig = Figure(figsize=(10, 4))
    ax = fig.add_subplot()
    for i, (key, label) in enumerate((("wake_p50_us", "p50"), ("wake_p99_us", "p99"), ("wake_max_us", "max"))):
        _per_segment(ax, windows, t, _values(windows, key), f"C{i}", label)
    _log_if_positive(ax)
    ax.set(xlabel="time [s]", ylabel="wake-up latency [us]", title=FIGURES["latency"])
    ax.legend()
    ax.grid(True, alpha=0.3)
    return fig


def _per_segment(ax, windows: list[dict], t: np.ndarray, y: np.ndarray, color: str, label: str) -> None:
    """One line per run segment (a restart breaks the line, it does not join two processes), one colour."""
    segment = np.asarray([w.get("segment", 0) for w in windows])
    for i, k in enumerate(dict.fromkeys(segment.tolist())):
        mine = segment == k
        ax.plot(t[mine], y[mine], marker=".", color=color, label=label if i == 0 else None)


def _resources_figure(result: dict, Figure):
    samples = result.get("samples") or []
    if not samples:
        return None
    t = _values(samples, "t_s")
    restarts = [s["started_s"] for s in (result.get("segments") or [])[1:] if s.get("started_s") is not None]
    fig = Figure(figsize=(10, 7))
    axes = fig.subplots(3, 1, sharex=True)
    for ax, (key, scale, label) in zip(axes, (("rss_bytes", 1e-6, "RSS [MB]"), ("fds", 1.0, "open fds"),
                                              ("threads", 1.0, "threads"))):
        for pid in dict.fromkeys(s["pid"] for s in samples):        # one line per process, in order
            mine = np.asarray([s["pid"] == pid for s in samples])
            ax.plot(t[mine], _values(samples, key)[mine] * scale, ".-", markersize=2)
        for at in restarts:
            ax.axvline(at, color="0.4", linestyle="--", linewidth=1)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(FIGURES["resources"])
    axes[-1].set_xlabel("time [s]")
    return fig


def _events_figure(result: dict, Figure):
    events = result.get("events") or []
    if not events:
        return None
    kinds = list(dict.fromkeys(str(e.get("kind", "?")) for e in events))
    fig = Figure(figsize=(10, 1.5 + 0.4 * len(kinds)))
    ax = fig.add_subplot()
    for e in events:
        y = kinds.index(str(e.get("kind", "?")))
        at = e.get("at_s")
        if at is None:
            continue
        color = "tab:green" if e.get("ok") is True else "tab:red"
        if e.get("reaction_s") is not None and math.isfinite(e["reaction_s"]):
            ax.plot([at, at + e["reaction_s"]], [y, y], color=color, linewidth=4, alpha=0.5)
        ax.plot([at], [y], marker="o" if e.get("ok") is True else "X", color=color, markersize=8)
    ax.set_yticks(range(len(kinds)), kinds)
    ax.set_ylim(-0.5, len(kinds) - 0.5)
    ax.set(xlabel="time [s] (bars: reaction time; red: not as expected)", title=FIGURES["events"])
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def _log_if_positive(ax) -> None:
    """Log scale when every drawn value is positive (a simulated clock's latency is all zeros)."""
    values = np.concatenate([np.asarray(line.get_ydata(), dtype=float) for line in ax.get_lines()] or [np.zeros(0)])
    values = values[np.isfinite(values)]
    if values.size and np.all(values > 0):
        ax.set_yscale("log")
