"""The CAN cycle at 400 Hz through udp_multicast: ``python benchmarks/can_cycle.py``.

Starts ``rtctl emulate config/can_udp.yaml`` (the installed copy) in a
process of its own (on a port of the bench's own; the group is interface-local,
ff01::, so no frame leaves the machine), runs the paper's experiment against it on the
real-time clock (``--realtime``: absolute deadlines, SCHED_FIFO where
granted), and reports per cycle:

- SYNC sent -> last TPDO received (4 TPDOs for two drives),
- SYNC sent -> last RPDO sent (so including the controller's step),
  both as p50, p99 and max;
- the bus load per cycle in bits (worst-case bit stuffing, interframe space
  included) and what it would be of a 1 Mbit/s bus.

udp_multicast is not CAN: its timings say how fast this Python master and
emulator turn a cycle round on this machine, not what a CAN controller would
show; the bits are what the same frames would take on a real bus.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np

from rtctl.drivers.can.frames import frame_bits
from rtctl.runtime import runner
from rtctl.runtime.config import load_run

CONFIG = Path(str(resources.files("rtctl.bundled_config") / "can_udp.yaml"))


def bits_per_cycle(n_drives: int, period: float, heartbeat_ms: int, master_heartbeat_ms: int) -> dict:
    """Bits on the wire per cycle: SYNC, TPDO1 and TPDO2 of each drive, RPDO1 of each,
    and the heartbeats' share (drives' and ours)."""
    cyclic = frame_bits(0) + n_drives * (frame_bits(6) + frame_bits(6) + frame_bits(4))
    heartbeats = frame_bits(1) * (n_drives * period / (heartbeat_ms / 1000.0) +
                                  period / (master_heartbeat_ms / 1000.0))
    total = cyclic + heartbeats
    return {"cyclic_bits": cyclic, "heartbeat_bits": round(heartbeats, 1), "total_bits": round(total, 1),
            "load_at_1Mbit_percent": round(100.0 * total / (period * 1e6), 2)}


def _percentiles(values_s: np.ndarray) -> dict:
    us = values_s * 1e6
    return {"p50_us": round(float(np.percentile(us, 50)), 1), "p99_us": round(float(np.percentile(us, 99)), 1),
            "max_us": round(float(us.max()), 1), "n": int(us.size)}


def _fifo(pid: int, priority: int) -> str:
    """The emulated drives stand for hardware: give their process SCHED_FIFO too, where allowed."""
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (OSError, AttributeError) as exc:
        return f"not granted: {exc}"


def run(seconds: float, port: int, realtime: bool = True, priority: int = 78) -> dict:
    # the installed rtctl, from a folder where no checkout can shadow it
    emulator = subprocess.Popen([sys.executable, "-m", "rtctl", "emulate", str(CONFIG), "--set",
                                 f"driver.bus.port={port}"], cwd=tempfile.gettempdir(), stderr=subprocess.PIPE,
                                text=True)
    try:
        line = emulator.stderr.readline()
        if "emulating" not in line:
            raise RuntimeError(f"the emulator did not start: {line}{emulator.stderr.read()}")
        drives_fifo = _fifo(emulator.pid, priority) if realtime else "not asked"
        # overruns are counted, not faults: the bench measures, it does not guard an arm
        overrides = [f"driver.bus.port={port}", "watchdogs.max_consecutive_overruns=1000000",
                     "watchdogs.overrun_threshold=1000000"]
        cfg = runner.with_overrides(load_run(CONFIG, overrides), seconds, realtime=realtime)
        parts = runner.build(cfg)
        driver = parts.driver
        samples = np.zeros((parts.n_ticks, 2))
        count = [0]
        write = driver.write

        def timed_write(tau):            # the loop's write, then the cycle's two times
            write(tau)
            if count[0] < samples.shape[0]:
                samples[count[0]] = driver.sync_to_last_tpdo, driver.sync_to_rpdo
                count[0] += 1
        driver.write = timed_write
        summary = runner.execute(parts, log=lambda message: None)
    finally:
        emulator.send_signal(signal.SIGTERM)
        emulator.communicate(timeout=20)
    got = samples[:count[0]]
    if got.shape[0] == 0:
        raise RuntimeError(f"no cycle measured: {summary['faults'] or summary['stop']}")
    opts = cfg.driver.params
    return {"rate_hz": 1.0 / cfg.loop.period, "seconds": seconds, "clock": cfg.loop.clock,
            "sync_to_last_tpdo": _percentiles(got[:, 0]), "sync_to_rpdo_sent": _percentiles(got[:, 1]),
            "bus": bits_per_cycle(len(opts.nodes), cfg.loop.period, opts.heartbeat_ms, opts.master_heartbeat_ms),
            "faults": summary["faults"], "overruns": summary["overruns"],
            "realtime": summary["realtime"], "emulator_scheduling": drives_fifo, "frames": dict(driver.counters),
            "rms_rad": [j["rms"] for j in summary["joints"]]}


def format_report(r: dict) -> str:
    lines = [f"CAN cycle at {r['rate_hz']:g} Hz through udp_multicast, {r['seconds']:g} s on the {r['clock']} clock",
             f"{'':26}{'p50':>10}{'p99':>10}{'max':>10}   [us]"]
    for key, label in (("sync_to_last_tpdo", "SYNC -> last TPDO in"), ("sync_to_rpdo_sent", "SYNC -> RPDOs sent")):
        p = r[key]
        lines.append(f"{label:26}{p['p50_us']:>10.1f}{p['p99_us']:>10.1f}{p['max_us']:>10.1f}")
    b = r["bus"]
    lines.append(f"bus load per cycle: {b['cyclic_bits']} bits cyclic + {b['heartbeat_bits']} bits heartbeats = "
                 f"{b['total_bits']} bits ({b['load_at_1Mbit_percent']}% of a 1 Mbit/s bus)")
    lines.append(f"overruns {r['overruns']}, faults {[f['detail'] for f in r['faults']] or 'none'}; "
                 f"emulator process: {r['emulator_scheduling']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/can_cycle.py", description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="how long (default 10 s)")
    p.add_argument("--port", type=int, default=43177, help="udp_multicast port of the bench's own")
    p.add_argument("--simulated", action="store_true", help="the simulated clock instead of real time")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    args = p.parse_args(argv)
    report = run(args.seconds, args.port, realtime=not args.simulated)
    print(format_report(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 1 if report["faults"] else 0


if __name__ == "__main__":
    sys.exit(main())
