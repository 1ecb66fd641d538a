"""``rtctl emulate --control PATH``: another process injects faults into the emulated drives and reads their record.

A soak harness runs ``rtctl emulate`` as a process of its own beside the
daemon's.  Through this socket it asks the drives what they are (and refuses
to inject faults into anything that is not this emulator), injects faults of
either protocol on its schedule, and reads what the drives received and did,
to check its invariants (no torque while disabled, the torque off within so
long of a fault, every command answered).

The socket is made by the rules of the daemon's sockets
(rtctl.runtime.unixsocket: a file-system path, only a stale socket replaced,
mode 0660, published once listening, removed at exit); on top of that every
connection's peer credentials (``SO_PEERCRED``) must be root or this
process's own user, as a fault injected into a drive is a command to it.
rtctl.emulators cannot import the runtime (the layers in pyproject.toml), so
the server is here, in a tool, and the emulator offers what it serves
(:meth:`rtctl.emulators.bus.BusEmulator.identify`, ``inject_fault``, ``record``).

The protocol is the daemon's command socket's: a client sends ONE JSON object
on one line (at most :data:`MAX_REQUEST` bytes with its newline, or up to the
end of what it sends) and gets ONE JSON line back, then the connection is
closed::

    {"command": "identify"}
        -> {"ok": true, "emulator": "cia402" | "mit", "joints": N, "nodes": [ids, in joint order],
            "fault_kinds": [...], "rtctl_version": "0.2.0", "pid": P, "bus": {the driver's bus section}}
    {"command": "inject", "kind": K, "joint": J, ...the protocol's fault fields...}
        -> {"ok": true}
    {"command": "record"}
        -> {"ok": true, "emulator": ..., "steps": S, "runs": R, "counters": {...}, "drives": [...]}

and for anything wrong ``{"ok": false, "error": "one line"}`` (the emulator
goes on).  ``inject`` takes the fields of the protocol's scheduled faults
(``rtctl keys emulator``) but ``at``: it acts now.  CiA 402: ``kind``,
``joint`` (both required), ``duration``, ``delay``, ``code``, ``offset``;
MIT: ``kind``, ``joint``, ``duration``; each checked as in a run file.  A
drive's record is :meth:`rtctl.emulators.bus.DriveRecord.snapshot`.

The server is a thread of the emulate process.  It never holds the
emulator's lock but for the injection or the copy of the record, so a slow
client cannot stall the drives; a client that sends no complete line within
:data:`READ_DEADLINE` is refused and dropped, at most :data:`MAX_CLIENTS`
are open at once (more are refused), and a reply goes out within
:data:`SEND_DEADLINE` or the client is dropped.

The client (:func:`ask`): one deadline covers connect, send and reply; every
failure is an :class:`RtctlError` of one line naming the path.  A refusal
is a reply (``ok`` false), not an error.
"""
from __future__ import annotations

import json
import math
import os
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field, fields

from rtctl import __version__
from rtctl.model.errors import RtctlError
from rtctl.model.schema import build, printable
from rtctl.runtime.commands import (
    MAX_REQUEST,
    LineServer,
    next_request,
    no_constant,
    no_duplicates,
    peer_credentials,
    shown,
)
from rtctl.runtime.unixsocket import ListeningSocket, check_timeout, connect, read_line

READ_DEADLINE = 1.0         # s from accept to a complete request line
SEND_DEADLINE = 1.0         # s for a reply (a record is tens of kB) to go out
MAX_CLIENTS = 8             # connections open at once; more are refused at once
POLL = 0.25                 # s between looks at the stop flag while nothing happens
MAX_REPLY = 16 << 20        # bytes a client reads at most (a record of many joints is < 1 MB)
TIMEOUT = 3.0               # s, the client's default for the whole exchange
KEY, NOUN = "--control", "emulator control socket"
COMMANDS = ("identify", "inject", "record")


# ====================================================================== one request, one reply
def answer(emulator, line: bytes) -> dict:
    """The reply to one request line (without its newline); never raises for the request's content."""
    try:
        request = parse_request(line)
        command = request["command"]
        if command == "identify":
            return {"ok": True, **emulator.identify(), "rtctl_version": __version__, "pid": os.getpid(),
                    "bus": dict(emulator.drive_options.bus)}
        if command == "inject":
            emulator.inject_fault(build_fault(emulator, request))
            return {"ok": True}
        return {"ok": True, **emulator.record()}
    except RtctlError as exc:
        return refusal(str(exc))


def parse_request(line: bytes) -> dict:
    """The request as a dict with a known ``command``; RtctlError (one line) for anything else."""
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        raise RtctlError("the request is not UTF-8 text") from None
    try:
        value = json.loads(text, parse_constant=no_constant, object_pairs_hook=no_duplicates)
    except (ValueError, RecursionError):
        raise RtctlError('the request is not JSON (one object on one line: {"command": ...})') from None
    if not isinstance(value, dict):
        raise RtctlError('the request is not a JSON object ({"command": ...})')
    command = value.get("command")
    if not isinstance(command, str) or command not in COMMANDS:
        what = "no command" if "command" not in value else f"unknown command {shown(command)}"
        raise RtctlError(f"{what} (known: {', '.join(COMMANDS)})")
    if command != "inject" and len(value) > 1:
        extra = next(k for k in value if k != "command")
        raise RtctlError(f"{command} takes no field {shown(extra)}")
    return value


def build_fault(emulator, request: dict):
    """The emulator's fault (its protocol's class) from an inject request, checked as a scheduled fault of a
    run file is; RtctlError naming the field.  ``kind`` and ``joint`` are required, ``at`` refused."""
    cls = emulator.Fault
    takes = [f.name for f in fields(cls) if f.name != "at"]
    given = {k: v for k, v in request.items() if k != "command"}
    for name in given:
        if name not in takes:
            raise RtctlError(f"inject takes no field {shown(name)} (a {emulator.protocol} fault takes: "
                             f"{', '.join(takes)}; it acts now)")
    for name in ("kind", "joint"):
        if name not in given:
            raise RtctlError(f"inject needs the field {name!r}")
    return build(cls, given, ("inject",), lambda path: "")      # a ConfigError is an RtctlError


def refusal(error: str) -> dict:
    return {"ok": False, "error": error}


def peer_allowed(uid: int) -> bool:
    """Root or this process's own user: a fault injected is a command to the drives."""
    return uid == 0 or uid == os.geteuid()


# ====================================================================== the server
@dataclass
class _Client:
    conn: socket.socket
    opened: float                                 # monotonic time of accept
    buf: bytearray = field(default_factory=bytearray)


class ControlServer(LineServer):
    """The control socket at ``path`` for ``emulator`` (module docstring), served by a thread of its own
    between :meth:`start` and :meth:`close`; ``log(line)`` gets what ends the thread early.  Raises
    ConfigError if the socket cannot be made at ``path``."""

    def __init__(self, path: str, emulator, log=lambda line: None, *, read_deadline: float = READ_DEADLINE,
                 max_clients: int = MAX_CLIENTS):
        self.emulator, self.path, self.log = emulator, path, log
        self.read_deadline, self.max_clients = read_deadline, max_clients
        self.listener = ListeningSocket(path, KEY, NOUN)
        self.clients: dict[int, _Client] = {}
        self._wake, self._waker = socket.socketpair()
        for s in (self._wake, self._waker):
            s.setblocking(False)
        self.selector = selectors.DefaultSelector()
        self.selector.register(self.listener.sock, selectors.EVENT_READ)
        self.selector.register(self._wake, selectors.EVENT_READ)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> ControlServer:
        self._thread = threading.Thread(target=self._serve, name="emulator-control", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread, close what is open, stop listening and remove the socket's path."""
        self._stop.set()
        try:
            self._waker.send(b"\0")
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for client in list(self.clients.values()):
            self._drop(client)
        self.selector.close()
        self._wake.close()
        self._waker.close()
        self.listener.close()

    def __enter__(self) -> ControlServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def counters(self) -> dict:
        return {"answered": self.answered, "refused": self.refused, "dropped": self.dropped}

    # -- the thread ---------------------------------------------------------------------
    def _serve(self) -> None:
        try:
            self._loop()
        except Exception as exc:                  # noqa: BLE001 -- said once; the drives go on without it
            self.log(f"control socket {self.path}: stopped serving: {type(exc).__name__}: {exc}")

    def _loop(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            soonest = min((c.opened + self.read_deadline for c in self.clients.values()), default=math.inf)
            for key, _ in self.selector.select(max(min(POLL, soonest - now), 0.0)):
                if key.fileobj is self.listener.sock:
                    self._accept(time.monotonic())
                elif key.fileobj is not self._wake:
                    self._read(key.data, time.monotonic())
            self._expire(time.monotonic())

    def _accept(self, now: float) -> None:
        conn = self.listener.accept()
        if conn is None:
            return
        if len(self.clients) >= self.max_clients:
            self._reply_and_close(conn, refusal(f"busy: {self.max_clients} connections are open; try again"))
            return
        try:
            _, uid, _, _ = peer_credentials(conn)
        except OSError:
            conn.close()                          # gone already
            self.dropped += 1
            return
        if not peer_allowed(uid):
            self._reply_and_close(conn, refusal(f"uid {uid} is neither root nor the emulator's user"))
            return
        client = _Client(conn, now)
        self.clients[conn.fileno()] = client
        self.selector.register(conn, selectors.EVENT_READ, client)

    def _read(self, client: _Client, now: float) -> None:
        try:
            chunk = client.conn.recv(MAX_REQUEST - len(client.buf))
        except (BlockingIOError, InterruptedError):
            return
        except OSError:                           # reset by the client
            self._drop(client)
            return
        step, what = next_request(client.buf, chunk)
        if step == "line":
            self._finish(client, self._answer(what))
        elif step == "drop":
            self._drop(client)
        elif step == "refuse":
            self._finish(client, refusal(what))

    def _expire(self, now: float) -> None:
        for client in list(self.clients.values()):
            if now - client.opened >= self.read_deadline:
                self._finish(client, refusal(f"no complete request line within {self.read_deadline:g} s"),
                             dropped=True)

    def _answer(self, line: bytes) -> dict:
        try:
            return answer(self.emulator, line)
        except Exception as exc:                  # noqa: BLE001 -- a request must not end the server's thread
            return refusal(f"the emulator could not answer ({type(exc).__name__}: {printable(str(exc))[:200]})")

    # -- replies ------------------------------------------------------------------------
    def _send(self, conn: socket.socket, data: bytes) -> bool:
        """Within :data:`SEND_DEADLINE` (a record is tens of kB)."""
        try:
            conn.settimeout(SEND_DEADLINE)
            conn.sendall(data, socket.MSG_NOSIGNAL)
            return True
        except OSError:
            return False


# ====================================================================== the client's side
def ask(path: str, request: dict, timeout: float = TIMEOUT) -> dict:
    """Send one request to the control socket at ``path``, return the reply (a dict with a bool ``ok``).
    ``timeout`` (s) bounds the whole exchange; RtctlError (one line naming ``path``) if nothing answers,
    the reply is late, too large or not a reply."""
    check_timeout(timeout, "control")
    line = json.dumps(request).encode() + b"\n"
    if len(line) > MAX_REQUEST:
        raise RtctlError(f"the request is {len(line)} bytes; the emulator takes at most {MAX_REQUEST}")
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        connect(sock, path, deadline, timeout, KEY, NOUN)
        sock.settimeout(max(deadline - time.monotonic(), 1e-3))
        try:
            sock.sendall(line)
        except (BrokenPipeError, ConnectionResetError):
            pass                                    # closed early (a refusal): its line is read next
        except OSError as exc:
            raise RtctlError(f"{path}: the control connection failed: {exc.strerror or exc}") from None
        data = read_line(sock, path, deadline, timeout, MAX_REPLY, "control")
    try:
        reply = json.loads(data)
    except (ValueError, RecursionError):
        raise RtctlError(f"{path}: not a control reply (not JSON)") from None
    if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
        raise RtctlError(f"{path}: not a control reply (no ok)")
    return reply
