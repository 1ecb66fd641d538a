"""What recording costs the control loop: ``python benchmarks/recording_cost.py``.

Two figures, both of the machine it runs on:

1. **Interpreter-lock time per second of run**, per format (MCAP, CSV).  The
   writer thread shares the GIL with the control loop; the time it holds the
   lock is time the loop can be kept waiting.  The writer's encoder writes a
   real run's rows, block by block, to a real file, in this thread alone (so
   its wall time is its CPU time); the calls that release the lock (MCAP:
   the kernel that fills the messages, zstd, the CRC; both: the file's
   write) are timed apart, and the rest is the time the lock is held.  Per
   second of run at 400 Hz.  The thread's hand-off of a block (a queue get)
   is left out: the same for both formats, a few microseconds.

2. **The loop's wake-up latency with recording off and on**, side by side:
   ``rtctl run --realtime`` of the paper's experiment, alternately without
   telemetry, with an MCAP recording and with a CSV, ``--repeat`` times each, so
   that all see the same machine; p50/p99/max of the wake-up latency and the overruns
   of each run, from its ``--summary-json``.

    python benchmarks/recording_cost.py [--blocks N] [--duration S] [--repeat R] [--json PATH]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from rtctl.runtime import mcapfile
from rtctl.runtime.mcapfile import McapEncoder, topics_for
from rtctl.runtime.recording import open_recording
from rtctl.runtime.telemetry import CsvEncoder

RTCTL = str(Path(sys.executable).with_name("rtctl"))
RATE_HZ = 400.0
LENIENT = ("watchdogs.max_consecutive_overruns=1000000", "watchdogs.overrun_threshold=1000000")


class _Timed:
    """``fn`` with the seconds spent in it added up: the parts of the writer that release the lock."""

    def __init__(self, fn):
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0


def sample_run(seconds: float):
    """A real run's recording (the paper's experiment, simulated, MCAP): its rows and channels."""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "sample.mcap"
        subprocess.run([RTCTL, "run", "--duration", str(seconds), "--telemetry", str(path)],
                       check=True, capture_output=True)
        return open_recording(path)


def encoder_for(fmt: str, rec, chunk_rows: int):
    """The encoder a run would use for ``rec``'s columns: its MCAP channels, or the CSV."""
    if fmt == "csv":
        return CsvEncoder(rec.columns)
    groups = [(topic, "rtctl/msg/T", fields[1:], {}) for topic, fields in rec.topics.items()]
    return McapEncoder(rec.columns, topics_for(rec.columns, groups), run={}, chunk_rows=chunk_rows)


def lock_time(fmt: str, rec, blocks: int, chunk_rows: int) -> dict:
    """The writer thread's work for ``blocks`` blocks of ``chunk_rows`` rows, split into the time it
    holds the lock and the time in calls that release it (MCAP: the kernel, zstd, the CRC; both:
    the file's write), run in this thread alone so that time is its CPU time, per second of run."""
    encoder = encoder_for(fmt, rec, chunk_rows)
    released = []
    if fmt == "mcap":
        released = [_Timed(mcapfile.fill_messages), _Timed(encoder._zstd.compress), _Timed(zlib.crc32)]
        mcapfile.fill_messages, encoder._zstd = released[0], SimpleNamespace(compress=released[1])
        mcapfile.zlib = SimpleNamespace(crc32=released[2])
    reps = int(np.ceil(chunk_rows * blocks / rec.rows.shape[0]))
    data = np.tile(rec.rows, (reps, 1))[:chunk_rows * blocks]
    write = _Timed(os.write)
    total = 0.0
    with tempfile.TemporaryFile() as f:
        write(f.fileno(), encoder.begin())
        for k in range(blocks):
            block = data[k * chunk_rows:(k + 1) * chunk_rows]
            t0 = time.perf_counter()
            write(f.fileno(), encoder.rows(block))
            total += time.perf_counter() - t0
    if fmt == "mcap":
        mcapfile.fill_messages, mcapfile.zlib = released[0].fn, zlib
    free = sum(r.seconds for r in released) + write.seconds
    run_seconds = blocks * chunk_rows / RATE_HZ
    return {"format": fmt, "blocks": blocks, "chunk_rows": chunk_rows, "work_s": total,
            "gil_ms_per_run_s": (total - free) / run_seconds * 1e3,
            "released_ms_per_run_s": free / run_seconds * 1e3}


def wake_latency(duration: float, repeat: int) -> dict:
    """p50/p99/max wake-up latency of realtime runs without a recording, with MCAP, with CSV, in turn."""
    runs = {"off": [], "mcap": [], "csv": []}
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeat):
            for mode in runs:
                summary = Path(d) / f"{mode}{r}.json"
                cmd = [RTCTL, "run", "--realtime", "--duration", str(duration), "--summary-json", str(summary)]
                for o in LENIENT:
                    cmd += ["--set", o]
                if mode != "off":
                    cmd += ["--telemetry", str(Path(d) / f"run{r}.{mode}")]
                subprocess.run(cmd, check=True, capture_output=True)
                s = json.loads(summary.read_text())
                wake = s["timing"]["wake_us"]
                runs[mode].append({"p50": wake["p50"], "p99": wake["p99"], "max": wake["max"],
                                   "overruns": s["overruns"]})
    return runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", type=int, default=60, help="blocks of 400 rows per format (60: a minute of run)")
    ap.add_argument("--duration", type=float, default=20.0, help="each realtime run, s")
    ap.add_argument("--repeat", type=int, default=2, help="realtime runs of each kind")
    ap.add_argument("--json", help="write the figures here too")
    args = ap.parse_args()
    rec = sample_run(5.0)
    print(f"interpreter-lock time of the telemetry writer ({len(rec.columns)} columns, a run's rows):")
    gil = []
    for fmt in ("mcap", "csv"):
        g = lock_time(fmt, rec, args.blocks, 400)
        gil.append(g)
        print(f"  {fmt:>4}: {g['gil_ms_per_run_s']:7.3f} ms per second of run holding the lock, "
              f"{g['released_ms_per_run_s']:.3f} ms in calls that release it ({g['blocks']} blocks of 400 rows)")
    print(f"wake-up latency of rtctl run --realtime --duration {args.duration:g}, recording off and on (us):")
    runs = wake_latency(args.duration, args.repeat)
    for mode, rs in runs.items():
        for r in rs:
            print(f"  {mode:>4}: p50 {r['p50']:7.1f}  p99 {r['p99']:7.1f}  max {r['max']:8.1f}  "
                  f"overruns {r['overruns']}")
        if rs:
            print(f"  {mode:>4}: median p99 {statistics.median(r['p99'] for r in rs):.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"gil": gil, "wake": runs}, indent=1))


if __name__ == "__main__":
    main()
