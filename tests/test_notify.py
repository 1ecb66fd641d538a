"""The sd_notify protocol against a real Unix datagram socket bound by the test."""
from __future__ import annotations

import os
import socket
import uuid

import pytest

from rtctl.runtime.notify import STATUS_MAX_CHARS, Notifier, NotifyError


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def path_socket(tmp_path):
    """A bound datagram socket at a filesystem path: (receiver, NOTIFY_SOCKET value)."""
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(1.0)  # a missing datagram fails the test instead of hanging it
    yield sock, path
    sock.close()


@pytest.fixture
def abstract_socket():
    """A bound datagram socket with an abstract name: (receiver, '@name')."""
    name = f"rtctl-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(1.0)
    yield sock, "@" + name
    sock.close()


def _notifier(address: str, watchdog_usec: str | None = None, clock=None, **extra) -> Notifier:
    env = {"NOTIFY_SOCKET": address, **extra}
    if watchdog_usec is not None:
        env["WATCHDOG_USEC"] = watchdog_usec
    return Notifier.from_environment(env, pid=os.getpid(), clock=clock or FakeClock())


def _pending(sock: socket.socket) -> list[bytes]:
    """Every datagram waiting on ``sock``, without blocking."""
    out = []
    sock.setblocking(False)
    try:
        while True:
            out.append(sock.recv(4096))
    except BlockingIOError:
        return out
    finally:
        sock.settimeout(1.0)


def test_ready_is_one_datagram_ready_1(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        assert n.ready() is True
    assert sock.recv(4096) == b"READY=1"


def test_ready_with_status_shares_one_datagram(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        n.ready("running arm.yaml at 400 Hz")
    assert _pending(sock) == [b"READY=1\nSTATUS=running arm.yaml at 400 Hz"]


def test_status_is_sent_as_status_line(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        n.status("warming up: compiling kernels")
    assert sock.recv(4096) == b"STATUS=warming up: compiling kernels"


def test_status_with_newlines_becomes_one_line(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        n.status("fault: overrun\nat tick 812\r\n")
    assert sock.recv(4096) == b"STATUS=fault: overrun at tick 812"


def test_status_is_cut_to_its_maximum_length(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        n.status("x" * (STATUS_MAX_CHARS + 50))
    assert sock.recv(4096) == b"STATUS=" + b"x" * STATUS_MAX_CHARS


def test_status_is_utf8(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        n.status("tracking error 0.2°")
    assert sock.recv(4096) == "STATUS=tracking error 0.2°".encode("utf-8")


def test_stopping_is_stopping_1(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        n.stopping()
    assert sock.recv(4096) == b"STOPPING=1"


def test_stopping_with_status_shares_one_datagram(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        n.stopping("SIGTERM: SS1 ramp")
    assert sock.recv(4096) == b"STOPPING=1\nSTATUS=SIGTERM: SS1 ramp"


def test_ping_sends_watchdog_1(path_socket):
    sock, addr = path_socket
    with _notifier(addr, watchdog_usec="2000000") as n:
        assert n.ping() is True
    assert sock.recv(4096) == b"WATCHDOG=1"


def test_trigger_watchdog_sends_watchdog_trigger(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        n.trigger_watchdog()
    assert sock.recv(4096) == b"WATCHDOG=trigger"


def test_abstract_socket_name_with_at_sign_is_reached(abstract_socket):
    sock, addr = abstract_socket
    with _notifier(addr) as n:
        assert n.ready() is True
    assert sock.recv(4096) == b"READY=1"


def test_watchdog_interval_is_half_of_watchdog_usec(path_socket):
    _, addr = path_socket
    with _notifier(addr, watchdog_usec="2000000") as n:
        assert n.watchdog_interval == 1.0


def test_ping_is_sent_at_most_once_per_interval(path_socket):
    sock, addr = path_socket
    clock = FakeClock(100.0)
    with _notifier(addr, watchdog_usec="2000000", clock=clock) as n:
        sent = []
        for t in (100.0, 100.5, 100.999, 101.0, 101.2, 102.0):
            clock.t = t
            sent.append(n.ping())
    assert sent == [True, False, False, True, False, True]
    assert _pending(sock) == [b"WATCHDOG=1"] * 3


def test_watchdog_due_follows_the_injected_clock(path_socket):
    _, addr = path_socket
    clock = FakeClock(10.0)
    with _notifier(addr, watchdog_usec="500000", clock=clock) as n:
        assert n.watchdog_due()
        n.ping()
        clock.t = 10.2
        assert not n.watchdog_due()
        assert n.watchdog_due(now=10.25)


def test_watchdog_pid_of_another_process_means_no_pings(path_socket):
    sock, addr = path_socket
    with _notifier(addr, watchdog_usec="2000000", WATCHDOG_PID=str(os.getpid() + 1)) as n:
        assert n.watchdog_enabled is False
        assert n.ping() is False
    assert _pending(sock) == []


def test_watchdog_pid_of_this_process_allows_pings(path_socket):
    sock, addr = path_socket
    with _notifier(addr, watchdog_usec="2000000", WATCHDOG_PID=str(os.getpid())) as n:
        assert n.ping() is True
    assert sock.recv(4096) == b"WATCHDOG=1"


def test_no_watchdog_usec_means_no_pings(path_socket):
    sock, addr = path_socket
    with _notifier(addr) as n:
        assert n.watchdog_interval is None
        assert n.ping() is False
    assert _pending(sock) == []


def test_malformed_watchdog_usec_disables_only_the_watchdog(path_socket):
    sock, addr = path_socket
    with _notifier(addr, watchdog_usec="2s") as n:
        assert n.watchdog_enabled is False
        assert isinstance(n.last_error, NotifyError)
        assert n.ready() is True
    assert sock.recv(4096) == b"READY=1"


def test_unset_notify_socket_gives_a_no_op_notifier():
    n = Notifier.from_environment({"WATCHDOG_USEC": "2000000"}, pid=os.getpid())
    assert n.enabled is False
    assert [n.ready("x"), n.status("x"), n.ping(), n.stopping(), n.trigger_watchdog()] == [False] * 5
    assert n.errors == 0
    n.close()


def test_malformed_notify_socket_gives_a_disabled_notifier_with_the_error():
    n = Notifier.from_environment({"NOTIFY_SOCKET": "relative/path"}, pid=os.getpid())
    assert n.enabled is False
    assert n.errors == 1
    assert isinstance(n.last_error, NotifyError)


def test_constructor_rejects_a_malformed_address():
    with pytest.raises(NotifyError, match="NOTIFY_SOCKET"):
        Notifier("vsock:2:1234")


def test_vanished_socket_is_a_counted_error_not_an_exception(tmp_path):
    path = str(tmp_path / "gone")
    receiver = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    receiver.bind(path)
    n = _notifier(path, watchdog_usec="2000000")
    receiver.close()
    os.unlink(path)
    assert n.status("still here") is False
    assert n.ping() is False
    assert n.errors == 2
    assert isinstance(n.last_error, OSError)
    n.close()


def test_failed_ping_is_retried_on_the_next_call(tmp_path):
    path = str(tmp_path / "late")
    clock = FakeClock(5.0)
    n = _notifier(path, watchdog_usec="2000000", clock=clock)
    assert n.ping() is False  # nobody bound yet
    receiver = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    receiver.bind(path)
    try:
        assert n.ping() is True  # same instant: the failure did not count as a ping
        assert receiver.recv(4096) == b"WATCHDOG=1"
    finally:
        receiver.close()
        n.close()


def test_full_receive_queue_is_a_counted_error_not_a_block(path_socket):
    sock, addr = path_socket
    n = _notifier(addr)
    sent = [n.status("x" * 150) for _ in range(10_000)]  # nobody reads: the queue fills
    assert sent[0] is True and sent[-1] is False
    assert isinstance(n.last_error, BlockingIOError)
    assert n.errors == sent.count(False)
    n.close()


def test_close_is_safe_twice_and_later_sends_do_nothing(path_socket):
    sock, addr = path_socket
    n = _notifier(addr)
    n.close()
    n.close()
    assert n.ready() is False
    assert n.errors == 0
    assert _pending(sock) == []
