"""The supervisor's systemd watchdog pings (rtctl.runtime.supervisor), heard on a real notify socket.

Everything is real: a :class:`Loop` on the real-time clock at 100 Hz (PID holding the analytic
arm at rest, in a thread of its own), the :class:`Supervisor` thread, a :class:`Notifier` made
by ``Notifier.from_environment`` and a Unix datagram socket bound by the test in systemd's place.
The only addition is in the driver: :class:`HeldPlant` is the analytic plant whose ``read`` waits
on a ``threading.Event`` while the test holds it, which stalls the loop the way a read blocked on
a bus would.  The supervisor's clock is ``time.monotonic``, counted, so that a test can wait for
the supervisor's next look at the loop instead of guessing how long it takes on a busy machine.

No test asserts a timing: pings are counted ("at least one while the loop ticks, none in the
0.5 s after it stalled"), and every wait has a generous deadline.
"""
from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import pytest

from rtctl.control import controller_class
from rtctl.drivers import driver_class
from rtctl.model.trajectory import build_trajectory
from rtctl.runtime.clock import RealtimeClock
from rtctl.runtime.config import load_run
from rtctl.runtime.loop import RUNNING, Loop
from rtctl.runtime.notify import Notifier
from rtctl.runtime.stats import TrackingStats
from rtctl.runtime.supervisor import Supervisor
from rtctl.runtime.watchdogs import Watchdogs

from support import CONFIG, wait_for

PERIOD = 0.01                # s: 100 Hz, so that a busy 2-core machine does not make the loop late
WATCHDOG_USEC = 40_000       # $WATCHDOG_USEC: ping every 20 ms at most, so the supervisor polls every 10 ms
PING = b"WATCHDOG=1"
QUIET = 0.5                  # s listened to for pings that must not come
DEADLINE = 10.0              # s: the longest any wait may take before the test fails

# The arm hangs at rest at q = 0 and the setpoint is q = 0: no torque, nothing moves, whatever the
# stalls do; only the loop's ticks matter here.  Overruns (a stall makes many) are counted, not
# faults, unless a test says otherwise.
CALM = [f"controller={CONFIG / 'controllers' / 'pid.yaml'}",
        f"trajectory={CONFIG / 'trajectories' / 'setpoint.yaml'}", "trajectory.q=[0.0, 0.0]",
        "driver.backend=analytic", "loop.clock=realtime", f"loop.period={PERIOD}", "loop.duration=.inf",
        "safe_stop.ramp_time=0.05", "watchdogs.max_consecutive_overruns=1000000",
        "watchdogs.overrun_threshold=1000000"]


class HeldPlant(driver_class("analytic")):
    """The analytic plant, whose ``read`` waits while ``gate`` is clear (a driver blocked in a read).
    ``held`` is set while a read is waiting."""

    def __init__(self, *args):
        super().__init__(*args)
        self.gate = threading.Event()
        self.gate.set()
        self.held = threading.Event()

    def _read(self, out):
        if not self.gate.is_set():
            self.held.set()
            self.gate.wait()
            self.held.clear()
        super()._read(out)


class Rig:
    """A running loop, its supervisor, and the systemd end of the notify socket."""

    def __init__(self, tmp_path: Path, *overrides: str):
        cfg = load_run(CONFIG / "default.yaml", [*CALM, *overrides])
        period, n = cfg.loop.period, cfg.robot.n_joints
        self.driver = HeldPlant(cfg.robot, period, cfg.driver.params)
        controller = controller_class(cfg.controller.name)(cfg.robot, cfg.controller.params, period)
        controller.warmup()
        watchdogs = Watchdogs(cfg.watchdogs, self.driver.torque_limit, period, cfg.robot.joint_limits())
        self.loop = Loop(self.driver, controller, build_trajectory(cfg.trajectory.params, n, period), watchdogs,
                         RealtimeClock(period), TrackingStats(self.driver.torque_limit, period, None),
                         ramp_ticks=int(round(cfg.safe_stop.ramp_time / period)),
                         fault_ramps=cfg.safe_stop.on_fault == "ss1")
        self.loop.warmup()
        path = str(tmp_path / "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.notifier = Notifier.from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": str(WATCHDOG_USEC)},
                                                  pid=os.getpid())
        self.polls = 0
        self.logged: list[str] = []
        self.supervisor = Supervisor(self.loop, self.notifier, self.logged.append, clock=self._clock)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="test-loop", daemon=True)

    def _clock(self) -> float:
        self.polls += 1               # one call per poll (and one in the constructor)
        return time.monotonic()

    def _run(self) -> None:
        try:
            self.loop.run(None)
        except BaseException as exc:  # noqa: BLE001 -- reported by close()
            self.error = exc

    def start(self) -> Rig:
        self.driver.open()
        self.driver.enable()
        self.supervisor.start()
        self.thread.start()
        return self

    def close(self) -> None:
        self.driver.gate.set()
        self.loop.request_stop()
        self.thread.join(timeout=DEADLINE)
        self.supervisor.stop()
        self.driver.close()
        self.notifier.close()
        self.sock.close()
        assert not self.thread.is_alive(), "the loop did not stop"
        assert self.error is None, repr(self.error)

    # -- the systemd side -------------------------------------------------------------------
    def receive(self, timeout: float) -> bytes | None:
        self.sock.settimeout(max(timeout, 0.001))
        try:
            return self.sock.recv(4096)
        except socket.timeout:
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
        """Hold the loop in its driver's read; return its tick count, which stays put from then on."""
        self.driver.gate.clear()
        assert self.driver.held.wait(DEADLINE), "the loop never came to read"
        ticks = self.loop.ticks
        self.after_next_poll()        # the last look at ticks that were still advancing may ping
        self.drain()
        return ticks


@pytest.fixture
def rig(tmp_path):
    made: list[Rig] = []

    def make(*overrides: str) -> Rig:
        made.append(Rig(tmp_path, *overrides).start())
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
    assert r.loop.state == RUNNING and r.loop.fault is None
    assert r.notifier.errors == 0


def test_pings_stop_while_the_loop_is_stalled(rig):
    r = rig()
    assert r.wait_for_pings(1) == 1
    ticks = r.stall()
    assert r.pings_within(QUIET) == 0
    assert r.loop.ticks == ticks                  # it was stalled all along
    assert r.loop.fault is None and r.loop.state == RUNNING   # stalled, not faulted: only the ticks stopped


def test_pings_resume_when_a_stalled_loop_ticks_again(rig):
    """The supervisor pings "while the tick count advances": a stall is not latched, so a loop
    that comes back before systemd's WatchdogSec runs out is pinged for again."""
    r = rig()
    assert r.wait_for_pings(1) == 1
    ticks = r.stall()
    assert r.pings_within(QUIET) == 0
    r.driver.gate.set()
    assert r.wait_for_pings(1) == 1
    assert r.loop.ticks > ticks
    assert r.loop.watchdogs.overruns > 0          # the stall made the loop late: counted, not a fault here
    assert r.loop.fault is None


def test_pings_stop_for_good_once_a_fault_is_latched_though_the_loop_still_ticks(rig):
    """A stall ends in an overrun fault (20 periods missed in a row); the SS1 ramp then keeps the
    loop ticking for 1.5 s with the fault latched, and no ping may come in that time."""
    r = rig("watchdogs.max_consecutive_overruns=20", "safe_stop.on_fault=ss1", "safe_stop.ramp_time=1.5")
    assert r.wait_for_pings(1) == 1
    r.stall()
    time.sleep(0.4)                               # 40 periods: twice the overruns that fault
    r.driver.gate.set()
    assert wait_for(lambda: r.loop.fault is not None, DEADLINE)
    assert r.loop.fault.reason == "overrun"
    r.after_next_poll()                           # a poll may have seen the tick just before the fault
    r.drain()
    ticks = r.loop.ticks
    assert r.pings_within(QUIET) == 0
    assert r.loop.ticks >= ticks + 10             # the loop kept ticking (the ramp) all the while
    assert r.loop.state != RUNNING and r.loop.fault.reason == "overrun"
