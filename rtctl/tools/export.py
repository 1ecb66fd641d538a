"""A recording as a table (``rtctl export``) and in a few lines (``rtctl record-info``).

Export to CSV writes the bytes the CSV writer would have written for the same
rows (the same encoder: rtctl.runtime.telemetry.CsvEncoder), so a spreadsheet
or a script made for today's CSV reads an MCAP recording's export unchanged.
Parquet needs pyarrow (``pip install 'rtctl[parquet]'``); its columns are the
same, float64, with the run's metadata in the file's key-value metadata.
An export never overwrites a file: it is created, like a recording.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime.recording import Recording
from rtctl.runtime.states import STATE_NAMES
from rtctl.runtime.telemetry import CsvEncoder
from rtctl.runtime.watchdogs import REASONS

FORMATS = ("csv", "parquet")
MISSING_PYARROW = "rtctl export --parquet needs pyarrow: pip install 'rtctl[parquet]'"


def export(rec: Recording, out: str, fmt: str) -> str:
    """Write ``rec`` to the new file ``out`` as ``fmt`` (csv or parquet); returns ``out``."""
    if fmt == "parquet":
        try:
            import pyarrow
            import pyarrow.parquet
        except ImportError:
            raise ConfigError(MISSING_PYARROW) from None
    with _create(out) as f:
        if fmt == "csv":
            encoder = CsvEncoder(rec.columns)
            f.write(encoder.begin())
            for start in range(0, rec.rows.shape[0], 10_000):
                f.write(encoder.rows(rec.rows[start:start + 10_000]))
        else:
            table = pyarrow.table({name: rec.rows[:, i] for i, name in enumerate(rec.columns)})
            meta = {"rtctl.run": json.dumps(rec.run), "rtctl.summary": json.dumps(rec.summary)}
            pyarrow.parquet.write_table(table.replace_schema_metadata(meta), f)
    return out


def _create(path: str):
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o640)
    except FileExistsError:
        raise ConfigError(f"cannot write {path}: something is already there, and export never overwrites") from None
    except OSError as e:
        raise RtctlError(f"cannot write {path}: {e.strerror or e}") from None
    return open(fd, "wb")


def info(rec: Recording) -> dict:
    """What ``rtctl record-info`` prints: the files, the run, the channels, the rows, time and faults."""
    t = rec.column("t") if rec.rows.size else np.zeros(0)
    period = rec.run.get("period_s") or (float(np.median(np.diff(t))) if t.size > 1 else math.nan)
    duration = float(t[-1] - t[0] + period) if t.size else 0.0     # the time the rows cover, the last tick's too
    gaps = int(np.count_nonzero(np.diff(t) > 1.5 * period)) if t.size > 1 and period == period else 0
    return {
        "files": rec.paths,
        "complete": rec.complete,
        "run": {k: rec.run[k] for k in ("name", "robot", "controller", "driver", "trajectory", "clock",
                                        "started_utc", "rtctl_version") if rec.run.get(k)},
        "period_s": period,
        "rows": int(rec.rows.shape[0]),
        "duration_s": duration,
        "gaps": gaps,
        "channels": {topic: len(fields) - 1 for topic, fields in rec.topics.items()},
        "columns": len(rec.columns),
        "states": _states(rec),
        "faults": rec.faults or _faults_from_rows(rec),
        "attachments": sorted(rec.attachments),
    }


def _states(rec: Recording) -> dict[str, int]:
    """Rows per lifecycle state."""
    if "state" not in rec.columns or not rec.rows.size:
        return {}
    codes, counts = np.unique(rec.column("state"), return_counts=True)
    return {(STATE_NAMES[int(c)] if 0 <= c < len(STATE_NAMES) else str(c)): int(n) for c, n in zip(codes, counts)}


def _faults_from_rows(rec: Recording) -> list[dict]:
    """Where the summary is missing (a file cut short): each fault latched, from the fault column."""
    if "fault" not in rec.columns or not rec.rows.size:
        return []
    fault, t = rec.column("fault"), rec.column("t")
    starts = np.flatnonzero((fault != 0) & (np.r_[0.0, fault[:-1]] != fault))
    return [{"reason": REASONS[int(fault[k]) - 1] if 0 < fault[k] <= len(REASONS) else str(fault[k]),
             "t": float(t[k]), "detail": "from the fault column (no summary in the file)"} for k in starts]


def format_info(d: dict) -> str:
    lines = [f"files: {', '.join(d['files'])}" + ("" if d["complete"] else "  (cut short: no summary; read up "
                                                                            "to its last whole chunk)")]
    if d["run"]:
        lines.append("run: " + ", ".join(f"{k} {v}" for k, v in d["run"].items()))
    lines.append(f"rows: {d['rows']} ticks of {d['period_s'] * 1e3:g} ms, {d['duration_s']:.3f} s"
                 + (f", {d['gaps']} gaps (skipped ticks)" if d["gaps"] else ""))
    if d["channels"]:
        lines.append("channels: " + ", ".join(f"{topic} ({n} fields)" for topic, n in d["channels"].items()))
    lines.append(f"columns: {d['columns']}")
    if d["states"]:
        lines.append("states: " + ", ".join(f"{name} {n} rows" for name, n in d["states"].items()))
    lines.append("faults: " + ("none" if not d["faults"] else "; ".join(
        f"{f['reason']} at t={f['t']:.4f} s" + (f" (tick {f['tick']})" if "tick" in f else "")
        for f in d["faults"])))
    if d["attachments"]:
        lines.append("attachments: " + ", ".join(d["attachments"]))
    return "\n".join(lines)
