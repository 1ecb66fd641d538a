"""``rtctl status``: the running daemon's live state over a Unix socket.

The daemon's supervisor thread owns a listening ``AF_UNIX`` stream socket
and answers each connection with one JSON snapshot on one line, then closes
it; the control loop is never involved, it only has its counters read.
``rtctl status --socket PATH`` prints it.

Who may connect, and how the socket is made (:class:`StatusServer`): by the
rules of rtctl.runtime.unixsocket, which the command socket follows too: mode
0660 for the daemon's user and group; ``status.socket`` must be a file-system
path, which may hold nothing or a stale socket (replaced); anything else
there (a live socket, a file, a directory, a symbolic link) is a
:class:`ConfigError` naming the path and what is there; the socket is
published by a hard link once it is listening.  The supervisor makes the
server before any drive is enabled.

Serving (:meth:`StatusServer.serve`, one call per supervisor poll).  The
supervisor shares the interpreter's lock with the loop, so no client may
cost the loop time: a call answers at most ``per_poll`` connections (4), the
rest wait in the listen backlog (16; a client finding it full retries until
its timeout); the snapshot is built once per call and its bytes sent to each
client of that call; every send is one non-blocking ``send`` of a reply far
smaller than the socket's buffer, and a client it cannot take at once is
dropped (counted), never waited for.

Querying (:func:`query`).  One deadline, ``timeout`` seconds, covers the
whole exchange (connect, wait, read); a reply that is late, empty, larger
than :data:`MAX_REPLY` or not a status snapshot is an :class:`RtctlError`
(exit 2, one line).  Neither the query nor :func:`format_status` imports the
loop or calls a Numba kernel.
"""
from __future__ import annotations

import json
import socket
import time
from typing import Self

from rtctl.model.errors import RtctlError
from rtctl.runtime.jsonfile import json_safe
from rtctl.runtime.states import STATE_NAMES
from rtctl.runtime.unixsocket import ListeningSocket, check_timeout, connect, read_line, send_now

PER_POLL = 4              # connections answered per serve() call
MAX_REPLY = 1 << 20       # bytes: a snapshot is a few kB; more is not a status reply
KEY, NOUN = "status.socket", "status socket"
KEYS = ("state", "ticks", "uptime_s", "fault", "overruns", "timing", "joints")


def snapshot(loop, started_at: float, now: float) -> dict:
    """What the loop looks like now, read without stopping it (values may be a tick apart)."""
    meas, ref, tau = loop.meas, loop.ref, loop.driver.applied
    fault = loop.fault.as_dict() if loop.fault else None
    return {
        "state": STATE_NAMES[loop.state],
        "ticks": loop.ticks,
        "uptime_s": now - started_at,
        "fault": fault,
        "last_stop": loop.action,                 # how the torque last came off (loop.ACTIONS), or None
        "faults_latched": len(loop.faults),       # reset ones included
        "overruns": loop.watchdogs.overruns,
        "timing": loop.timing.summary(),
        "joints": [{"q_ref": float(ref[i, 0]), "q": float(meas.q[i]), "error": float(ref[i, 0] - meas.q[i]),
                    "tau": float(tau[i])} for i in range(meas.q.shape[0])],
    }


def encode(snap: dict) -> bytes:
    """A snapshot as the bytes sent: strict JSON (NaN as null) on one line."""
    return json.dumps(json_safe(snap)).encode() + b"\n"


# ====================================================================== the daemon's side
class StatusServer:
    """The listening socket at ``path`` (rtctl.runtime.unixsocket says what is refused and why).

    Raises ConfigError if ``path`` is an abstract name, too long, or holds
    anything but a stale socket, or if the socket cannot be made there.
    """

    def __init__(self, path: str, per_poll: int = PER_POLL):
        self.listener = ListeningSocket(path, KEY, NOUN)
        self.path, self.per_poll = path, per_poll
        self.answered = self.dropped = 0          # connections, over the server's life

    def serve(self, make_snapshot) -> int:
        """Answer at most ``per_poll`` waiting connections, never waiting for one; return how
        many got the whole reply.  ``make_snapshot()`` is called once, and only if a
        connection is waiting; its bytes go to every client of this call."""
        reply = None
        answered = 0
        for _ in range(self.per_poll):
            conn = self.listener.accept()
            if conn is None:                       # none waiting, or no descriptor left: next poll
                break
            with conn:
                if reply is None:
                    reply = encode(make_snapshot())
                if send_now(conn, reply):
                    answered += 1
                else:
                    self.dropped += 1
        self.answered += answered
        return answered

    def close(self) -> None:
        """Stop listening and remove the path, if it is still this server's socket."""
        self.listener.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ====================================================================== the client's side
def query(path: str, timeout: float = 2.0) -> dict:
    """Connect to a daemon's status socket and return its snapshot.

    ``timeout`` (s, > 0) bounds the whole exchange, connect to last byte.
    Raises RtctlError (one line naming ``path``) if nothing answers, the reply
    is not complete in time, is empty, is over :data:`MAX_REPLY` bytes or is
    not a JSON status snapshot.
    """
    check_timeout(timeout, "status")
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        connect(sock, path, deadline, timeout, KEY, NOUN)
        data = read_line(sock, path, deadline, timeout, MAX_REPLY, "status")
    return _parse(path, data)


def _parse(path: str, data: bytes) -> dict:
    try:
        value = json.loads(data)
    except (ValueError, RecursionError):   # not JSON, not UTF-8, or nested too deep
        raise RtctlError(f"{path}: not a status reply (not JSON)") from None
    return check_snapshot(path, value)


def check_snapshot(path: str, value) -> dict:
    """``value`` (decoded JSON from ``path``) if it is a status snapshot; else RtctlError, one line."""
    if not isinstance(value, dict):
        raise RtctlError(f"{path}: not a status reply (JSON, but not an object)")
    missing = [k for k in KEYS if k not in value]
    if missing:
        raise RtctlError(f"{path}: not a status reply (no {', '.join(missing)})")
    return value


# ====================================================================== printing
def _f(value, spec: str) -> str:
    """A number by ``spec``; a null (NaN or infinite in the daemon) as nan."""
    return format(float("nan") if value is None else value, spec)


def format_status(s: dict) -> str:
    """The snapshot as text.  Raises RtctlError for a snapshot whose parts are malformed."""
    try:
        return "\n".join(_status_lines(s))
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise RtctlError(f"not a status reply ({type(exc).__name__}: {exc})") from None


def _status_lines(s: dict):
    yield f"state {s['state']}, tick {s['ticks']}, up {_f(s['uptime_s'], '.1f')} s, overruns {s['overruns']}"
    if s["fault"]:
        f = s["fault"]
        yield f"FAULT {f['reason']} at tick {f['tick']}: {f['detail']}"
    if s.get("last_stop"):                    # a daemon older than the key has none
        yield f"last stop: {s['last_stop']}"
    for name, t in s["timing"].items():
        if t["n"]:
            yield (f"{name:<11} p50 {_f(t['p50'], '9.1f')}  p99 {_f(t['p99'], '9.1f')}  "
                   f"p99.9 {_f(t['p99.9'], '9.1f')}  max {_f(t['max'], '9.1f')} us")
    for i, j in enumerate(s["joints"]):
        yield (f"joint {i + 1}: q {_f(j['q'], '+.6f')} rad, error {_f(j['error'], '+.3e')} rad, "
               f"tau {_f(j['tau'], '+8.3f')} Nm")
