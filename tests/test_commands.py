"""The command socket (rtctl.runtime.commands) and ``rtctl ctl``: safe to make, every command, every refusal.

Real: Unix sockets, a :class:`CommandServer` served by a thread calling ``wait`` as the supervisor
does (or the :class:`Supervisor` itself), clients that misbehave, peers with other credentials
(child processes started as uid 65534), and ``rtctl ctl`` / ``rtctl status --watch`` as
subprocesses.  :class:`StandInLoop` stands in for the loop: a thread that looks at the mailbox
every millisecond, as the loop does once a tick, answers each command (ACCEPTED unless a test says
otherwise) and keeps what it took.  It can be held (it then takes nothing) or made slow to take.

No test asserts a timing of the loop: "bounded" means a reply comes well before a deadline that
waiting on a misbehaving client would have passed, and every wait has a generous deadline.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rtctl.drivers.base import Measurement
from rtctl.model.errors import ConfigError, RtctlError
from rtctl.model.trajectory import REF_WIDTH
from rtctl.runtime import mailbox as mb
from rtctl.runtime.commands import MAX_CLIENTS, MAX_REQUEST, CommandServer, build_request, send_command
from rtctl.runtime.notify import Notifier
from rtctl.runtime.states import APPROACH, FAULT, HOLD, STATE_NAMES, STOPPED
from rtctl.runtime.status import StatusServer, format_status, query
from rtctl.runtime.supervisor import Supervisor
from rtctl.runtime.timing import TickTiming
from rtctl.runtime.watchdogs import Fault

from support import CONFIG, RTCTL, arm_a_robot, as_another_user, wait_for

DEADLINE = 60.0              # s: the longest any command or wait may take before the test fails
PERIOD = 0.0025
SETPOINT = (CONFIG / "trajectories" / "setpoint.yaml").read_text()
PAPER = (CONFIG / "trajectories" / "paper.yaml").read_text()
TABLE = (CONFIG / "trajectories" / "table_example.yaml").read_text()


def limited_robot():
    """Arm A with joint limits of +-2.9 rad (shoulder) and -2.0 .. 2.5 rad (elbow)."""
    robot = arm_a_robot()
    links = (dataclasses.replace(robot.links[0], q_min=-2.9, q_max=2.9),
             dataclasses.replace(robot.links[1], q_min=-2.0, q_max=2.5))
    return dataclasses.replace(robot, links=links)


ROBOT = limited_robot()
AFTER = {mb.HOLD: HOLD, mb.START: APPROACH, mb.STOP: STOPPED, mb.MOVE: APPROACH, mb.PLAY: APPROACH,
         mb.RESET: STOPPED}


class StandInLoop:
    """Stands in for the loop's side of the mailbox (module docstring).  ``answers`` maps a kind
    to the code it gets (default ACCEPTED; a withdrawn command, kind 0, gets WRONG_STATE, as in
    every state of the loop); an accepted command moves ``state`` by AFTER and is kept in
    ``taken``.  While ``gate`` is clear nothing is taken; ``slow`` seconds pass between reading
    a command's kind and answering it (the loop enabling the drives again)."""

    def __init__(self, n: int = 2, state: int = HOLD):
        self.mailbox = mb.Mailbox(n)
        self.state, self.fault, self.ticks = state, None, 0
        self.answers: dict[int, int] = {}
        self.taken: list[tuple] = []
        self.slow = 0.0
        self.gate, self.done = threading.Event(), threading.Event()
        self.gate.set()
        self.thread = threading.Thread(target=self._run, name="stand-in-loop", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        box = self.mailbox
        while not self.done.is_set():
            time.sleep(0.001)
            self.ticks += 1
            if not self.gate.is_set() or not box.pending():
                continue
            kind = box.kind
            if self.slow:
                time.sleep(self.slow)
            code = self.answers.get(kind, mb.ACCEPTED) if kind else mb.WRONG_STATE
            if code == mb.ACCEPTED:
                self.state = AFTER[kind]
                self.taken.append((kind, box.pose.copy(), box.trajectory))
            box.answer(code)

    def close(self) -> None:
        self.done.set()
        self.thread.join(DEADLINE)


class Serving:
    """The supervisor's part in miniature: a thread calling ``server.wait`` until closed."""

    def __init__(self, server: CommandServer):
        self.server, self.stop = server, threading.Event()
        self.thread = threading.Thread(target=self._run, name="serving", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            self.server.wait(0.05)

    def close(self) -> None:
        self.stop.set()
        self.server.interrupt()
        self.thread.join(DEADLINE)
        assert not self.thread.is_alive(), "the serving thread did not stop"
        self.server.close()


def snapshot_of(loop: StandInLoop) -> dict:
    return {"state": STATE_NAMES[loop.state], "ticks": loop.ticks, "uptime_s": 1.0, "fault": None, "overruns": 0,
            "timing": {}, "joints": [{"q_ref": 0.0, "q": 0.0, "error": 0.0, "tau": 0.0}] * 2}


class Rig:
    """A command server on ``path`` for ``robot``, served, with the stand-in loop behind it."""

    def __init__(self, path: Path, robot=ROBOT, **options):
        self.path = path
        self.loop = StandInLoop()
        self.logged: list[str] = []
        self.server = CommandServer(str(path), self.loop.mailbox, robot, PERIOD, state=lambda: self.loop.state,
                                    fault=lambda: self.loop.fault, snapshot=lambda: snapshot_of(self.loop),
                                    log=self.logged.append, **options)
        self.serving = Serving(self.server)

    def send(self, request: dict, timeout: float = DEADLINE) -> dict:
        return send_command(str(self.path), request, timeout)

    def close(self) -> None:
        if self.loop.done.is_set():
            return                                 # closed already
        self.serving.close()
        self.loop.close()


@pytest.fixture
def rig(tmp_path):
    made: list[Rig] = []

    def make(**options) -> Rig:
        made.append(Rig(tmp_path / "control.sock", **options))
        return made[-1]
    yield make
    for r in made:
        r.close()


def connect(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(DEADLINE)
    s.connect(str(path))
    return s


def read_reply(s: socket.socket) -> bytes:
    data = b""
    try:
        while chunk := s.recv(65536):
            data += chunk
    except ConnectionResetError:
        pass                                       # closed with our request unread: the reply came first
    return data


def exchange(path: Path, data: bytes) -> dict:
    """Send raw bytes as a request, return the one reply line, decoded."""
    with connect(path) as s:
        try:
            s.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            pass
        reply = read_reply(s)
    [line] = reply.decode().splitlines()
    return json.loads(line)


def refused(reply: dict, *expected: str) -> str:
    assert reply["ok"] is False, reply
    message = reply["message"]
    assert message.startswith("refused") and "\n" not in message, message
    for text in expected:
        assert text in message, message
    return message


# ====================================================================== the socket
def test_the_socket_is_mode_0660_and_published_under_its_path_only(rig, tmp_path):
    r = rig()
    st = r.path.lstat()
    assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o660
    assert st.st_uid == os.geteuid() and st.st_gid == os.getegid()
    assert [p.name for p in tmp_path.iterdir()] == ["control.sock"]


def test_what_the_status_socket_refuses_is_refused_as_commands_socket(tmp_path):
    path = tmp_path / "control.sock"
    path.write_text("someone's data")
    with pytest.raises(ConfigError) as info:
        CommandServer(str(path), mb.Mailbox(2), ROBOT, PERIOD, state=lambda: HOLD, fault=lambda: None,
                      snapshot=dict)
    message = str(info.value)
    assert message.startswith(f"commands.socket {path}: a regular file is there") and "\n" not in message
    assert path.read_text() == "someone's data"
    with pytest.raises(ConfigError, match="abstract socket name"):
        CommandServer("@rtctl-control", mb.Mailbox(2), ROBOT, PERIOD, state=lambda: HOLD, fault=lambda: None,
                      snapshot=dict)


def test_a_second_server_on_the_path_is_refused_and_the_first_still_answers(rig):
    r = rig()
    with pytest.raises(ConfigError, match="answers on this socket"):
        StatusServer(str(r.path))
    assert r.send({"command": "hold"})["ok"]


def test_close_removes_the_socket(rig, tmp_path):
    r = rig()
    r.close()
    assert list(tmp_path.iterdir()) == []


# ====================================================================== peer credentials
@pytest.fixture
def open_folder():
    """A folder every user may enter (tmp_path's parents are root's alone)."""
    folder = Path(tempfile.mkdtemp(prefix="rtctl-peer-"))
    folder.chmod(0o711)
    yield folder
    for p in folder.iterdir():
        p.unlink()
    folder.rmdir()


def as_peer(path: Path, uid: int, gid: int, groups: list[int]) -> dict:
    """What a process of ``uid``, ``gid`` and supplementary ``groups`` gets for a hold: the reply, or its
    error."""
    def hold() -> bytes:
        try:
            with connect(path) as s:
                try:
                    s.sendall(b'{"command": "hold"}\n')
                except (BrokenPipeError, ConnectionResetError):
                    pass                           # refused at accept: the refusal is there to read
                return read_reply(s)
        except OSError as exc:
            return json.dumps({"error": str(exc)}).encode()

    return json.loads(as_another_user(uid, gid, groups, hold))


def served_in(folder: Path) -> Rig:
    r = Rig(folder / "control.sock")
    # the file's mode is the first gate; opened here so that the credentials are the only one
    (folder / "control.sock").chmod(0o666)
    return r


needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="starting a process as another user needs root")


@needs_root
def test_a_peer_of_another_user_and_group_is_refused_in_one_line_and_nothing_is_posted(open_folder):
    r = served_in(open_folder)
    try:
        reply = as_peer(r.path, 65534, 65534, [])
        assert reply == {"ok": False, "message": "refused: uid 65534 is not the daemon's user or in its group"}
        assert r.loop.mailbox.posted == 0 and r.loop.taken == []
        assert r.server.refused == 1
    finally:
        r.close()


@needs_root
@pytest.mark.parametrize("how", ["primary group", "supplementary group"])
def test_a_peer_in_the_daemons_group_is_accepted(open_folder, how):
    """Under the unit's PrivateUsers=yes an operator is uid 65534 to the daemon: its rtctl group decides."""
    r = served_in(open_folder)
    try:
        gid, groups = (os.getegid(), []) if how == "primary group" else (65534, [os.getegid()])
        reply = as_peer(r.path, 65534, gid, groups)
        assert reply["ok"] and reply["message"] == "accepted", reply
        assert [kind for kind, *_ in r.loop.taken] == [mb.HOLD]
    finally:
        r.close()


def test_the_daemons_own_user_is_accepted(rig):
    assert rig().send({"command": "hold"})["ok"]


# ====================================================================== every command
@pytest.mark.parametrize("command, kind, state", [("hold", mb.HOLD, "hold"), ("start", mb.START, "approach"),
                                                  ("stop", mb.STOP, "stopped"), ("reset", mb.RESET, "stopped")])
def test_each_command_reaches_the_loop_and_its_answer_comes_back(rig, command, kind, state):
    r = rig()
    reply = r.send({"command": command})
    assert reply == {"ok": True, "message": "accepted", "state": state}
    assert [k for k, *_ in r.loop.taken] == [kind]
    assert any(f"command {command} from uid {os.geteuid()}" in line and "accepted" in line for line in r.logged)


def test_move_posts_the_pose(rig):
    r = rig()
    assert r.send({"command": "move", "q": [0.5, -1]}) == {"ok": True, "message": "accepted", "state": "approach"}
    [(kind, pose, trajectory)] = r.loop.taken
    assert kind == mb.MOVE and pose.tolist() == [0.5, -1.0] and trajectory is None


@pytest.mark.parametrize("text, values", [(SETPOINT, {"q": (0.5, -0.5)}), (PAPER, {})], ids=["setpoint", "paper"])
def test_play_posts_a_built_trajectory_for_the_robot(rig, text, values):
    r = rig()
    reply = r.send({"command": "play", "trajectory": text, "name": "t.yaml"})
    assert reply == {"ok": True, "message": "accepted", "state": "approach"}
    [(kind, _, trajectory)] = r.loop.taken
    assert kind == mb.PLAY and trajectory.n_joints == 2 and trajectory.period == PERIOD
    for name, value in values.items():
        assert getattr(trajectory.cfg, name) == value
    out = np.zeros((2, REF_WIDTH))
    trajectory.evaluate(0, out)                    # built and warmed up: it evaluates
    assert np.isfinite(out).all()


def test_play_without_a_name_is_accepted(rig):
    assert rig().send({"command": "play", "trajectory": SETPOINT})["ok"]


def test_status_is_the_snapshot_and_posts_nothing(rig):
    r = rig()
    reply = r.send({"command": "status"})
    assert reply["ok"] and reply["status"]["state"] == "hold" and len(reply["status"]["joints"]) == 2
    assert r.loop.mailbox.posted == 0


def test_the_loops_refusal_comes_back_with_the_latched_fault(rig):
    r = rig()
    r.loop.state, r.loop.fault = FAULT, Fault("overrun", 120, 0.3, "20 periods late in a row")
    r.loop.answers = {mb.START: mb.WRONG_STATE, mb.RESET: mb.CAUSE_PRESENT}
    message = refused(r.send({"command": "start"}), "refused in this state", "overrun")
    assert "\n" not in message
    refused(r.send({"command": "reset"}), "the fault's cause is still present", "overrun at tick 120")
    assert r.loop.taken == [] and r.send({"command": "status"})["status"]["state"] == "fault"


# ====================================================================== every refusal
@pytest.mark.parametrize("data, expected", [
    (b"hold\n", "not JSON"),
    (b'{"command": "hold"\n', "not JSON"),
    (b'\xff\xfe{"command": "hold"}\n', "not UTF-8"),
    (b'["hold"]\n', "not a JSON object"),
    (b'"hold"\n', "not a JSON object"),
    (b'{}\n', 'no "command"'),
    (b'{"command": "fly"}\n', "unknown command 'fly'"),
    (b'{"command": 3}\n', "unknown command 3"),
    (b'{"command": "hold", "now": true}\n', "hold takes no field 'now'"),
    (b'{"command": "move"}\n', "move needs the field 'q'"),
    (b'{"command": "move", "q": [0.1, 0.2], "speed": 1}\n', "move takes no field 'speed'"),
    (b'{"command": "play"}\n', "play needs the field 'trajectory'"),
    (b'{"command": "move", "q": [NaN, 0.2]}\n', "NaN"),
    (b'{"command": "move", "q": [Infinity, 0.2]}\n', "Infinity"),
    (b'{"command": "hold", "command": "start"}\n', "'command' twice"),
    (b'{"command": "hold"}\n{"command": "start"}\n', "more than one line"),
    (b"[" * 50000 + b"\n", "not JSON"),
], ids=["text", "broken", "not-utf8", "array", "string", "empty", "unknown", "not-a-name", "extra-field",
        "missing-q", "move-extra", "missing-trajectory", "nan", "infinity", "twice", "two-lines", "deep"])
def test_a_malformed_request_is_refused_in_one_line_and_nothing_is_posted(rig, data, expected):
    r = rig()
    refused(exchange(r.path, data), expected)
    assert r.loop.mailbox.posted == 0
    assert r.send({"command": "status"})["ok"]     # and the server goes on


def test_a_request_over_the_limit_is_refused_without_reading_it_all(rig):
    r = rig()
    line = json.dumps({"command": "play", "trajectory": "#" * MAX_REQUEST}).encode() + b"\n"
    refused(exchange(r.path, line), f"over {MAX_REQUEST} bytes")
    assert r.loop.mailbox.posted == 0


def test_a_request_of_exactly_the_limit_is_read(rig):
    r = rig()
    head = b'{"command": "hold"}'
    reply = exchange(r.path, head + b" " * (MAX_REQUEST - len(head) - 1) + b"\n")
    assert reply["ok"], reply


def test_a_request_without_a_newline_is_taken_at_the_end_of_the_stream(rig):
    r = rig()
    with connect(r.path) as s:
        s.sendall(b'{"command": "hold"}')
        s.shutdown(socket.SHUT_WR)
        assert json.loads(read_reply(s))["ok"]


@pytest.mark.parametrize("q, expected", [
    ([0.1], "move: 1 angles, the robot has 2 joints"),
    ([0.1, 0.2, 0.3], "move: 3 angles, the robot has 2 joints"),
    ([0.1, 3.5], "joint 2: 3.5 rad above q_max 2.5"),
    ([-3.0, 0.0], "joint 1: -3.0 rad below q_min -2.9"),
    ([0.1, "0.2"], "joint 2: '0.2' is not a finite number"),
    ([True, 0.2], "joint 1: True is not a finite number"),
    ([0.1, None], "joint 2: None is not a finite number"),
    ([10 ** 400, 0.0], "joint 1:"),
    ("0.1 0.2", "q must be a list"),
], ids=["too-few", "too-many", "above", "below", "string", "bool", "null", "huge-int", "not-a-list"])
def test_a_move_outside_the_limits_or_of_the_wrong_shape_is_refused(rig, q, expected):
    r = rig()
    refused(r.send({"command": "move", "q": q}), expected)
    assert r.loop.mailbox.posted == 0


def test_a_move_beyond_max_angle_is_refused_where_a_joint_has_no_limit(rig):
    robot = arm_a_robot()
    r = rig(robot=dataclasses.replace(robot, links=tuple(dataclasses.replace(lk, q_min=None, q_max=None)
                                                         for lk in robot.links)))     # no joint limits
    refused(r.send({"command": "move", "q": [0.0, 1e6]}), "joint 2: 1000000.0 rad above q_max 100.0")


@pytest.mark.parametrize("text, expected", [
    ("type: setpoint\nq: [0.5, -0.5, 0.1]\n", "trajectory.q: 3 entries, the robot has 2 joints"),
    ("type: paper\njoints:\n  - {b: 0.1, c: 0.1, d: -2.0, omega: 1.0}\n",
     "trajectory.joints: 1 entries, the robot has 2 joints"),
    (TABLE, "mine.yaml:5: trajectory.file: the daemon reads no file an operator names"),
    ("type: setpoint\nq: [0.5, x]\n", "mine.yaml:2: trajectory.q[1]: expected a number"),
    ("type: spiral\n", "unknown trajectory type 'spiral'"),
    ("type: setpoint\nq: [0.5, -0.5\n", "mine.yaml:3: invalid YAML"),
    ("", "config file is empty"),
    ("type: setpoint\nq: [0.5, -0.5]\nspeed: 3\n", "trajectory.speed"),
    ("a: &a [*a]\n", "mine.yaml"),
], ids=["setpoint-3-joints", "paper-1-joint", "table-file", "bad-value", "unknown-type", "bad-yaml", "empty",
        "unknown-key", "recursive-alias"])
def test_a_trajectory_that_does_not_fit_is_refused_with_its_file_line_and_key(rig, text, expected):
    r = rig()
    refused(r.send({"command": "play", "trajectory": text, "name": "/home/op/mine.yaml"}), expected)
    assert r.loop.mailbox.posted == 0


def test_a_trajectory_that_is_not_text_is_refused(rig):
    refused(rig().send({"command": "play", "trajectory": {"type": "setpoint"}}), "YAML text")


# ====================================================================== the loop's side: busy, late
def test_a_command_while_the_last_is_not_taken_is_busy_and_a_late_one_is_withdrawn(rig):
    r = rig()
    r.loop.gate.clear()                            # the loop takes nothing
    first: list[dict] = []
    waiting = threading.Thread(target=lambda: first.append(r.send({"command": "start"})))
    waiting.start()
    assert wait_for(lambda: r.loop.mailbox.posted == 1, DEADLINE)
    refused(r.send({"command": "stop"}), "busy: the last command is not taken yet")
    waiting.join(DEADLINE)
    refused(first[0], "the loop did not take the command within 1 s (withdrawn)")
    assert r.loop.mailbox.kind == 0                # withdrawn: what the loop finds is no command
    r.loop.gate.set()                              # the loop looks again: it finds nothing to do
    assert wait_for(lambda: r.loop.mailbox.taken == 1, DEADLINE)
    assert r.loop.taken == [] and r.loop.state == HOLD
    assert r.send({"command": "hold"})["ok"]       # the slot is free again
    assert not any("carried out" in line for line in r.logged)


def test_a_withdrawn_command_the_loop_had_read_already_is_logged_when_it_is_carried_out(rig):
    """The race the server chose (module docstring): the loop read the kind, then took longer
    than the deadline to act (enabling the drives); its answer is logged when it comes."""
    r = rig()
    r.loop.slow = 1.5
    refused(r.send({"command": "start"}), "withdrawn")
    assert wait_for(lambda: any("carried out after all" in line for line in r.logged), DEADLINE), r.logged
    [line] = [line for line in r.logged if "carried out" in line]
    assert "command start" in line and "accepted" in line
    assert r.loop.state == APPROACH


# ====================================================================== clients that misbehave
def test_clients_that_never_send_or_never_read_do_not_delay_another_clients_answer(rig):
    """With a read deadline of 20 s, a server that waited for any of the idle clients would answer
    after 20 s; the answer must come well before (10 s, generous for a loaded machine)."""
    r = rig(read_deadline=20.0)
    idle = [connect(r.path) for _ in range(MAX_CLIENTS - 3)]
    idle[0].sendall(b'{"command": "ho')            # half a request, never finished
    deaf = connect(r.path)
    deaf.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    deaf.sendall(b'{"command": "status"}\n')       # and never read
    try:
        assert wait_for(lambda: len(r.server.clients) == MAX_CLIENTS - 3, DEADLINE)
        started = time.monotonic()
        assert r.send({"command": "hold"}, timeout=10.0)["ok"]
        assert time.monotonic() - started < 10.0
    finally:
        for s in idle + [deaf]:
            s.close()


def test_a_client_that_sends_nothing_is_dropped_after_its_read_deadline(rig):
    r = rig(read_deadline=0.3)
    with connect(r.path) as s:
        reply = json.loads(read_reply(s))          # comes after 0.3 s, without our sending anything
    refused(reply, "no complete request line within 0.3 s")
    assert wait_for(lambda: r.server.dropped == 1, DEADLINE) and r.server.clients == {}


def test_a_client_gone_before_its_reply_is_dropped_and_the_next_one_served(rig):
    r = rig()
    r.loop.slow = 0.2                              # the reply comes after the client has gone
    with connect(r.path) as s:
        s.sendall(b'{"command": "hold"}\n')
    assert wait_for(lambda: r.server.dropped == 1, DEADLINE)
    assert r.send({"command": "status"})["ok"]


def test_connections_beyond_the_limit_are_refused_at_once(rig):
    r = rig(read_deadline=30.0)
    idle = [connect(r.path) for _ in range(MAX_CLIENTS)]
    try:
        assert wait_for(lambda: len(r.server.clients) == MAX_CLIENTS, DEADLINE)
        refused(r.send({"command": "hold"}), f"busy: {MAX_CLIENTS} connections are open")
        assert r.loop.mailbox.posted == 0
    finally:
        for s in idle:
            s.close()
    assert wait_for(lambda: r.server.clients == {}, DEADLINE)
    assert r.send({"command": "hold"})["ok"]


def test_a_flood_of_connections_is_answered_or_refused_and_the_server_goes_on(rig):
    r = rig()
    outcomes: list = []

    def client():
        try:
            outcomes.append(r.send({"command": "status"})["ok"])
        except RtctlError as exc:
            outcomes.append(str(exc))
    clients = [threading.Thread(target=client) for _ in range(40)]
    for c in clients:
        c.start()
    for c in clients:
        c.join(DEADLINE)
    assert len(outcomes) == 40
    # each one answered, refused (busy) or told in one line that the daemon did not take it in time
    assert all(isinstance(o, bool) or ("\n" not in o and str(r.path) in o) for o in outcomes), outcomes
    assert outcomes.count(True) >= 1
    assert r.send({"command": "hold"})["ok"]


# ====================================================================== in the supervisor
class SupervisedLoop(StandInLoop):
    """The stand-in with what the supervisor and the status snapshot read of a loop."""

    def __init__(self):
        super().__init__()
        self.watchdogs = SimpleNamespace(overruns=0)
        self.meas = Measurement(2)
        self.ref = np.zeros((2, REF_WIDTH))
        self.driver = SimpleNamespace(applied=np.zeros(2))
        self.timing = TickTiming()
        self.action, self.faults = None, []


def test_the_supervisor_answers_a_command_between_its_polls_and_stops_at_once(tmp_path):
    """Polls 30 s apart: an answer within 10 s came from waiting on the socket, not from a poll."""
    loop = SupervisedLoop()
    path = tmp_path / "control.sock"
    supervisor = Supervisor(loop, Notifier(None), lambda line: None, str(tmp_path / "status.sock"), interval=30.0,
                            command_path=str(path), robot=ROBOT, period=PERIOD)
    supervisor.start()
    try:
        started = time.monotonic()
        assert send_command(str(path), {"command": "move", "q": [0.2, 0.1]}, 10.0)["ok"]
        reply = send_command(str(path), {"command": "status"}, 10.0)
        assert time.monotonic() - started < 10.0
        assert reply["status"]["state"] == "approach" and reply["status"]["commands"]["answered"] >= 1
    finally:
        started = time.monotonic()
        supervisor.stop()
        loop.close()
    assert time.monotonic() - started < 10.0       # interrupted, not left to its 30 s wait
    assert list(tmp_path.iterdir()) == []


def test_a_supervisor_whose_command_path_is_refused_leaves_no_status_socket(tmp_path):
    (tmp_path / "control.sock").mkdir()
    with pytest.raises(ConfigError, match="commands.socket .*a directory is there"):
        Supervisor(SupervisedLoop(), Notifier(None), print, str(tmp_path / "status.sock"),
                   command_path=str(tmp_path / "control.sock"), robot=ROBOT, period=PERIOD)
    assert [p.name for p in tmp_path.iterdir()] == ["control.sock"]


# ====================================================================== the client and rtctl ctl
def ctl(*args: str, timeout: float = DEADLINE) -> subprocess.CompletedProcess:
    return subprocess.run([*RTCTL, "ctl", *args], capture_output=True, text=True, check=False, timeout=timeout)


def test_rtctl_ctl_prints_the_answer_and_exits_0(rig):
    r = rig()
    done = ctl("--socket", str(r.path), "move", "0.5", "-0.3")
    assert done.returncode == 0, done.stderr
    assert done.stdout == "accepted (state approach)\n"
    assert r.loop.taken[0][1].tolist() == [0.5, -0.3]


def test_rtctl_ctl_play_sends_the_files_text(rig, tmp_path):
    r = rig()
    done = ctl("--socket", str(r.path), "play", str(CONFIG / "trajectories" / "setpoint.yaml"))
    assert done.returncode == 0, done.stderr
    assert r.loop.taken[0][2].cfg.q == (0.5, -0.5)
    (tmp_path / "three.yaml").write_text("type: setpoint\nq: [1, 2, 3]\n")
    done = ctl("--socket", str(r.path), "play", str(tmp_path / "three.yaml"))
    assert done.returncode == 4
    assert done.stderr == "rtctl: refused: trajectory.q: 3 entries, the robot has 2 joints (state approach)\n"


def test_rtctl_ctl_exits_4_with_one_line_when_the_daemon_refuses(rig):
    r = rig()
    done = ctl("--socket", str(r.path), "move", "0.5", "3.0")
    assert done.returncode == 4 and done.stdout == ""
    assert done.stderr == "rtctl: refused: joint 2: 3.0 rad above q_max 2.5 (state hold)\n"


def test_rtctl_ctl_status_prints_like_rtctl_status_without_loading_numba(rig):
    r = rig()
    code = ("import sys; from rtctl.cli import main; rc = main(sys.argv[1:]); "
            "print('numba loaded' if 'numba' in sys.modules else 'no numba'); sys.exit(rc)")
    done = subprocess.run([sys.executable, "-c", code, "ctl", "--socket", str(r.path), "status"],
                          capture_output=True, text=True, check=False, timeout=DEADLINE)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("state hold, tick ")
    assert lines[1:-1] == format_status(snapshot_of(r.loop)).splitlines()[1:]
    assert lines[-1] == "no numba"
    done = ctl("--socket", str(r.path), "status", "--json")
    assert done.returncode == 0 and json.loads(done.stdout)["state"] == "hold"


@pytest.mark.parametrize("args, expected", [
    (["arm"], "needs NAME COMMAND"),
    (["--socket", "/nonexistent/control.sock", "hold"], "no command socket"),
    (["no/such/name", "hold"], "not a systemd instance name"),
    (["--socket", "/tmp/x.sock", "fly"], "unknown command 'fly'"),
    (["--socket", "/tmp/x.sock", "move"], "move needs one angle per joint"),
    (["--socket", "/tmp/x.sock", "move", "0.1", "x"], "joint 2: 'x' is not a finite number"),
    (["--socket", "/tmp/x.sock", "move", "0.1", "nan"], "joint 2: 'nan' is not a finite number"),
    (["--socket", "/tmp/x.sock", "hold", "now"], "hold takes no arguments"),
    (["--socket", "/tmp/x.sock", "play"], "play needs one trajectory file"),
    (["--socket", "/tmp/x.sock", "play", "/nonexistent.yaml"], "/nonexistent.yaml: cannot read"),
    (["--socket", "/tmp/x.sock", "play", "/tmp"], "/tmp: not a regular file"),
    (["--socket", "/tmp/x.sock", "hold", "--json"], "--json is for the status command"),
    (["--socket", "/tmp/x.sock", "hold", "--timeout", "0"], "positive number of seconds"),
], ids=["no-command", "no-socket", "bad-name", "unknown", "move-nothing", "move-text", "move-nan", "extra-arg",
        "play-nothing", "play-missing", "play-folder", "json", "timeout"])
def test_rtctl_ctl_exits_2_with_one_line_for_what_the_client_refuses(args, expected):
    done = ctl(*args)
    assert done.returncode == 2, done.stderr
    [line] = done.stderr.strip().splitlines()
    assert line.startswith("rtctl: error: ") and expected in line, line


def test_a_trajectory_file_too_large_for_a_request_is_refused_by_the_client(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("#" * MAX_REQUEST)
    with pytest.raises(RtctlError, match="at most"):
        build_request("play", [str(big)])


def test_rtctl_ctl_gives_up_within_its_timeout_on_a_daemon_whose_loop_never_answers(rig):
    r = rig(answer_deadline=30.0)
    r.loop.gate.clear()
    started = time.monotonic()
    done = ctl("--socket", str(r.path), "hold", "--timeout", "0.5")
    assert done.returncode == 2 and "no complete command reply within 0.5 s" in done.stderr
    assert time.monotonic() - started < DEADLINE


def test_rtctl_ctl_help_has_examples_and_the_exit_codes():
    done = subprocess.run([*RTCTL, "ctl", "--help"], capture_output=True, text=True, check=False, timeout=DEADLINE)
    assert done.returncode == 0
    text = done.stdout
    assert "`" not in text and "\nexamples:\n  rtctl ctl " in text
    assert "4 refused by the daemon" in " ".join(text.split())


# ====================================================================== rtctl status --watch
def watch(path: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([*RTCTL, "status", "--socket", str(path), "--watch", "--interval", "0.1", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_status_watch_refreshes_until_ctrl_c_and_exits_0(tmp_path):
    path = tmp_path / "status.sock"
    snap = {"state": "hold", "ticks": 7, "uptime_s": 1.0, "fault": None, "overruns": 0, "timing": {},
            "joints": [{"q_ref": 0.0, "q": 0.0, "error": 0.0, "tau": 0.0}]}
    with StatusServer(str(path)) as server:
        stop = threading.Event()

        def serve():
            while not stop.is_set():
                server.serve(lambda: snap)
                time.sleep(0.01)
        serving = threading.Thread(target=serve, daemon=True)
        serving.start()
        proc = watch(path)
        try:
            assert wait_for(lambda: server.answered >= 4, DEADLINE)    # so 3 replies were printed
        finally:
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=DEADLINE)
            stop.set()
            serving.join(DEADLINE)
    assert proc.returncode == 0, err
    frames = [line for line in out.splitlines() if line.startswith("state hold, tick 7")]
    assert len(frames) >= 3 and "\x1b" not in out          # not a terminal: no screen clearing


def test_status_watch_prints_a_failed_query_and_keeps_trying(tmp_path):
    path = tmp_path / "status.sock"
    proc = watch(path)
    try:
        time.sleep(1.0)
        assert proc.poll() is None                          # still watching
        with StatusServer(str(path)) as server:            # the daemon comes up: the watch sees it
            snap = {"state": "run", "ticks": 3, "uptime_s": 0.1, "fault": None, "overruns": 0, "timing": {},
                    "joints": []}
            # a second query comes only once the first reply was printed
            assert wait_for(lambda: server.serve(lambda: snap) > 0 and server.answered >= 2, DEADLINE)
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=DEADLINE)
    assert proc.returncode == 0, err
    errors = err.strip().splitlines()
    assert len(errors) >= 2 and all(e.startswith("rtctl: error: ") and "no status socket" in e for e in errors)
    assert "state run, tick 3" in out


def test_status_watch_refuses_an_interval_below_a_tenth_of_a_second(tmp_path):
    done = subprocess.run([*RTCTL, "status", "--socket", str(tmp_path / "s"), "--watch", "--interval", "0"],
                          capture_output=True, text=True, check=False, timeout=DEADLINE)
    assert done.returncode == 2 and "--interval must be at least 0.1 s" in done.stderr


# ====================================================================== end to end: a real daemon


def wait_for_state(status: Path, proc: subprocess.Popen, *states: str, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1]
        try:
            snap = query(str(status))
            if snap["state"] in states and snap["ticks"] > 0:
                return snap
        except RtctlError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"not in {states} within {timeout} s")


@pytest.fixture
def daemon(tmp_path):
    status, control = tmp_path / "status.sock", tmp_path / "control.sock"
    proc = subprocess.Popen([*RTCTL, "run", str(CONFIG / "default.yaml"), "--realtime", "--duration", "inf",
                             "--set", f"status.socket={status}", "--set", f"commands.socket={control}",
                             "--set", "motion.start=hold", "--set", "realtime.mlockall=false",
                             "--set", "watchdogs.overrun_threshold=100000",
                             "--set", "watchdogs.max_command_gap=.inf"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_state(status, proc, "hold")
        yield SimpleNamespace(proc=proc, status=status, control=control)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=DEADLINE)


def test_a_real_daemon_takes_every_command_in_turn(daemon):
    socket_ = str(daemon.control)
    done = ctl("--socket", socket_, "move", "0.3", "-0.2")
    assert done.returncode == 0 and done.stdout.startswith("accepted"), done.stderr
    snap = wait_for_state(daemon.status, daemon.proc, "hold")
    assert [round(j["q_ref"], 3) for j in snap["joints"]] == [0.3, -0.2]
    assert ctl("--socket", socket_, "start").returncode == 0
    wait_for_state(daemon.status, daemon.proc, "run")
    assert ctl("--socket", socket_, "hold").returncode == 0
    assert ctl("--socket", socket_, "stop").returncode == 0
    wait_for_state(daemon.status, daemon.proc, "stopped")
    done = ctl("--socket", socket_, "reset")
    assert done.returncode == 4 and "refused in this state" in done.stderr
    assert ctl("--socket", socket_, "play", str(CONFIG / "trajectories" / "setpoint.yaml")).returncode == 0
    done = ctl("--socket", socket_, "status", "--json")
    assert done.returncode == 0 and json.loads(done.stdout)["state"] in ("approach", "run", "hold")


def test_a_real_daemon_refuses_a_bad_command_and_keeps_doing_what_it_did(daemon):
    before = query(str(daemon.status))
    for args in (["move", "0.3"], ["move", "0.3", "1e6"], ["reset"]):
        done = ctl("--socket", str(daemon.control), *args)
        assert done.returncode == 4 and len(done.stderr.splitlines()) == 1, done.stderr
    refused(exchange(daemon.control, b"{not json\n"), "not JSON")
    after = query(str(daemon.status))
    assert after["state"] == before["state"] == "hold" and after["ticks"] > before["ticks"]
    assert all(math.isclose(a["q_ref"], b["q_ref"]) for a, b in zip(after["joints"], before["joints"]))
