"""The supervisor: a side thread that watches the loop and talks to the outside.

Every ``interval`` seconds (0.25 s, or half the watchdog ping interval if
that is shorter) it reads the loop's counters (never waits for it), and:
  - pings the systemd watchdog while the loop's tick count advances, in
    every state: a daemon holding, stopped, or in fault waiting for
    ``reset`` is alive; a stalled loop stops the pings and systemd acts;
  - sets the one-line systemd STATUS about once a second;
  - logs overruns at most once a second (every overrun is counted by the
    watchdogs; only the log is rate-limited);
  - answers ``rtctl status`` on its socket: at most a few connections per
    poll, one snapshot per poll for all of them, never waiting for a client
    (rtctl.runtime.status), so that no client can cost the loop its deadline.
Between two polls it waits on the command socket (rtctl.runtime.commands),
if there is one, instead of sleeping: a command is validated, posted to the
loop's mailbox and answered within a few milliseconds, while the status
socket, the pings and the STATUS line keep the schedule above.
It is started before the loop thread raises its own scheduling class, and
then set just below it (see rtctl.runtime.realtime: a thread sharing the loop's GIL
must not be preempted by ordinary processes).
"""
from __future__ import annotations

import threading
import time

from rtctl.runtime.commands import CommandServer
from rtctl.runtime.states import STATE_NAMES
from rtctl.runtime.status import StatusServer, snapshot


class Supervisor:
    """Watches ``loop`` (module docstring).  ``status_path``: the status socket, ``command_path``:
    the command socket (which needs ``robot`` and ``period``, s, to check commands, and the loop's
    ``mailbox``); empty: none.  Raises ConfigError if a socket cannot be made, before any drive is
    enabled (the runner makes the supervisor first)."""

    def __init__(self, loop, notifier, log, status_path: str = "", interval: float | None = None,
                 clock=time.monotonic, *, command_path: str = "", robot=None, period: float | None = None):
        self.loop, self.notifier, self.log = loop, notifier, log
        # Each poll takes the GIL from the loop for a moment: poll as seldom as the
        # systemd watchdog allows (twice per ping interval), at most every 0.25 s.
        ping = notifier.watchdog_interval if notifier.watchdog_enabled else None
        self.interval = interval or min(0.25, ping / 2 if ping else 0.25)
        self.clock = clock
        self.started_at = clock()
        # a refused path (another daemon's socket, a file) is a ConfigError here
        self.server = StatusServer(status_path) if status_path else None
        try:
            self.commands = self._command_server(command_path, robot, period) if command_path else None
        except BaseException:
            if self.server is not None:
                self.server.close()
            raise
        self._last_ticks = -1
        self._last_status = -1e9
        self._last_log = -1e9
        self._logged_overruns = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="rtctl-supervisor", daemon=True)

    def _command_server(self, path: str, robot, period: float | None) -> CommandServer:
        if robot is None or period is None:
            raise ValueError("a command socket needs the robot and the loop's period")
        loop = self.loop
        return CommandServer(path, loop.mailbox, robot, period, state=lambda: loop.state, fault=lambda: loop.fault,
                             snapshot=lambda: self.snapshot(self.clock()), log=self.log)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self.commands is not None:
            self.commands.interrupt()
        if self.thread.is_alive():
            self.thread.join(timeout=2.0)
        if self.server is not None:
            self.server.close()
        if self.commands is not None:
            self.commands.close()

    def _run(self) -> None:
        next_poll = time.monotonic() + self.interval
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_poll:
                self.poll()
                next_poll += self.interval
                if next_poll <= now:         # the thread was held up: no burst of polls to catch up
                    next_poll = now + self.interval
            wait = next_poll - time.monotonic()
            if self.commands is None:
                self._stop.wait(wait)
            else:
                self.commands.wait(wait)     # returns early for a connection, a request, a waiting answer

    def status_line(self) -> str:
        loop = self.loop
        fault = f", fault {loop.fault.reason}" if loop.fault else ""
        return f"{STATE_NAMES[loop.state]}, tick {loop.ticks}, {loop.watchdogs.overruns} overruns{fault}"

    def snapshot(self, now: float) -> dict:
        """The status socket's snapshot, with the command socket's counters if there is one."""
        snap = snapshot(self.loop, self.started_at, now)
        if self.commands is not None:
            snap["commands"] = self.commands.counters()
        return snap

    def poll(self) -> None:
        """One look at the loop (the thread calls this every interval; tests call it directly)."""
        now = self.clock()
        loop = self.loop
        ticks = loop.ticks
        if ticks != self._last_ticks:        # alive in every state; a stalled loop is not
            self.notifier.ping(now)
        self._last_ticks = ticks
        if now - self._last_status >= 1.0:
            self.notifier.status(self.status_line())
            self._last_status = now
        overruns = loop.watchdogs.overruns
        if overruns > self._logged_overruns and now - self._last_log >= 1.0:
            self.log(f"{overruns - self._logged_overruns} deadline overruns since the last report "
                     f"({overruns} in all, tick {ticks})")
            self._logged_overruns = overruns
            self._last_log = now
        if self.server is not None:
            self.server.serve(lambda: self.snapshot(now))
