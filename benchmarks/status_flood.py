"""What a flood of ``rtctl status`` requests costs the loop: ``python benchmarks/status_flood.py``.

Runs the daemon as systemd would, ``rtctl run --realtime --duration 10`` on
the analytic plant with a status socket, twice: once left alone, once while
other processes connect to its socket as fast as they can (each connects,
reads the reply, closes, again).  Prints the loop's compute time (p99 and
max, from the run's ``--summary-json`` timing) and its overruns for both,
with how many replies the flooders got and how many connections failed.
Works against an installed rtctl (from a checkout or not); the flooders are
processes of the same user, as a local client is.

    python benchmarks/status_flood.py [--duration S] [--clients N] [--repeat R] [--json PATH]

The figures are the machine's: on a shared or virtual machine run it a few
times (``--repeat``) and read the spread, not one number.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RTCTL = str(Path(sys.executable).with_name("rtctl"))
# A shared VM misses deadlines now and then: overruns are counted, not faults, so that both runs last.
LENIENT = ("watchdogs.max_consecutive_overruns=1000000", "watchdogs.overrun_threshold=1000000")


def flood(path: str, stop, replies, failures) -> None:
    """Connect, read the whole reply, close, as fast as possible until ``stop`` is set."""
    ok = bad = 0
    while not stop.is_set():
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.settimeout(2.0)
                s.connect(path)
                while s.recv(65536):
                    pass
            ok += 1
        except OSError:
            bad += 1
    with replies.get_lock():
        replies.value += ok
    with failures.get_lock():
        failures.value += bad


def wait_listening(path: str, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Until the daemon answers on ``path`` (after its warm-up), or fail if it exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the daemon exited ({proc.returncode}): {proc.stderr.read()}")
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.settimeout(2.0)
                s.connect(path)
                if s.recv(65536):
                    return
        except OSError:
            pass
        time.sleep(0.1)
    raise SystemExit(f"no status on {path} within {timeout} s")


def one_run(folder: Path, duration: float, clients: int) -> dict:
    """One daemon run of ``duration`` s, flooded by ``clients`` processes (0: none); its figures."""
    sock, summary = folder / "status.sock", folder / "summary.json"
    cmd = [RTCTL, "run", "--realtime", "--duration", str(duration), "--set", "driver.backend=analytic",
           "--set", f"status.socket={sock}", "--summary-json", str(summary)]
    for item in LENIENT:
        cmd += ["--set", item]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stop = multiprocessing.Event()
    replies, failures = multiprocessing.Value("q", 0), multiprocessing.Value("q", 0)
    workers = [multiprocessing.Process(target=flood, args=(str(sock), stop, replies, failures))
               for _ in range(clients)]
    try:
        wait_listening(str(sock), proc)
        for w in workers:
            w.start()
        _, err = proc.communicate(timeout=duration + 120)
    finally:
        stop.set()
        for w in workers:
            w.join(timeout=10)
        proc.kill()
    if proc.returncode != 0:
        raise SystemExit(f"the daemon failed ({proc.returncode}): {err.strip()}")
    data = json.loads(summary.read_text())
    compute = data["timing"]["compute_us"]
    return {"clients": clients, "ticks": data["ticks"], "overruns": data.get("overruns"),
            "compute_p99_us": compute["p99"], "compute_max_us": compute["max"],
            "replies": replies.value, "failed_connections": failures.value}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10.0, help="each run's length (default 10 s)")
    p.add_argument("--clients", type=int, default=2, help="flooding processes (default 2)")
    p.add_argument("--repeat", type=int, default=1, help="pairs of runs, alternated (default 1)")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="rtctl-flood-") as tmp:
        for _ in range(args.repeat):
            for clients in (0, args.clients):
                row = one_run(Path(tmp), args.duration, clients)
                rows.append(row)
                label = "alone" if clients == 0 else f"flooded by {clients}"
                print(f"{label:14s} compute p99 {row['compute_p99_us']:8.1f} us  max {row['compute_max_us']:8.1f} us  "
                      f"overruns {row['overruns']}  ticks {row['ticks']}  replies {row['replies']}  "
                      f"failed connections {row['failed_connections']}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
