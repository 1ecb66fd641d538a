"""``rtctl status``: the running daemon's live state over a Unix socket.

The daemon's supervisor thread owns a listening ``AF_UNIX`` stream socket
and answers each connection with one JSON snapshot on one line, then closes
it; the control loop is never involved, it only has its counters read.
``rtctl status --socket PATH`` prints it.

Who may connect.  The socket is mode 0660: the daemon's user and group (the
process's group, or the folder's if the folder is set-group-ID) may connect,
nobody else.  Under the unit (``User=rtctl``, ``Group=rtctl``,
``RuntimeDirectoryMode=0750``) that is the rtctl user and the operators in
the rtctl group (docs/install.md); others cannot even enter the folder.

Creating it (:class:`StatusServer`).  ``status.socket`` must be a path:
an abstract name (a leading NUL or ``@``) is refused, since every local user
may connect to one.  What the path holds already decides:

- nothing: the socket is made;
- a stale socket (connecting to it is refused, ECONNREFUSED: its daemon is
  gone): replaced;
- anything else is refused with a :class:`ConfigError` naming the path and
  what is there: a live socket (another daemon, which would become
  unreachable), a socket this user may not connect to, a regular file, a
  directory, a symbolic link, a FIFO or device.  The supervisor makes the
  server before any drive is enabled.

The socket is bound under a temporary name in the same folder, set to 0660,
set listening, and only then hard-linked to the path (``link(2)`` never
replaces what is there: a file that appears meanwhile is refused, not
overwritten) and the temporary name removed; so it is answering the moment
it appears, and two daemons starting together on one path cannot both win.
Daemons take turns at this (an exclusive ``flock`` on the folder).  A stale
socket is first renamed aside and checked to be the very socket that refused
the connection (device, inode, mtime); anything else found there is put back
and the path looked at again.  What remains is a window of microseconds in
which something another program puts at the path is moved aside and back:
only someone allowed to write the folder can do that, who could as well
remove it.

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

import errno
import fcntl
import json
import math
import os
import secrets
import socket
import stat
import time
from contextlib import contextmanager
from typing import Self

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime.jsonfile import json_safe
from rtctl.runtime.states import STATE_NAMES

MODE = 0o660              # the daemon's user and group
PER_POLL = 4              # connections answered per serve() call
BACKLOG = 16              # connections the kernel queues meanwhile
MAX_REPLY = 1 << 20       # bytes: a snapshot is a few kB; more is not a status reply
SUN_PATH_MAX = 108        # bytes in sockaddr_un.sun_path (Linux)
_TMP_PREFIX = ".rtctl-"   # temporary names: .rtctl-<8 hex digits> in the socket's folder
_TMP_LEN = len(_TMP_PREFIX) + 8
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
        "overruns": loop.watchdogs.overruns,
        "timing": loop.timing.summary(),
        "joints": [{"q_ref": float(ref[i, 0]), "q": float(meas.q[i]), "error": float(ref[i, 0] - meas.q[i]),
                    "tau": float(tau[i])} for i in range(meas.q.shape[0])],
    }


def encode(snap: dict) -> bytes:
    """A snapshot as the bytes sent: strict JSON (NaN as null) on one line."""
    return json.dumps(json_safe(snap)).encode() + b"\n"


# ====================================================================== the daemon's side
def _refuse(path: str, what: str) -> ConfigError:
    return ConfigError(f"status.socket {path}: {what}")


def _identity(st: os.stat_result) -> tuple:
    """What tells one file from another that took its place (an inode number may be reused)."""
    return st.st_dev, st.st_ino, st.st_mtime_ns


def _describe(path: str, st: os.stat_result) -> str:
    """What a file that is not a socket is, for the refusal."""
    if stat.S_ISLNK(st.st_mode):
        try:
            return f"a symbolic link (to {os.readlink(path)}) is there"
        except OSError:
            return "a symbolic link is there"
    if stat.S_ISDIR(st.st_mode):
        return "a directory is there"
    if stat.S_ISREG(st.st_mode):
        return "a regular file is there"
    return "a FIFO or device file is there"


def check_path(path: str) -> None:
    """Refuse what cannot be a status socket's path.

    Raises ConfigError for an abstract name (a leading NUL or ``@``: any local
    user could connect) and for a path too long for ``sockaddr_un`` with room
    for the temporary name made beside it.
    """
    if path.startswith(("\0", "@")):
        raise _refuse(repr(path), "an abstract socket name (leading NUL or @), which any local user may "
                                  "connect to; give a file-system path")
    if "\0" in path:
        raise _refuse(repr(path), "a NUL byte in the path")
    size, folder = len(os.fsencode(path)), os.fsencode(os.path.dirname(path) or ".")
    if size > SUN_PATH_MAX:
        raise _refuse(path, f"too long for a Unix socket ({size} bytes, at most {SUN_PATH_MAX})")
    if len(folder) + 1 + _TMP_LEN > SUN_PATH_MAX:
        raise _refuse(path, f"its folder's path is too long ({len(folder)} bytes, at most "
                            f"{SUN_PATH_MAX - 1 - _TMP_LEN}) for the temporary socket made beside it")


def _probe(path: str) -> OSError | None:
    """Connect to the socket at ``path``; None if something answers, else why not."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        probe.settimeout(1.0)
        try:
            probe.connect(path)
        except (BlockingIOError, TimeoutError):
            return None                  # listening, its backlog full: live and busy
        except OSError as exc:
            return exc
    return None


def _clear(path: str) -> bool:
    """Make ``path`` free for a new socket: True if it is (nothing there, or a stale socket
    removed), False if what was there changed meanwhile (look again).  Raises ConfigError
    for anything that must not be replaced."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return True
    if not stat.S_ISSOCK(st.st_mode):
        raise _refuse(path, f"{_describe(path, st)}, not a stale socket; refusing to replace it "
                            "(remove it, or set another status.socket)")
    why = _probe(path)
    if why is None:
        raise _refuse(path, "another program (a running rtctl?) answers on this socket; refusing to take it "
                            "over (stop it, or set another status.socket)")
    if isinstance(why, FileNotFoundError):
        return False
    if not isinstance(why, ConnectionRefusedError):
        raise _refuse(path, f"a socket that cannot be probed is there ({why.strerror}); refusing to replace it")
    return _remove_stale(path, st)


def _remove_stale(path: str, st: os.stat_result) -> bool:
    """Rename the stale socket aside, remove it if it is still the one probed, else put back what came."""
    aside = _temporary_name(path)
    try:
        os.rename(path, aside)
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise _refuse(path, f"cannot replace the stale socket there: {exc.strerror}") from None
    if _identity(os.lstat(aside)) == _identity(st):
        os.unlink(aside)
        return True
    try:                                 # not ours to remove: back where it was
        os.link(aside, path, follow_symlinks=False)
    except OSError:
        os.rename(aside, path)           # a directory cannot be hard-linked
    else:
        os.unlink(aside)
    return False


@contextmanager
def _folder_lock(path: str, wait: float = 5.0):
    """An exclusive flock on the socket's folder while a daemon clears and links the path: two
    daemons starting together take turns, so neither moves the other's new socket aside.
    Raises ConfigError if another process holds it for ``wait`` seconds."""
    try:
        fd = os.open(os.path.dirname(path) or ".", os.O_RDONLY | os.O_DIRECTORY)
    except OSError:                      # a folder this user may write but not read: no turns taken
        yield
        return
    try:
        deadline = time.monotonic() + wait
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise _refuse(path, f"another process has held a lock on its folder for {wait:g} s") from None
                time.sleep(0.01)
            except OSError:
                break                    # a file system without flock: no turns taken, the checks still hold
        yield
    finally:
        os.close(fd)                     # releases the lock


def _temporary_name(path: str) -> str:
    return os.path.join(os.path.dirname(path) or ".", _TMP_PREFIX + secrets.token_hex(4))


def _bind_temporary(sock: socket.socket, path: str) -> str:
    """Bind ``sock`` under a fresh temporary name beside ``path``; return the name."""
    for _ in range(8):
        tmp = _temporary_name(path)
        try:
            sock.bind(tmp)
            return tmp
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise
    raise OSError(errno.EADDRINUSE, os.strerror(errno.EADDRINUSE))


class StatusServer:
    """The listening socket at ``path`` (see the module docstring for what is refused and why).

    Raises ConfigError if ``path`` is an abstract name, too long, or holds
    anything but a stale socket, or if the socket cannot be made there.
    """

    def __init__(self, path: str, per_poll: int = PER_POLL):
        check_path(path)
        self.path, self.per_poll = path, per_poll
        self.answered = self.dropped = 0          # connections, over the server's life
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        tmp = None
        try:
            tmp = _bind_temporary(self.sock, path)
            os.chmod(tmp, MODE)                    # before listen(): nobody could connect until now
            self.sock.listen(BACKLOG)
            self.sock.setblocking(False)
            self._identity = _identity(os.lstat(tmp))
            self._publish(tmp)
        except OSError as exc:
            self._abandon(tmp)
            hint = " (an unset $VARIABLE in status.socket?)" if "$" in path and exc.errno == errno.ENOENT else ""
            raise _refuse(path, f"cannot create the status socket: {exc.strerror}{hint}") from None
        except BaseException:
            self._abandon(tmp)
            raise
        os.unlink(tmp)

    def _publish(self, tmp: str) -> None:
        """Link the listening socket to the path, clearing a stale one first; refuse anything else."""
        with _folder_lock(self.path):
            for _ in range(3):
                if _clear(self.path):
                    try:
                        os.link(tmp, self.path, follow_symlinks=False)
                        return
                    except FileExistsError:
                        pass                       # something came meanwhile: look at it
        raise _refuse(self.path, "what is at this path keeps changing; refusing to replace it")

    def _abandon(self, tmp: str | None) -> None:
        self.sock.close()
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass

    def serve(self, make_snapshot) -> int:
        """Answer at most ``per_poll`` waiting connections, never waiting for one; return how
        many got the whole reply.  ``make_snapshot()`` is called once, and only if a
        connection is waiting; its bytes go to every client of this call."""
        reply = None
        answered = 0
        for _ in range(self.per_poll):
            try:
                conn, _ = self.sock.accept()
            except OSError:                        # none waiting (EAGAIN), or no descriptor left: next poll
                break
            with conn:
                if reply is None:
                    reply = encode(make_snapshot())
                if _send_now(conn, reply):
                    answered += 1
                else:
                    self.dropped += 1
        self.answered += answered
        return answered

    def close(self) -> None:
        """Stop listening and remove the path, if it is still this server's socket."""
        self.sock.close()
        try:
            if _identity(os.lstat(self.path)) == self._identity:
                os.unlink(self.path)
        except OSError:
            pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _send_now(conn: socket.socket, reply: bytes) -> bool:
    """One non-blocking send of the whole reply; False if the client cannot take it at once
    (gone, or its buffer full), and it is dropped."""
    conn.setblocking(False)
    try:
        return conn.send(reply, socket.MSG_NOSIGNAL) == len(reply)
    except OSError:
        return False


# ====================================================================== the client's side
def query(path: str, timeout: float = 2.0) -> dict:
    """Connect to a daemon's status socket and return its snapshot.

    ``timeout`` (s, > 0) bounds the whole exchange, connect to last byte.
    Raises RtctlError (one line naming ``path``) if nothing answers, the reply
    is not complete in time, is empty, is over :data:`MAX_REPLY` bytes or is
    not a JSON status snapshot.
    """
    if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
        raise RtctlError(f"the status timeout must be a positive number of seconds, got {timeout!r}")
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        _connect(sock, path, deadline, timeout)
        data = _read_reply(sock, path, deadline, timeout)
    return _parse(path, data)


def _connect(sock: socket.socket, path: str, deadline: float, timeout: float) -> None:
    while True:
        sock.settimeout(max(deadline - time.monotonic(), 1e-3))
        try:
            sock.connect(path)
            return
        except BlockingIOError:            # the daemon's listen backlog is full: it is busy
            if time.monotonic() >= deadline:
                raise RtctlError(f"{path}: the daemon did not take the connection within {timeout:g} s "
                                 "(busy)") from None
            time.sleep(0.02)
        except FileNotFoundError:
            raise RtctlError(f"{path}: no status socket (is the daemon running with status.socket set?)") from None
        except ConnectionRefusedError:
            raise RtctlError(f"{path}: nothing answers on this socket (the daemon has stopped, or it is not "
                             "a socket)") from None
        except PermissionError:
            raise RtctlError(f"{path}: permission denied (operators join the daemon's group: "
                             "docs/install.md)") from None
        except TimeoutError:
            raise RtctlError(f"{path}: the daemon did not take the connection within {timeout:g} s") from None
        except OSError as exc:
            raise RtctlError(f"{path}: cannot connect to the status socket: {exc.strerror or exc}") from None


def _read_reply(sock: socket.socket, path: str, deadline: float, timeout: float) -> bytes:
    """Read up to the reply's newline or the end, all within the deadline."""
    chunks, size = [], 0
    while True:
        left = deadline - time.monotonic()
        try:
            if left <= 0:
                raise TimeoutError
            sock.settimeout(left)
            chunk = sock.recv(65536)
        except TimeoutError:
            raise RtctlError(f"{path}: no complete status reply within {timeout:g} s "
                             f"({size} bytes received)") from None
        except OSError as exc:
            raise RtctlError(f"{path}: the status connection failed: {exc.strerror or exc}") from None
        if not chunk:
            break
        size += len(chunk)
        if size > MAX_REPLY:
            raise RtctlError(f"{path}: the reply is over {MAX_REPLY} bytes: not a status reply")
        chunks.append(chunk)
        if b"\n" in chunk:
            break
    if not size:
        raise RtctlError(f"{path}: the daemon closed the connection without a reply")
    return b"".join(chunks)


def _parse(path: str, data: bytes) -> dict:
    try:
        value = json.loads(data)
    except (ValueError, RecursionError):   # not JSON, not UTF-8, or nested too deep
        raise RtctlError(f"{path}: not a status reply (not JSON)") from None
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
    for name, t in s["timing"].items():
        if t["n"]:
            yield (f"{name:<11} p50 {_f(t['p50'], '9.1f')}  p99 {_f(t['p99'], '9.1f')}  "
                   f"p99.9 {_f(t['p99.9'], '9.1f')}  max {_f(t['max'], '9.1f')} us")
    for i, j in enumerate(s["joints"]):
        yield (f"joint {i + 1}: q {_f(j['q'], '+.6f')} rad, error {_f(j['error'], '+.3e')} rad, "
               f"tau {_f(j['tau'], '+8.3f')} Nm")
