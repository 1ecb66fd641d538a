"""The status socket (rtctl.runtime.status): safe to create, safe to serve, safe to query.

Everything is real: Unix sockets in tmp_path, threads that connect, serve or misbehave, and
``rtctl status`` as a subprocess.  The servers are driven by calling ``StatusServer.serve``
directly, with a fixed snapshot (what the supervisor would read from a loop), so that each test
controls how many polls happen.  No test asserts a timing: every wait has a generous deadline,
and "bounded" means the command ends before its deadline with one line and exit 2.
"""
from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime.status import MAX_REPLY, PER_POLL, StatusServer, encode, format_status, query

from support import RTCTL

DEADLINE = 60.0      # s: the longest any command or wait may take before the test fails

SNAPSHOT = {"state": "running", "ticks": 1234, "uptime_s": 3.1, "fault": None, "overruns": 0,
            "timing": {"compute_us": {"p50": 40.0, "p99": 90.0, "p99.9": 120.0, "max": 300.0, "n": 1234}},
            "joints": [{"q_ref": 0.5, "q": 0.49, "error": 0.01, "tau": 1.5},
                       {"q_ref": -0.2, "q": -0.2, "error": 0.0, "tau": -0.3}]}


class Snapshots:
    """The supervisor's ``make_snapshot``: counts how often a snapshot is built."""

    def __init__(self, snap: dict = SNAPSHOT):
        self.snap, self.built = snap, 0

    def __call__(self) -> dict:
        self.built += 1
        return self.snap


def stale_socket(path: Path) -> None:
    """A socket file nobody listens on: what a daemon killed with SIGKILL leaves."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.bind(str(path))


def connect(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(DEADLINE)
    s.connect(str(path))
    return s


def read_all(s: socket.socket) -> bytes:
    data = b""
    while chunk := s.recv(65536):
        data += chunk
    return data


def refused(path, *expected: str) -> str:
    with pytest.raises(ConfigError) as info:
        StatusServer(str(path))
    message = str(info.value)
    assert "\n" not in message and "status.socket" in message
    for text in expected:
        assert text in message, message
    return message


def serve_in_thread(server: StatusServer, snapshots, stop: threading.Event) -> threading.Thread:
    """The supervisor's loop in miniature: serve, then a short pause, until stopped."""
    def run():
        while not stop.is_set():
            server.serve(snapshots)
            time.sleep(0.01)
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


# ====================================================================== creating the socket
def test_a_regular_file_at_the_path_is_refused_and_left_as_it_was(tmp_path):
    path = tmp_path / "status.sock"
    path.write_text("someone's data")
    refused(path, str(path), "a regular file is there")
    assert path.read_text() == "someone's data"


def test_a_directory_at_the_path_is_refused_and_left_as_it_was(tmp_path):
    path = tmp_path / "status.sock"
    path.mkdir()
    (path / "inside").write_text("x")
    refused(path, str(path), "a directory is there")
    assert (path / "inside").read_text() == "x"


def test_a_symlink_at_the_path_is_refused_even_to_a_stale_socket(tmp_path):
    target = tmp_path / "elsewhere.sock"
    stale_socket(target)
    path = tmp_path / "status.sock"
    path.symlink_to(target)
    refused(path, str(path), "a symbolic link", str(target))
    assert path.is_symlink() and stat.S_ISSOCK(target.lstat().st_mode)


def test_a_live_socket_of_another_program_is_refused_and_still_answers(tmp_path):
    path = tmp_path / "status.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as other:
        other.bind(str(path))
        other.listen(8)
        refused(path, str(path), "answers on this socket")
        with connect(path):                                # still reachable at its path
            conn, _ = other.accept()
            conn.close()


def test_a_second_status_server_on_the_same_path_is_refused_and_the_first_still_answers(tmp_path):
    path = tmp_path / "status.sock"
    with StatusServer(str(path)) as first:
        refused(path, "answers on this socket")
        stop = threading.Event()
        thread = serve_in_thread(first, Snapshots(), stop)
        try:
            assert query(str(path), timeout=DEADLINE)["ticks"] == SNAPSHOT["ticks"]
        finally:
            stop.set()
            thread.join(DEADLINE)


@pytest.mark.parametrize("name", ["\0rtctl-status", "@rtctl-status"])
def test_an_abstract_socket_name_is_refused_and_nothing_is_made(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)                 # "@rtctl-status" would otherwise be a file made here
    with pytest.raises(ConfigError, match="abstract socket name"):
        StatusServer(name)
    assert list(tmp_path.iterdir()) == []


def test_a_stale_socket_is_replaced_by_one_that_answers(tmp_path):
    path = tmp_path / "status.sock"
    stale_socket(path)
    with StatusServer(str(path)) as server, connect(path) as client:
        assert server.serve(Snapshots()) == 1
        assert json.loads(read_all(client)) == SNAPSHOT


def test_the_socket_is_mode_0660_for_the_process_group_and_no_temporary_name_is_left(tmp_path):
    path = tmp_path / "status.sock"
    with StatusServer(str(path)):
        st = path.lstat()
        assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o660
        assert st.st_uid == os.geteuid() and st.st_gid == os.getegid()
        assert [p.name for p in tmp_path.iterdir()] == ["status.sock"]


def test_close_removes_the_socket_but_not_a_file_that_took_its_place(tmp_path):
    path = tmp_path / "status.sock"
    server = StatusServer(str(path))
    server.close()
    assert not path.exists()
    server = StatusServer(str(path))
    path.unlink()
    path.write_text("not the server's")              # someone else's file at the path since
    server.close()
    assert path.read_text() == "not the server's"


def test_servers_made_at_once_on_one_stale_path_leave_exactly_one_that_answers(tmp_path):
    path = tmp_path / "status.sock"
    stale_socket(path)
    start = threading.Barrier(6)
    made, errors = [], []

    def make():
        start.wait()
        try:
            made.append(StatusServer(str(path)))
        except ConfigError as exc:
            errors.append(str(exc))

    threads = [threading.Thread(target=make) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(DEADLINE)
    try:
        assert len(made) == 1 and len(errors) == 5, errors
        with connect(path) as client:            # queued behind the losers' probes, which are dropped
            assert sum(made[0].serve(Snapshots()) for _ in range(3)) == 1
            assert json.loads(read_all(client)) == SNAPSHOT
        assert [p.name for p in tmp_path.iterdir()] == ["status.sock"]
    finally:
        for server in made:
            server.close()


def test_a_daemon_whose_status_path_holds_a_file_exits_2_with_one_line_and_keeps_the_file(tmp_path):
    path = tmp_path / "status.sock"
    path.write_text("keep me")
    result = subprocess.run([*RTCTL, "run", "--realtime", "--duration", "0.1", "--set", "driver.backend=analytic",
                             "--set", f"status.socket={path}", "--set", "realtime.mlockall=false"],
                            capture_output=True, text=True, timeout=DEADLINE * 3)
    assert result.returncode == 2, result.stderr
    [line] = result.stderr.strip().splitlines()
    assert line.startswith("rtctl: error: status.socket") and "a regular file is there" in line
    assert path.read_text() == "keep me"


# ====================================================================== serving
def test_a_poll_answers_at_most_its_budget_and_builds_one_snapshot_for_all(tmp_path):
    path = tmp_path / "status.sock"
    with StatusServer(str(path)) as server:
        clients = [connect(path) for _ in range(2 * PER_POLL + 2)]
        snapshots = Snapshots()
        answered = [server.serve(snapshots) for _ in range(4)]
        assert answered == [PER_POLL, PER_POLL, 2, 0]
        assert snapshots.built == 3                        # one per poll that had clients
        for c in clients:
            with c:
                assert read_all(c) == encode(SNAPSHOT)


def test_no_snapshot_is_built_when_nobody_is_waiting(tmp_path):
    with StatusServer(str(tmp_path / "status.sock")) as server:
        snapshots = Snapshots()
        assert server.serve(snapshots) == 0 and snapshots.built == 0


def test_a_client_gone_before_its_reply_is_dropped_and_the_next_one_served(tmp_path):
    path = tmp_path / "status.sock"
    with StatusServer(str(path)) as server:
        connect(path).close()
        with connect(path) as patient:
            assert server.serve(Snapshots()) == 1
            assert server.dropped == 1
            assert json.loads(read_all(patient)) == SNAPSHOT


def test_a_reply_the_client_cannot_take_at_once_is_dropped_without_waiting(tmp_path):
    """A snapshot far larger than the socket buffer and a client that never reads: the one send
    cannot complete, and serve returns instead of waiting for the client."""
    path = tmp_path / "status.sock"
    huge = dict(SNAPSHOT, padding="x" * (4 << 20))
    with StatusServer(str(path)) as server, connect(path):
        result = []
        thread = threading.Thread(target=lambda: result.append(server.serve(Snapshots(huge))), daemon=True)
        thread.start()
        thread.join(DEADLINE)
        assert not thread.is_alive(), "serve waited for a client that does not read"
        assert result == [0] and server.dropped == 1


def test_more_clients_than_the_backlog_are_all_answered_or_refused_in_one_line(tmp_path):
    path = tmp_path / "status.sock"
    outcomes = []

    def client():
        try:
            outcomes.append(query(str(path), timeout=DEADLINE)["ticks"])
        except RtctlError as exc:
            outcomes.append(str(exc))

    with StatusServer(str(path)) as server:
        stop = threading.Event()
        serving = serve_in_thread(server, Snapshots(), stop)
        clients = [threading.Thread(target=client) for _ in range(40)]
        try:
            for c in clients:
                c.start()
            for c in clients:
                c.join(DEADLINE * 2)
        finally:
            stop.set()
            serving.join(DEADLINE)
    assert len(outcomes) == 40
    errors = [o for o in outcomes if not isinstance(o, int)]
    assert all("\n" not in e and str(path) in e for e in errors), errors
    assert outcomes.count(SNAPSHOT["ticks"]) == server.answered == 40 - len(errors)


# ====================================================================== querying: rtctl status
class Misbehaving:
    """A server on a Unix socket in tmp_path that accepts and runs ``behave(conn)`` per client
    in a thread; ``behave=None`` listens and never accepts."""

    def __init__(self, path: Path, behave):
        self.path, self.behave = path, behave
        self.stop = threading.Event()
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(str(path))
        self.sock.listen(8)
        self.sock.settimeout(0.1)
        self.thread = threading.Thread(target=self._run, daemon=True)
        if behave is not None:
            self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            threading.Thread(target=self._handle, args=(conn,), daemon=True).start()

    def _handle(self, conn):
        with conn:
            try:
                self.behave(conn, self.stop)
            except OSError:
                pass                                   # the client gave up: what it should do

    def close(self):
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(DEADLINE)
        self.sock.close()


def not_json(conn, stop):
    conn.sendall(b"<html>hello</html>\n")


def a_byte_a_second(conn, stop):
    for byte in encode(SNAPSHOT):
        if stop.wait(1.0):
            return
        conn.sendall(bytes([byte]))


def never_answers(conn, stop):
    stop.wait(DEADLINE)


def closes_at_once(conn, stop):
    pass


def huge_reply(conn, stop):
    block = b"[" * 65536
    while not stop.is_set():
        conn.sendall(block)


def json_but_no_status(conn, stop):
    conn.sendall(b'{"hello": "world"}\n')


def status_with_broken_parts(conn, stop):
    conn.sendall(json.dumps(dict(SNAPSHOT, timing={"compute_us": 3}, joints="none")).encode() + b"\n")


@pytest.mark.parametrize("behave, expected", [
    (not_json, "not JSON"),
    (a_byte_a_second, "no complete status reply within 2 s"),
    (never_answers, "no complete status reply within 2 s"),
    (None, "no complete status reply within 2 s"),             # listens, never accepts
    (closes_at_once, "closed the connection without a reply"),
    (huge_reply, f"over {MAX_REPLY} bytes"),
    (json_but_no_status, "not a status reply"),
    (status_with_broken_parts, "not a status reply"),
], ids=["not-json", "a-byte-a-second", "never-answers", "never-accepts", "closes-at-once", "huge-reply",
        "json-but-no-status", "broken-parts"])
def test_rtctl_status_against_a_misbehaving_server_exits_2_with_one_line(tmp_path, behave, expected):
    path = tmp_path / "s.sock"
    server = Misbehaving(path, behave)
    try:
        result = subprocess.run([*RTCTL, "status", "--socket", str(path)], capture_output=True, text=True,
                                timeout=DEADLINE)
    finally:
        server.close()
    assert result.returncode == 2, result.stderr
    [line] = result.stderr.strip().splitlines()
    assert line.startswith("rtctl: error: ") and expected in line, line
    assert result.stdout == ""


def test_rtctl_status_prints_a_served_snapshot_without_loading_numba(tmp_path):
    """The command as a user runs it, in a Python that reports what it imported."""
    path = tmp_path / "status.sock"
    code = ("import sys; from rtctl.cli import main; rc = main(sys.argv[1:]); "
            "print('numba loaded' if 'numba' in sys.modules else 'no numba'); sys.exit(rc)")
    with StatusServer(str(path)) as server:
        stop = threading.Event()
        thread = serve_in_thread(server, Snapshots(), stop)
        try:
            result = subprocess.run([sys.executable, "-c", code, "status", "--socket", str(path)], cwd=tmp_path,
                                    capture_output=True, text=True, timeout=DEADLINE)
        finally:
            stop.set()
            thread.join(DEADLINE)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[0].startswith("state running, tick 1234")
    assert result.stdout.splitlines()[-1] == "no numba"


def test_query_gives_up_within_its_timeout_on_a_server_that_never_answers(tmp_path):
    server = Misbehaving(tmp_path / "s.sock", never_answers)
    try:
        with pytest.raises(RtctlError, match="within 0.3 s"):
            query(str(tmp_path / "s.sock"), timeout=0.3)
    finally:
        server.close()


@pytest.mark.parametrize("timeout", [0, -1.0, float("inf"), float("nan")])
def test_a_timeout_that_is_not_a_positive_number_of_seconds_is_refused(tmp_path, timeout):
    with pytest.raises(RtctlError, match="positive number of seconds"):
        query(str(tmp_path / "s.sock"), timeout=timeout)


def test_a_stale_socket_is_reported_as_nothing_answering(tmp_path):
    stale_socket(tmp_path / "s.sock")
    with pytest.raises(RtctlError, match="nothing answers on this socket"):
        query(str(tmp_path / "s.sock"))


def test_a_null_number_in_the_snapshot_prints_as_nan():
    joints = [dict(SNAPSHOT["joints"][0], q=None, error=None)]
    text = format_status(dict(SNAPSHOT, joints=joints))
    assert "joint 1: q +nan rad, error +nan rad" in text

