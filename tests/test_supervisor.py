"""The supervisor's systemd watchdog pings (rtctl.runtime.supervisor), heard on a real notify socket.

The rule under test: a ping while the loop's tick count advances, in every state (a daemon
holding, stopped, or in fault waiting for ``rtctl ctl reset`` is alive), and none while it
stalls.  Real: the :class:`Supervisor` thread, a :class:`Notifier` made by
``Notifier.from_environment`` and a Unix datagram socket bound by the test in systemd's place.

The loop is :class:`TickingLoop`, which stands in for rtctl.runtime.loop.Loop: the supervisor
reads nothing of a loop but its counters (ticks, state, fault, overruns), so the stand-in is a
thread that advances ``ticks`` at 100 Hz and, while the test holds its ``gate``, waits the way a
loop blocked in a driver's read would (its tick count stays put).  The state and the fault are
set by the test.  The supervisor's clock is ``time.monotonic``, counted, so that a test can wait
for the supervisor's next look at the loop instead of guessing how long it takes on a busy machine.

No test asserts a timing: pings are counted ("at least one while the loop ticks, none in the
0.5 s after it stalled"), and every wait has a generous deadline.
"""
from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from rtctl.runtime.notify import Notifier
from rtctl.runtime.states import FAULT, HOLD, RUN, STOPPED
from rtctl.runtime.supervisor import Supervisor
from rtctl.runtime.watchdogs import Fault

from support import wait_for

PERIOD = 0.01                # s: the stand-in loop's tick
WATCHDOG_USEC = 40_000       # $WATCHDOG_USEC: ping every 20 ms at most, so the supervisor polls every 10 ms
PING = b"WATCHDOG=1"
QUIET = 0.5                  # s listened to for pings that must not come
DEADLINE = 10.0              # s: the longest any wait may take before the test fails


class TickingLoop:
    """Stands in for the loop (module docstring): ``ticks`` advances every PERIOD while ``gate`` is
    set; ``held`` is set while a tick waits for the gate."""

    def __init__(self, state: int = RUN):
        self.ticks, self.state, self.fault = 0, state, None
        self.action, self.faults = None, []
        self.watchdogs = SimpleNamespace(overruns=0)
        self.gate, self.held, self.done = threading.Event(), threading.Event(), threading.Event()
        self.gate.set()
        self.thread = threading.Thread(target=self._run, name="test-loop", daemon=True)

    def _run(self) -> None:
        while not self.done.is_set():
            if not self.gate.is_set():
                self.held.set()
                self.gate.wait()
                self.held.clear()
            time.sleep(PERIOD)
            self.ticks += 1

    def close(self) -> None:
        self.done.set()
        self.gate.set()
        self.thread.join(DEADLINE)
        assert not self.thread.is_alive(), "the stand-in loop did not stop"


class Rig:
    """A ticking loop, its supervisor, and the systemd end of the notify socket."""

    def __init__(self, tmp_path: Path, state: int):
        self.loop = TickingLoop(state)
        path = str(tmp_path / "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.notifier = Notifier.from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": str(WATCHDOG_USEC)},
                                                  pid=os.getpid())
        self.polls = 0
        self.logged: list[str] = []
        self.supervisor = Supervisor(self.loop, self.notifier, self.logged.append, clock=self._clock)

    def _clock(self) -> float:
        self.polls += 1               # one call per poll (and one in the constructor)
        return time.monotonic()

    def start(self) -> Rig:
        self.supervisor.start()
        self.loop.thread.start()
        return self

    def close(self) -> None:
        self.loop.close()
        self.supervisor.stop()
        self.notifier.close()
        self.sock.close()

    # -- the systemd side -------------------------------------------------------------------
    def receive(self, timeout: float) -> bytes | None:
        self.sock.settimeout(max(timeout, 0.001))
        try:
            return self.sock.recv(4096)
        except TimeoutError:
            return None

    def wait_for_pings(self, n: int, timeout: float = DEADLINE) -> int:
        """Pings received until there are ``n`` or ``timeout`` passed; returns how many."""
        deadline, got = time.monotonic() + timeout, 0
        while got < n and time.monotonic() < deadline:
            got += self.receive(deadline - time.monotonic()) == PING
        return got

    def pings_within(self, seconds: float) -> int:
        end, got = time.monotonic() + seconds, 0
        while time.monotonic() < end:
            got += self.receive(end - time.monotonic()) == PING
        return got

    def drain(self) -> None:
        while self.receive(0.001) is not None:
            pass

    def after_next_poll(self) -> None:
        """Return once a poll that started after now has finished (the one after it has started)."""
        target = self.polls + 2
        assert wait_for(lambda: self.polls >= target, DEADLINE), "the supervisor stopped polling"

    def stall(self) -> int:
        """Hold the loop in its tick; return its tick count, which stays put from then on."""
        self.loop.gate.clear()
        assert self.loop.held.wait(DEADLINE), "the loop never came to its tick"
        ticks = self.loop.ticks
        self.after_next_poll()        # the last look at ticks that were still advancing may ping
        self.drain()
        return ticks


@pytest.fixture
def rig(tmp_path):
    made: list[Rig] = []

    def make(state: int = RUN) -> Rig:
        made.append(Rig(tmp_path, state).start())
        return made[-1]
    yield make
    for r in made:
        r.close()


def test_pings_flow_while_the_loop_ticks(rig):
    r = rig()
    # polled twice per ping interval: half of WATCHDOG_USEC / 2
    assert r.supervisor.interval == pytest.approx(WATCHDOG_USEC / 4e6)
    assert r.wait_for_pings(3) == 3
    ticks = r.loop.ticks
    assert wait_for(lambda: r.loop.ticks > ticks, DEADLINE)
    assert r.notifier.errors == 0


def test_pings_stop_while_the_loop_is_stalled(rig):
    r = rig()
    assert r.wait_for_pings(1) == 1
    ticks = r.stall()
    assert r.pings_within(QUIET) == 0
    assert r.loop.ticks == ticks                  # it was stalled all along


def test_pings_resume_when_a_stalled_loop_ticks_again(rig):
    """The supervisor pings "while the tick count advances": a stall is not latched, so a loop
    that comes back before systemd's WatchdogSec runs out is pinged for again."""
    r = rig()
    assert r.wait_for_pings(1) == 1
    ticks = r.stall()
    assert r.pings_within(QUIET) == 0
    r.loop.gate.set()
    assert r.wait_for_pings(1) == 1
    assert r.loop.ticks > ticks


@pytest.mark.parametrize("state", [HOLD, STOPPED, FAULT])
def test_pings_flow_in_every_state_while_the_loop_ticks(rig, state):
    """A daemon holding, stopped, or in fault waiting for a reset is alive: systemd must not kill it."""
    r = rig(state)
    if state == FAULT:
        r.loop.fault = Fault("overrun", 12, 0.12, "20 periods late in a row")
    assert r.wait_for_pings(3) == 3
    assert r.notifier.errors == 0


def test_pings_flow_on_after_a_fault_is_latched_and_stop_once_the_faulted_loop_stalls(rig):
    r = rig()
    assert r.wait_for_pings(1) == 1
    r.loop.state, r.loop.fault = FAULT, Fault("overrun", 40, 0.4, "a stall")
    r.after_next_poll()
    r.drain()
    assert r.wait_for_pings(2) == 2               # faulted, ticking: alive
    r.stall()
    assert r.pings_within(QUIET) == 0             # faulted and stalled: systemd acts
