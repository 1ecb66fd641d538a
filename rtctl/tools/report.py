"""``rtctl report``: one page about a recording, in Markdown or HTML.

The page: a header (the run's robot, controller, trajectory, duration,
clock), the tracking table beside the paper's Table 1 (the columns of
``rtctl run``'s table, :func:`rtctl.tools.results.format_report`), the
faults, the timing percentiles and the figures of :mod:`rtctl.tools.plot`.

The table comes from the run's summary when the recording has it (an MCAP
file closed at the end of its run): the loop's own figures, over every tick
it measured.  Without one (a CSV, a file cut short) it is computed from the
rows in state ``run``, the trajectory itself, and the page says so.

Figures: a Markdown page links PNG files in a folder beside it
(``report.md`` -> ``report-figures/``), relative links, so the page and its
folder move together; an HTML page embeds them as ``data:`` URIs, so it is
one file to mail or attach to an issue.  Without matplotlib (an optional
extra) the page is written without figures and says why.
"""
from __future__ import annotations

import base64
import html
import math
import tempfile
from pathlib import Path

import numpy as np

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime.states import RUN
from rtctl.tools.plot import TITLES, fault_onsets, plot_recording
from rtctl.tools.results import PAPER_TABLE1

FORMATS = {".md": "md", ".html": "html"}
TAIL_S = 5.0            # the "RMS last 5 s" window, as rtctl run's table (rtctl.runtime.stats)
MAX_LISTED = 50         # faults and warnings listed on the page; the rest are counted
TIMING = ("wake_us", "compute_us", "period_us")

# rtctl run's table (rtctl.tools.results.format_report): heading, unit, how a joint's value prints
_TABLE = (("joint", "", None), ("RMS eq. 27", "rad", "rms"), ("RMS^2", "rad^2", "ms"),
          ("Table 1 (paper)", "", "paper"), ("RMS last 5 s", "rad", "rms_tail"), ("max abs e", "rad", "max_abs_err"),
          ("max abs tau", "Nm", "max_abs_tau"), ("saturated ticks", "%", "sat_fraction"))


def report_format(path) -> str:
    """"md" or "html", from the page's suffix; ConfigError naming the path otherwise."""
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise ConfigError(f"report page {path}: the name must end in .md or .html")
    return fmt


def write_report(rec, out_path, fmt: str | None = None) -> list[Path]:
    """Write the page about recording ``rec`` (:mod:`rtctl.runtime.recording`) to ``out_path``,
    ``fmt`` "md" or "html" (default: from the suffix); return the files written, the page first."""
    out = Path(out_path)
    fmt = fmt or report_format(out)
    if fmt not in FORMATS.values():
        raise ConfigError(f"report format {fmt!r}: one of md, html")
    if rec.rows.shape[0] == 0:
        raise RtctlError(f"recording {rec.paths[0]}: no rows to report on")
    blocks = page(rec)
    if fmt == "md":
        folder = out.with_name(out.stem + "-figures")
        figures, why = _figures(rec, folder)
        blocks += _figure_blocks([(p.stem, f"{folder.name}/{p.name}") for p in figures], why)
        text = to_markdown(blocks)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            made, why = _figures(rec, Path(tmp))
            blocks += _figure_blocks([(p.stem, _data_uri(p)) for p in made], why)
        figures = []
        text = to_html(blocks, title=_title(rec))
    out.write_text(text, encoding="utf-8")
    return [out, *figures]


def _figures(rec, folder: Path) -> tuple[list[Path], str | None]:
    """The PNGs of rtctl plot, or none and why (matplotlib is an optional extra)."""
    try:
        return plot_recording(rec, folder), None
    except ConfigError as exc:
        return [], str(exc)


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _figure_blocks(figures: list[tuple[str, str]], why: str | None) -> list[tuple]:
    blocks: list[tuple] = [("h2", "Figures")]
    if why:
        return blocks + [("p", f"No figures: {why}.")]
    return blocks + [("image", TITLES.get(name, name), src) for name, src in figures]


# ---------------------------------------------------------------------------------------------- the page
def page(rec) -> list[tuple]:
    """The page as blocks: ("h1"|"h2"|"p", text), ("list", items), ("table", header, rows),
    ("image", name, src); the renderers below turn them into Markdown or HTML."""
    return [("h1", _title(rec)), ("list", _header(rec)), *_tracking(rec), *_faults(rec), *_timing(rec)]


def _title(rec) -> str:
    return f"rtctl report: {Path(rec.paths[0]).name}" if rec.paths else "rtctl report"


def _about(rec, key: str):
    """What the recording says about its run: the summary's value, else the run metadata's."""
    if rec.summary and rec.summary.get(key) is not None:
        return rec.summary[key]
    return (rec.run or {}).get(key)


def period_of(rec) -> float:
    """The tick period (s): the recording's own, else the median step of its t column (NaN if unknown)."""
    period = _about(rec, "period_s")
    if period is not None:
        return float(period)
    t = rec.column("t")
    return float(np.median(np.diff(t))) if t.size > 1 else math.nan


def _header(rec) -> list[str]:
    unknown = "not recorded"
    rows = rec.rows.shape[0]
    period = period_of(rec)
    items = [f"{k}: {_about(rec, k) or unknown}" for k in ("robot", "controller", "driver", "trajectory")]
    items.append(f"duration: {rows * period:g} s ({rows} rows of {period * 1e3:g} ms)" if math.isfinite(period)
                 else f"duration: {rows} rows")
    items.append(f"clock: {_about(rec, 'clock') or unknown}")
    for key, name in (("started_utc", "started (UTC)"), ("rtctl_version", "rtctl version")):
        if (rec.run or {}).get(key):
            items.append(f"{name}: {rec.run[key]}")
    items.append("files: " + ", ".join(str(p) for p in rec.paths))
    if not getattr(rec, "complete", True):
        items.append("the recording ends without its summary section: it was cut short (a crash, a kill)")
    return items


def _tracking(rec) -> list[tuple]:
    if rec.summary and rec.summary.get("joints"):
        joints = rec.summary["joints"]
        source = "From the run's summary: the loop's figures over every tick it measured."
    else:
        joints = joint_figures(rec)
        n_run = int(np.count_nonzero(_in_run(rec)))
        source = f"Computed from the {n_run} rows in state run (the recording has no summary)."
        if not (rec.run or {}).get("torque_limit"):
            source += " Saturated ticks need the torque limits, which the recording does not hold."
    header = [f"{name} [{unit}]" if unit else name for name, unit, _ in _TABLE]
    rows = [[_cell(key, i, j) for _, _, key in _TABLE] for i, j in enumerate(joints)]
    note = "Table 1 is headed 'mean square error' but eq. 27 takes a square root: both are shown."
    blocks = [("h2", "Tracking, beside the paper's Table 1"), ("p", source), ("table", header, rows), ("p", note)]
    if any(math.isfinite(j.get("rms_true", math.nan)) for j in joints):
        true = ", ".join(f"{j['rms_true']:.4e}" for j in joints)
        blocks.append(("p", f"RMS of the true (unquantized) angle error per joint: {true} rad."))
    return blocks


def _cell(key: str | None, i: int, joint: dict) -> str:
    if key is None:
        return str(i + 1)
    if key == "paper":
        return f"{PAPER_TABLE1[i]:.4e}" if i < len(PAPER_TABLE1) else "-"
    value = joint.get(key, math.nan)
    if value is None or not math.isfinite(value):
        return "-"
    if key == "sat_fraction":
        return f"{value * 100:.2f}"
    return f"{value:.2f}" if key == "max_abs_tau" else f"{value:.4e}"


def _in_run(rec) -> np.ndarray:
    """The rows of the trajectory: state run (every row when the recording has no state column)."""
    if "state" not in rec.columns:
        return np.ones(rec.rows.shape[0], dtype=bool)
    return rec.column("state") == RUN


def joint_figures(rec) -> list[dict]:
    """Per joint, from the rows in state run, the figures of rtctl run's table (rtctl.runtime.stats):
    rms (eq. 27), ms, rms_tail (the last 5 s of them), max_abs_err, max_abs_tau, sat_fraction
    (NaN without torque limits), rms_true (NaN without the plant's angle)."""
    run = _in_run(rec)
    tail = max(1, int(round(TAIL_S / period_of(rec)))) if math.isfinite(period_of(rec)) else run.size
    limits = list((rec.run or {}).get("torque_limit") or [])
    out = []
    for i in range(1, rec.n_joints + 1):
        ref = rec.column(f"q{i}_ref")[run]
        e = ref - rec.column(f"q{i}_meas")[run]
        e_true = ref - rec.column(f"q{i}_true")[run] if f"q{i}_true" in rec.columns else np.full(e.shape, np.nan)
        tau_cmd = rec.column(f"tau{i}_cmd")[run]
        limit = float(limits[i - 1]) if i <= len(limits) and limits[i - 1] is not None else math.nan
        rms = _rms(e)
        out.append({"rms": rms, "ms": rms * rms, "rms_tail": _rms(e[-tail:]),
                    "max_abs_err": float(np.max(np.abs(e))) if e.size else math.nan,
                    "max_abs_tau": float(np.max(np.abs(rec.column(f"tau{i}")[run]))) if e.size else math.nan,
                    "sat_fraction": float(np.mean(np.abs(tau_cmd) >= limit)) if e.size and math.isfinite(limit)
                    else math.nan,
                    "rms_true": _rms(e_true)})
    return out


def _rms(e: np.ndarray) -> float:
    return math.sqrt(float(np.mean(e * e))) if e.size else math.nan


def _faults(rec) -> list[tuple]:
    """The faults of the summary, else the onsets in the fault column; the summary's warnings."""
    blocks: list[tuple] = [("h2", "Faults")]
    faults = rec.faults
    if faults:
        items = [_fault_line(run) for run in _repeats(faults)]
    else:
        items = [f"{f['reason']} at t = {f['t']:.4f} s (row {f['row'] + 1}; from the fault column)"
                 for f in fault_onsets(rec)]
    blocks += _listed(items, "None latched.")
    summary = rec.summary or {}
    if summary.get("stop"):
        s = summary["stop"]
        blocks.append(("p", f"Stopped: {s['reason']} at tick {s['tick']}: {s['detail']}."))
    warnings = summary.get("warnings") or []
    if warnings:
        blocks.append(("p", f"Warnings ({summary.get('warning_count', len(warnings))}):"))
        blocks += _listed([f"{w['reason']} joint {w['joint']} at tick {w['tick']}: {w['detail']}"
                           for w in warnings], "")
    return blocks


def _repeats(faults: list[dict]) -> list[list[dict]]:
    """Consecutive faults of one reason on one joint, grouped: a watchdog that keeps firing through
    the controlled stop reports every tick, and one line says so."""
    runs: list[list[dict]] = []
    for f in faults:
        if runs and (runs[-1][0]["reason"], runs[-1][0].get("joint")) == (f["reason"], f.get("joint")):
            runs[-1].append(f)
        else:
            runs.append([f])
    return runs


def _fault_line(run: list[dict]) -> str:
    f = run[0]
    line = (f"{f['reason']}" + (f" on joint {f['joint']}" if f.get("joint") else "")
            + f" at tick {f['tick']} (t = {f['t']:.4f} s): {f['detail']}")
    if len(run) > 1:
        line += f"; again {len(run) - 1} times, the last at tick {run[-1]['tick']}"
    return line


def _listed(items: list[str], none: str) -> list[tuple]:
    if not items:
        return [("p", none)] if none else []
    more = [f"... and {len(items) - MAX_LISTED} more"] if len(items) > MAX_LISTED else []
    return [("list", items[:MAX_LISTED] + more)]


def _timing(rec) -> list[tuple]:
    """Percentiles in us: the summary's (the loop's own, every tick), else from the columns."""
    timing = (rec.summary or {}).get("timing")
    if timing:
        source = "From the run's summary."
    else:
        timing = {}
        for name in TIMING:
            if name in rec.columns:
                x = rec.column(name)
                x = x[np.isfinite(x)]
                if x.size:
                    p50, p99, p999 = np.percentile(x, [50, 99, 99.9])
                    timing[name] = {"p50": p50, "p99": p99, "p99.9": p999, "max": float(x.max()), "n": x.size}
        source = "From the recording's columns."
    rows = [[name] + [_us(t.get(k)) for k in ("p50", "p99", "p99.9", "max")] + [str(t.get("n", "-"))]
            for name, t in timing.items()]
    if not rows:
        return [("h2", "Timing"), ("p", "No timing columns.")]
    header = ["quantity", "p50 [us]", "p99 [us]", "p99.9 [us]", "max [us]", "ticks"]
    clock = _about(rec, "clock")
    note = [("p", "On the simulated clock no tick waits: wake_us is 0.")] if clock == "simulated" else []
    return [("h2", "Timing"), ("p", source), ("table", header, rows), *note]


def _us(value) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.1f}"


# ---------------------------------------------------------------------------------------------- renderers
def to_markdown(blocks: list[tuple]) -> str:
    out = []
    for block in blocks:
        kind = block[0]
        if kind == "h1":
            out.append(f"# {block[1]}")
        elif kind == "h2":
            out.append(f"## {block[1]}")
        elif kind == "p":
            out.append(block[1])
        elif kind == "list":
            out.append("\n".join(f"- {item}" for item in block[1]))
        elif kind == "table":
            header, rows = block[1], block[2]
            lines = [_md_row(header), "|" + "|".join("---" for _ in header) + "|"]
            out.append("\n".join(lines + [_md_row(r) for r in rows]))
        elif kind == "image":
            out.append(f"![{block[1]}]({block[2]})")
    return "\n\n".join(out) + "\n"


def _md_row(cells: list[str]) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


_STYLE = ("body{font-family:sans-serif;max-width:70em;margin:2em auto;padding:0 1em;color:#222}"
          "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:.25em .6em;text-align:right}"
          "th{background:#eee}td:first-child,th:first-child{text-align:left}img{max-width:100%;display:block;"
          "margin:1em 0}figcaption{color:#555}")


def to_html(blocks: list[tuple], title: str) -> str:
    e = html.escape
    out = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{e(title)}</title>"
           f"<style>{_STYLE}</style></head><body>"]
    for block in blocks:
        kind = block[0]
        if kind in ("h1", "h2", "p"):
            out.append(f"<{kind}>{e(block[1])}</{kind}>")
        elif kind == "list":
            out.append("<ul>" + "".join(f"<li>{e(item)}</li>" for item in block[1]) + "</ul>")
        elif kind == "table":
            head = "".join(f"<th>{e(h)}</th>" for h in block[1])
            body = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in block[2])
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "image":
            out.append(f"<figure><img src=\"{e(block[2])}\" alt=\"{e(block[1])}\">"
                       f"<figcaption>{e(block[1])}</figcaption></figure>")
    out.append("</body></html>\n")
    return "\n".join(out)
