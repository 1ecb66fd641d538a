"""``rtctl ctl``: an operator's commands to the running daemon, over a Unix socket.

The command socket (``commands.socket``; the status socket stays read-only)
lets an operator hold, start, stop, move, play, reset and ask for the status,
without letting a client cost the loop its deadline, or a wrong request
change anything.

Who may connect.  The socket is made by the rules of the status socket
(rtctl.runtime.unixsocket: a file-system path, only a stale socket replaced,
mode 0660, published once listening; anything else a :class:`ConfigError`,
before any drive is enabled).  On top of the file's mode, every connection's
peer credentials (``SO_PEERCRED``, taken by the kernel at ``connect``) are
checked: root, the daemon's own user, or a process whose group or
supplementary groups (``SO_PEERGROUPS``) hold the daemon's group.  Anyone else
gets one refusal line and is closed.  Under the unit's ``PrivateUsers=yes``
only root and the rtctl user and group are mapped: every other user is uid
65534 here, and passes by its supplementary rtctl group alone.

The protocol.  A client sends ONE JSON object on one line (at most
:data:`MAX_REQUEST` bytes with its newline)::

    {"command": "hold" | "start" | "stop" | "reset" | "status"}
    {"command": "move", "q": [q1, q2, ...]}                       rad, one per joint
    {"command": "play", "trajectory": "<YAML text>", "name": "file.yaml"}   name: optional

and gets ONE JSON line back, then the connection is closed::

    {"ok": true | false, "message": "accepted" | "refused...", "state": "hold"}
    {"ok": true, "status": {...}}         status: the snapshot of the status socket

What is checked here, before anything reaches the loop (a refusal changes
nothing): the request is one UTF-8 JSON object, no NaN or Infinity, no key
twice, a known command with exactly its fields; ``move``: one finite number
per joint within the robot's joint limits (``MAX_ANGLE`` where a joint has
none); ``play``: the text read by the run files' bounded YAML reader, built
by the trajectory schema (``type`` chooses the class, as in a run file) and
``build_trajectory`` for the robot's joints and the loop's period, then warmed
up.  A ``file`` key is refused: the daemon reads no file an operator names (it
may read what the operator may not), so a ``table`` trajectory cannot be
played.  The loop then decides by its state (rtctl.runtime.loop) and answers.

Reaching the loop.  A command goes into the single-slot mailbox
(rtctl.runtime.mailbox); a slot still holding an untaken command is "busy".
The reply waits for the loop's answer without holding the supervisor
thread: the connection is kept in a table and looked at on the following
polls, every :data:`PENDING_POLL` s while one is waiting.  A command the loop
has not taken within :data:`ANSWER_DEADLINE` is withdrawn (its kind set to
none, which every state refuses) and refused.  The race, chosen and
documented: the loop reads the kind once, then acts, then answers, and acting
may take long (enabling the drives again); a command whose kind the loop had
already read when it was withdrawn is carried out all the same.  So the
server keeps watching the withdrawn command's number, and when the loop's
answer comes it logs a command that was carried out after its client was
told it was withdrawn (an answer other than "refused in this state").

Never stalling the daemon.  Every socket is non-blocking; a call of
:meth:`CommandServer.serve` accepts at most ``per_poll`` connections, keeps at
most ``max_clients`` open (more are refused at once), reads what is there and
never waits; a client that sends no complete line within
:data:`READ_DEADLINE` is dropped; each reply is one non-blocking send, and a
client that cannot take it at once is dropped.  Between two calls the server
sleeps at least :data:`MIN_GAP`, so a flood of connections costs the
supervisor thread (which runs just below the loop's priority) a bounded share
of a CPU.  Refusals and drops are counted.

The client (:func:`send_command`, ``rtctl ctl``): one deadline covers connect,
send and reply; every failure is an :class:`RtctlError` of one line.  Neither
the client nor the request builder imports the loop or Numba.
"""
from __future__ import annotations

import errno
import json
import math
import os
import selectors
import socket
import struct
import time
from dataclasses import dataclass, field

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.model.robot import MAX_ANGLE
from rtctl.model.schema import printable
from rtctl.runtime import mailbox as mb
from rtctl.runtime.jsonfile import json_safe
from rtctl.runtime.states import STATE_NAMES
from rtctl.runtime.status import MAX_REPLY, check_snapshot
from rtctl.runtime.unixsocket import ListeningSocket, check_timeout, connect, read_line, send_now

MAX_REQUEST = 64 * 1024     # bytes of a request line, its newline included
MAX_CLIENTS = 8             # connections open at once; more are refused at once
PER_POLL = 4                # connections accepted per serve() call
READ_DEADLINE = 1.0         # s from accept to a complete request line
ANSWER_DEADLINE = 1.0       # s the loop has to take a posted command
PENDING_POLL = 0.005        # s between looks at the mailbox while a command waits
MIN_GAP = 0.002             # s at least between two serve() calls of wait()
TIMEOUT = 3.0               # s, the client's default for the whole exchange
KEY, NOUN = "commands.socket", "command socket"
INSTANCE_SOCKET = "/run/rtctl/{}/control.sock"   # the unit's RuntimeDirectory=rtctl/%i

SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)   # Linux >= 4.13; Python does not name it
_UCRED = struct.Struct("iII")                           # pid_t, uid_t, gid_t
_GROUPS_TRIED = (256, 65536)                            # supplementary groups read; NGROUPS_MAX is 65536

KINDS = {"hold": mb.HOLD, "start": mb.START, "stop": mb.STOP, "move": mb.MOVE, "play": mb.PLAY,
         "reset": mb.RESET, "status": 0}
FIELDS = {"move": ("q",), "play": ("trajectory",)}      # required beside "command"
OPTIONAL = {"play": ("name",)}


# ====================================================================== validating a request
def parse_request(line: bytes) -> dict:
    """The request line as a dict with a known ``command`` and exactly its fields.
    Raises RtctlError (the reason, one line) for anything else."""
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
    if "command" not in value:
        raise RtctlError('the request has no "command"')
    command = value["command"]
    if not isinstance(command, str) or command not in KINDS:
        raise RtctlError(f"unknown command {shown(command)} (known: {', '.join(KINDS)})")
    required, optional = FIELDS.get(command, ()), OPTIONAL.get(command, ())
    for name in value:
        if name != "command" and name not in required + optional:
            takes = ", ".join(required + optional) or "no other field"
            raise RtctlError(f"{command} takes no field {shown(name)} (it takes: {takes})")
    for name in required:
        if name not in value:
            raise RtctlError(f"{command} needs the field {name!r}")
    return value


# Strict JSON for a request line (also the emulator's control socket, rtctl/tools/emulator_control.py):
# no NaN or Infinity, no key given twice, values shown cut short.
def no_constant(name: str):
    raise RtctlError(f"the request holds {name}, which is no JSON number")


def no_duplicates(pairs: list) -> dict:
    out = {}
    for key, value in pairs:
        if key in out:
            raise RtctlError(f"the request names {shown(key)} twice")
        out[key] = value
    return out


def shown(value, width: int = 40) -> str:
    text = printable(repr(value))
    return text if len(text) <= width else text[:width - 3] + "..."


def _number(value: float) -> str:
    return repr(float(value))


def check_pose(q, limits) -> list[float]:
    """The angles of a move, rad, if there is one finite number per joint within ``limits``
    (``robot.joint_limits()``: per joint q_min, q_max, dq_max, infinite where unset; MAX_ANGLE
    bounds those).  Raises RtctlError naming the joint."""
    n = len(limits)
    if not isinstance(q, list):
        raise RtctlError(f"move: q must be a list of {n} angles in rad, got {type(q).__name__}")
    if len(q) != n:
        joints = "joint" if n == 1 else "joints"
        raise RtctlError(f"move: {len(q)} angles, the robot has {n} {joints}")
    pose = []
    for i, value in enumerate(q):
        try:
            angle = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
        except OverflowError:             # an integer of 400 digits
            angle = math.inf
        if not math.isfinite(angle):
            raise RtctlError(f"move: joint {i + 1}: {shown(value)} is not a finite number of rad")
        q_min, q_max = max(limits[i][0], -MAX_ANGLE), min(limits[i][1], MAX_ANGLE)
        if angle < q_min:
            raise RtctlError(f"joint {i + 1}: {_number(angle)} rad below q_min {_number(q_min)}")
        if angle > q_max:
            raise RtctlError(f"joint {i + 1}: {_number(angle)} rad above q_max {_number(q_max)}")
        pose.append(angle)
    return pose


def play_name(name) -> str:
    """The client's file name as messages show it: its last part, printable, at most 80 characters."""
    if not isinstance(name, str) or not name:
        return "play"
    base = os.path.basename(printable(name)) or "play"
    return base if len(base) <= 80 else base[:77] + "..."


def build_play(text, name: str, n_joints: int, period: float):
    """The Trajectory of a play request's YAML ``text`` (a trajectory section, as in
    config/trajectories/), built for ``n_joints`` at ``period`` and warmed up.  Raises
    RtctlError (a ConfigError or TrajectoryError message naming ``name``, line and key)."""
    # here, not at the top: the client imports this module and must not import the kernels
    from rtctl.model.schema import Choice, build, format_path
    from rtctl.model.trajectory import TRAJECTORIES, build_trajectory
    from rtctl.runtime.config import Source, parse_yaml
    if not isinstance(text, str):
        raise RtctlError(f"play: trajectory must be the YAML text of a trajectory section, got {type(text).__name__}")
    src, top = Source(), ("trajectory",)
    tree = parse_yaml(text, name, top, src)
    where = _file_key(tree, top)
    if where is not None:
        raise RtctlError(f"{src.location(where)}{format_path(where)}: the daemon reads no file an operator "
                         "names (a table trajectory cannot be played; give its points as another type)")
    selected = build(Choice("type", _trajectory_class(TRAJECTORIES)), tree, top, src.location)
    trajectory = build_trajectory(selected.params, n_joints, period)
    trajectory.warmup()
    return trajectory


def _trajectory_class(known: dict):
    def resolve(name: str) -> type:
        if name not in known:
            raise ConfigError(f"unknown trajectory type {name!r}; known: {', '.join(sorted(known))}")
        return known[name]
    return resolve


def _file_key(tree, path: tuple) -> tuple | None:
    """The key path of the first key named ``file`` in ``tree``, or None."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            found = path + (key,) if key == "file" else _file_key(value, path + (key,))
            if found is not None:
                return found
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            found = _file_key(value, path + (i,))
            if found is not None:
                return found
    return None


# ====================================================================== peer credentials
def peer_credentials(conn: socket.socket) -> tuple[int, int, int, tuple[int, ...]]:
    """(pid, uid, gid, supplementary groups) of the process at the other end of ``conn``, as the
    kernel took them at its connect; the groups are empty where SO_PEERGROUPS is unknown."""
    pid, uid, gid = _UCRED.unpack(conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size))
    return pid, uid, gid, _peer_groups(conn)


def _peer_groups(conn: socket.socket) -> tuple[int, ...]:
    for count in _GROUPS_TRIED:
        try:
            data = conn.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * count)
        except OSError as exc:
            if exc.errno == errno.ERANGE:
                continue                  # more groups than that: the next size
            return ()                     # ENOPROTOOPT: a kernel without it; uid and gid decide
        return struct.unpack(f"{len(data) // 4}I", data[:len(data) // 4 * 4])
    return ()


def peer_allowed(uid: int, gid: int, groups: tuple[int, ...]) -> bool:
    """Root, the daemon's user, or a member of the daemon's group."""
    own_gid = os.getegid()
    return uid == 0 or uid == os.geteuid() or gid == own_gid or own_gid in groups


# ====================================================================== the daemon's side
def next_request(buf: bytearray, chunk: bytes) -> tuple[str, bytes | str | None]:
    """One step of reading a one-line request, shared by every socket of ours that takes one: ``chunk``
    just received (b"": the client shut its side) is added to ``buf``.  Returns ("line", the request),
    ("refuse", why), ("drop", None: shut before sending anything) or ("more", None)."""
    if not chunk:
        return ("line", bytes(buf)) if buf else ("drop", None)
    buf += chunk
    end = buf.find(b"\n")
    if end >= 0:
        if buf[end + 1:].strip():
            return "refuse", "more than one line (one request per connection)"
        return "line", bytes(buf[:end])
    if len(buf) >= MAX_REQUEST:
        return "refuse", f"the request is over {MAX_REQUEST} bytes"
    return "more", None


class LineServer:
    """The reply side of a one-line request server (this command socket, the emulator's control socket):
    its ``clients`` by file number, registered with its ``selector`` while it reads them, and what it did
    with its connections over its life.  A server says how a reply goes out (:meth:`_send`) and which of
    its clients the selector watches (:meth:`_watched`)."""

    answered = refused = dropped = 0
    clients: dict
    selector: selectors.BaseSelector

    def _send(self, conn: socket.socket, data: bytes) -> bool:
        """Send ``data`` on ``conn``: True if it went out."""
        raise NotImplementedError

    def _watched(self, client) -> bool:
        return True

    def _finish(self, client, reply: dict, dropped: bool = False) -> None:
        """Send ``reply`` and close; ``dropped``: counted as a dropped connection even if it went out."""
        if self._watched(client):
            self.selector.unregister(client.conn)
        del self.clients[client.conn.fileno()]
        self._reply_and_close(client.conn, reply, dropped)

    def _drop(self, client) -> None:
        self.selector.unregister(client.conn)
        del self.clients[client.conn.fileno()]
        client.conn.close()
        self.dropped += 1

    def _reply_and_close(self, conn: socket.socket, reply: dict, dropped: bool = False) -> None:
        """Send ``reply``, then close; counted (a reply that did not go out: dropped)."""
        with conn:
            sent = self._send(conn, encode(reply))
        if dropped or not sent:
            self.dropped += 1
        elif reply["ok"]:
            self.answered += 1
        else:
            self.refused += 1


@dataclass
class _Client:
    conn: socket.socket
    pid: int
    uid: int
    opened: float                                 # monotonic time of accept
    buf: bytearray = field(default_factory=bytearray)
    number: int = 0                               # the posted command's number; 0 while reading
    posted_at: float = 0.0
    what: str = ""                                # the command, for the log


class CommandServer(LineServer):
    """The command socket at ``path``, posting into ``mailbox`` (module docstring).

    ``robot`` (its joint count and limits) and ``period`` (s) validate moves and
    build played trajectories; ``state()``, ``fault()`` and ``snapshot()`` read the
    loop; ``log(line)`` gets each command the loop answered.  Raises ConfigError if
    the socket cannot be made at ``path`` (rtctl.runtime.unixsocket).
    """

    def __init__(self, path: str, mailbox: mb.Mailbox, robot, period: float, state, fault, snapshot,
                 log=lambda line: None, *, clock=time.monotonic, max_clients: int = MAX_CLIENTS,
                 per_poll: int = PER_POLL, read_deadline: float = READ_DEADLINE,
                 answer_deadline: float = ANSWER_DEADLINE):
        self.mailbox, self.robot, self.period = mailbox, robot, period
        self.limits = robot.joint_limits().tolist()
        self.state, self.fault, self.snapshot, self.log, self.clock = state, fault, snapshot, log, clock
        self.max_clients, self.per_poll = max_clients, per_poll
        self.read_deadline, self.answer_deadline = read_deadline, answer_deadline
        self.clients: dict[int, _Client] = {}
        self.withdrawn: _Client | None = None              # a withdrawn command the loop has not answered
        self._served_at = -math.inf
        self.listener = ListeningSocket(path, KEY, NOUN)
        self.path = path
        self._wake, self._waker = socket.socketpair()
        for s in (self._wake, self._waker):
            s.setblocking(False)
        self.selector = selectors.DefaultSelector()
        self.selector.register(self.listener.sock, selectors.EVENT_READ)
        self.selector.register(self._wake, selectors.EVENT_READ)

    # -- the supervisor's calls ---------------------------------------------------------
    def wait(self, timeout: float) -> None:
        """Wait at most ``timeout`` s for a connection, a request, a waiting command's next look
        or :meth:`interrupt`, then :meth:`serve`."""
        now = self.clock()
        pause = self._served_at + MIN_GAP - now
        if pause > 0:
            time.sleep(min(pause, max(timeout, 0.0)))
            now = self.clock()
        timeout = min(timeout, self._next_look(now) - now)
        for key, _ in self.selector.select(max(timeout, 0.0)):
            if key.fileobj is self._wake:
                self._drain_wake()
        self.serve()

    def interrupt(self) -> None:
        """Make a :meth:`wait` in another thread return now (the supervisor stopping)."""
        try:
            self._waker.send(b"\0")
        except OSError:
            pass                                  # its buffer full: a wake-up is pending already

    def serve(self) -> None:
        """Accept, read, answer and expire what is due; never waits for a client."""
        now = self._served_at = self.clock()
        self._accept(now)
        for client in list(self.clients.values()):
            if client.number:
                self._look_at_answer(client, now)
            else:
                self._read(client, now)
        self._look_at_withdrawn()

    def counters(self) -> dict:
        return {"answered": self.answered, "refused": self.refused, "dropped": self.dropped,
                "open": len(self.clients)}

    def close(self) -> None:
        """Refuse what waits (the daemon is stopping), stop listening and remove the path."""
        for client in list(self.clients.values()):
            if client.number:
                self._withdraw(client)
            self._finish(client, self._refusal("refused: the daemon is stopping"))
        self.selector.close()
        self._wake.close()
        self._waker.close()
        self.listener.close()

    # -- connections --------------------------------------------------------------------
    def _next_look(self, now: float) -> float:
        """When a client needs looking at without an event: a waiting command, a read deadline."""
        soonest = math.inf
        for client in self.clients.values():
            soonest = min(soonest, now + PENDING_POLL if client.number else client.opened + self.read_deadline)
        return soonest                            # a withdrawn command's answer: looked for on every call

    def _drain_wake(self) -> None:
        try:
            while self._wake.recv(256):
                pass
        except OSError:
            pass

    def _accept(self, now: float) -> None:
        for _ in range(self.per_poll):
            conn = self.listener.accept()
            if conn is None:
                return
            if len(self.clients) >= self.max_clients:
                self._reply_and_close(conn, self._refusal(f"refused: busy: {self.max_clients} connections are "
                                                         "open; try again"))
                continue
            try:
                pid, uid, gid, groups = peer_credentials(conn)
            except OSError:
                conn.close()                      # gone already
                self.dropped += 1
                continue
            if not peer_allowed(uid, gid, groups):
                self._reply_and_close(conn, {"ok": False, "message": f"refused: uid {uid} is not the daemon's "
                                                                    "user or in its group"})
                continue
            client = _Client(conn, pid, uid, now)
            self.clients[conn.fileno()] = client
            self.selector.register(conn, selectors.EVENT_READ)

    def _read(self, client: _Client, now: float) -> None:
        try:
            chunk = client.conn.recv(MAX_REQUEST - len(client.buf))
        except (BlockingIOError, InterruptedError):
            chunk = None
        except OSError:                           # reset by the client
            self._drop(client)
            return
        if chunk is not None:
            step, what = next_request(client.buf, chunk)
            if step == "line":
                self._request(client, what, now)
            elif step == "drop":
                self._drop(client)
            elif step == "refuse":
                self._finish(client, self._refusal(f"refused: {what}"))
            if step != "more":
                return
        if now - client.opened >= self.read_deadline:
            self._finish(client, self._refusal(f"refused: no complete request line within "
                                               f"{self.read_deadline:g} s"), dropped=True)

    # -- requests -----------------------------------------------------------------------
    def _request(self, client: _Client, line: bytes, now: float) -> None:
        try:
            request = parse_request(line)
            if request["command"] == "status":
                self._finish(client, {"ok": True, "status": self.snapshot()})
                return
            kind, pose, trajectory, what = self._prepare(request)
        except RtctlError as exc:
            message = str(exc)
            self._finish(client, self._refusal(message if message.startswith("refused") else f"refused: {message}"))
            return
        except Exception as exc:                  # noqa: BLE001 -- a request must not end the supervisor thread
            self.log(f"command socket: a request from uid {client.uid} (pid {client.pid}) raised "
                     f"{type(exc).__name__}: {exc}")
            self._finish(client, self._refusal(f"refused: the daemon could not check the request "
                                               f"({type(exc).__name__}, logged)"))
            return
        number = self._post(kind, pose, trajectory)
        if number is None:
            self._finish(client, self._refusal("refused: busy: the last command is not taken yet"))
            return
        client.number, client.posted_at, client.what = number, now, what
        self.selector.unregister(client.conn)     # nothing more is read from it

    def _post(self, kind: int, pose, trajectory) -> int | None:
        """Post a command; None if the slot is busy.  A withdrawn command's answer is read first:
        the slot's code is the answer to the last command taken, which the next post replaces."""
        if self.withdrawn is not None:
            self._look_at_withdrawn()
            if self.withdrawn is not None:        # not answered yet: the slot is still taken
                return None
        return self.mailbox.post(kind, pose, trajectory)

    def _prepare(self, request: dict) -> tuple:
        """(kind, pose, trajectory, what) of a valid command; RtctlError if it is not."""
        command = request["command"]
        if command == "move":
            pose = check_pose(request["q"], self.limits)
            return mb.MOVE, pose, None, f"move {pose}"
        if command == "play":
            name = play_name(request.get("name"))
            trajectory = build_play(request["trajectory"], name, self.robot.n_joints, self.period)
            return mb.PLAY, None, trajectory, f"play {name} ({trajectory.cfg.type})"
        return KINDS[command], None, None, command

    # -- answers ------------------------------------------------------------------------
    def _look_at_answer(self, client: _Client, now: float) -> None:
        box = self.mailbox
        late = not box.answered(client.number) and now - client.posted_at >= self.answer_deadline
        if late and self._withdraw(client):
            self._finish(client, self._refusal(f"refused: the loop did not take the command within "
                                               f"{self.answer_deadline:g} s (withdrawn)"))
            return
        if box.answered(client.number):
            code = box.code
            self.log(f"command {client.what} from uid {client.uid} (pid {client.pid}): {mb.ANSWERS[code]}")
            self._finish(client, self._answer(code))

    def _withdraw(self, client: _Client) -> bool:
        """Take the command back if the loop has not answered it: True if withdrawn."""
        box = self.mailbox
        if box.answered(client.number):
            return False
        box.kind = 0                              # none: refused in every state, changes nothing
        if box.answered(client.number):           # answered meanwhile: the answer stands
            return False
        self.withdrawn = client
        return True

    def _look_at_withdrawn(self) -> None:
        gone, box = self.withdrawn, self.mailbox
        if gone is None or not box.answered(gone.number):
            return
        self.withdrawn = None
        code = box.code                           # its own: nothing is posted while it is withdrawn (_post)
        if code != mb.WRONG_STATE:                # the loop had read the command before it was withdrawn
            self.log(f"command {gone.what} from uid {gone.uid} (pid {gone.pid}), withdrawn after "
                     f"{self.answer_deadline:g} s, was carried out after all: {mb.ANSWERS[code]}")

    def _answer(self, code: int) -> dict:
        message = mb.ANSWERS[code]
        fault = self.fault()
        if code in (mb.WRONG_STATE, mb.CAUSE_PRESENT) and fault is not None:
            message += f" (fault: {fault})"
        return {"ok": code == mb.ACCEPTED, "message": message, "state": STATE_NAMES[self.state()]}

    def _refusal(self, message: str) -> dict:
        return {"ok": False, "message": message, "state": STATE_NAMES[self.state()]}

    # -- replies ------------------------------------------------------------------------
    def _send(self, conn: socket.socket, data: bytes) -> bool:
        return send_now(conn, data)               # one non-blocking send: a reply it cannot take is dropped

    def _watched(self, client: _Client) -> bool:
        return not client.number                  # a posted command's client waits for the loop, unwatched


def encode(reply: dict) -> bytes:
    """A reply as sent: strict JSON (NaN as null) on one line."""
    return json.dumps(json_safe(reply)).encode() + b"\n"


# ====================================================================== the client's side
def instance_socket(name: str) -> str:
    """The command socket of the systemd instance rtctl@NAME."""
    if not name or "/" in name or "\0" in name or name in (".", ".."):
        raise RtctlError(f"{shown(name)} is not a systemd instance name (rtctl@NAME); give --socket PATH "
                         "for another socket")
    return INSTANCE_SOCKET.format(name)


def build_request(command: str, args: list[str]) -> dict:
    """The request for ``rtctl ctl ... COMMAND ARGS``; RtctlError for a bad command or arguments
    (exit 2: nothing is sent).  ``play`` reads its file here: the daemon reads no operator's file."""
    if command not in KINDS:
        raise RtctlError(f"unknown command {shown(command)} (known: {', '.join(KINDS)})")
    if command == "move":
        if not args:
            raise RtctlError("move needs one angle per joint, in rad: rtctl ctl NAME move Q1 Q2 ...")
        return {"command": "move", "q": [_angle(i, a) for i, a in enumerate(args)]}
    if command == "play":
        if len(args) != 1:
            raise RtctlError("play needs one trajectory file: rtctl ctl NAME play TRAJECTORY.yaml")
        return {"command": "play", "trajectory": _read_trajectory(args[0]), "name": os.path.basename(args[0])}
    if args:
        raise RtctlError(f"{command} takes no arguments, got {shown(' '.join(args))}")
    return {"command": command}


def _angle(i: int, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise RtctlError(f"move: joint {i + 1}: {shown(text)} is not a finite number of rad")
    return value


def _read_trajectory(path: str) -> str:
    """The text of a trajectory file, a regular file small enough for a request."""
    limit = MAX_REQUEST - 1024                      # room for the rest of the request
    try:
        st = os.stat(path)
        if not os.path.isfile(path):
            raise RtctlError(f"{path}: not a regular file")
        if st.st_size > limit:
            raise RtctlError(f"{path}: {st.st_size} bytes; a trajectory sent to the daemon is at most {limit}")
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise RtctlError(f"{path}: cannot read the trajectory file: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise RtctlError(f"{path}: not UTF-8 text") from None
    if len(json.dumps(text)) > limit:               # escapes grow it
        raise RtctlError(f"{path}: too large once escaped for the request (at most {limit} bytes)")
    return text


def send_command(path: str, request: dict, timeout: float = TIMEOUT) -> dict:
    """Send one request to the command socket at ``path`` and return the daemon's reply.

    ``timeout`` (s, > 0) bounds the whole exchange.  Raises RtctlError (one line
    naming ``path``) if nothing answers, the reply is late, empty, too large or
    not a command reply.  A refusal is a reply (``ok`` false), not an error.
    """
    check_timeout(timeout, "command")
    line = json.dumps(request).encode() + b"\n"
    if len(line) > MAX_REQUEST:
        raise RtctlError(f"the request is {len(line)} bytes; the daemon takes at most {MAX_REQUEST}")
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        connect(sock, path, deadline, timeout, KEY, NOUN)
        _send(sock, path, line, deadline, timeout)
        data = read_line(sock, path, deadline, timeout, MAX_REPLY, "command")
    return parse_reply(path, data)


def _send(sock: socket.socket, path: str, line: bytes, deadline: float, timeout: float) -> None:
    sock.settimeout(max(deadline - time.monotonic(), 1e-3))
    try:
        sock.sendall(line)
    except (BrokenPipeError, ConnectionResetError):
        pass                                        # closed early (a refusal): its line is read next
    except TimeoutError:
        raise RtctlError(f"{path}: the daemon did not take the request within {timeout:g} s") from None
    except OSError as exc:
        raise RtctlError(f"{path}: the command connection failed: {exc.strerror or exc}") from None


def parse_reply(path: str, data: bytes) -> dict:
    """The reply as a dict with a bool ``ok`` and a ``message`` (or, for status, a snapshot)."""
    try:
        value = json.loads(data)
    except (ValueError, RecursionError):
        raise RtctlError(f"{path}: not a command reply (not JSON)") from None
    if not isinstance(value, dict) or not isinstance(value.get("ok"), bool):
        raise RtctlError(f"{path}: not a command reply (no ok)")
    if "status" in value:
        check_snapshot(path, value["status"])
    elif not isinstance(value.get("message"), str):
        raise RtctlError(f"{path}: not a command reply (no message)")
    return value


def format_reply(reply: dict) -> str:
    """The reply's message and the state after it, one line."""
    state = reply.get("state")
    return f"{reply['message']} (state {state})" if isinstance(state, str) else reply["message"]
