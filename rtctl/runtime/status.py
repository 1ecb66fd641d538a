"""``rtctl status``: the running daemon's live state over a Unix socket.

The daemon's supervisor thread owns a listening ``AF_UNIX`` stream socket
(mode 0600: only the daemon's user may connect) and answers every connection
with one JSON snapshot, then closes it; the control loop is never involved,
it only has its counters read.  ``rtctl status --socket PATH`` prints it.
"""
from __future__ import annotations

import json
import os
import socket

from rtctl.model.errors import RtctlError
from rtctl.runtime.jsonfile import json_safe
from rtctl.runtime.loop import STATE_NAMES


def snapshot(loop, started_at: float, now: float) -> dict:
    """What the loop looks like now, read without stopping it (values may be a tick apart)."""
    meas, ref, tau = loop.meas, loop.ref, loop.driver.applied
    fault = loop.fault.as_dict() if loop.fault else None
    return {
        "state": STATE_NAMES[loop.state],
        "ticks": loop.ticks,
        "uptime_s": now - started_at,
        "fault": fault,
        "overruns": loop.watchdogs.overruns,
        "timing": loop.timing.summary(),
        "joints": [{"q_ref": float(ref[i, 0]), "q": float(meas.q[i]), "error": float(ref[i, 0] - meas.q[i]),
                    "tau": float(tau[i])} for i in range(meas.q.shape[0])],
    }


class StatusServer:
    """A non-blocking listening socket; :meth:`serve` answers whoever is waiting."""

    def __init__(self, path: str):
        self.path = path
        if os.path.exists(path):
            os.unlink(path)          # a stale socket of an earlier run
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)        # created 0600: the daemon's user only
        try:
            self.sock.bind(path)
        except OSError as exc:
            raise RtctlError(f"{path}: cannot create the status socket: {exc.strerror}") from None
        finally:
            os.umask(old)
        self.sock.listen(4)
        self.sock.setblocking(False)

    def serve(self, make_snapshot) -> int:
        """Answer every pending connection with one snapshot; return how many."""
        served = 0
        while True:
            try:
                conn, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return served
            with conn:
                conn.settimeout(0.5)
                try:
                    conn.sendall(json.dumps(json_safe(make_snapshot())).encode() + b"\n")
                except OSError:
                    pass
            served += 1

    def close(self) -> None:
        self.sock.close()
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass


def query(path: str, timeout: float = 2.0) -> dict:
    """Connect to a daemon's status socket and return its snapshot."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout)
        try:
            sock.connect(path)
            data = b""
            while chunk := sock.recv(65536):
                data += chunk
        except FileNotFoundError:
            raise RtctlError(f"{path}: no status socket (is the daemon running with status.socket set?)") from None
        except (ConnectionRefusedError, socket.timeout, PermissionError) as exc:
            raise RtctlError(f"{path}: cannot read the daemon's status: {exc}") from None
    return json.loads(data)


def format_status(s: dict) -> str:
    lines = [f"state {s['state']}, tick {s['ticks']}, up {s['uptime_s']:.1f} s, overruns {s['overruns']}"]
    if s["fault"]:
        f = s["fault"]
        lines.append(f"FAULT {f['reason']} at tick {f['tick']}: {f['detail']}")
    for name, t in s["timing"].items():
        if t["n"]:
            lines.append(f"{name:<11} p50 {t['p50']:9.1f}  p99 {t['p99']:9.1f}  p99.9 {t['p99.9']:9.1f}  "
                         f"max {t['max']:9.1f} us")
    for i, j in enumerate(s["joints"]):
        lines.append(f"joint {i + 1}: q {j['q']:+.6f} rad, error {j['error']:+.3e} rad, tau {j['tau']:+8.3f} Nm")
    return "\n".join(lines)
