"""The supervisor: a side thread that watches the loop and talks to the outside.

Every ``interval`` seconds (0.25 s, or half the watchdog ping interval if
that is shorter) it reads the loop's counters (never waits for it), and:
  - pings the systemd watchdog only while the loop's tick count advances and
    no fault is latched, so a stalled or faulted loop stops the pings and
    systemd acts;
  - sets the one-line systemd STATUS about once a second;
  - logs overruns at most once a second (every overrun is counted by the
    watchdogs; only the log is rate-limited);
  - answers ``rtctl status`` on its socket: at most a few connections per
    poll, one snapshot per poll for all of them, never waiting for a client
    (rtctl.runtime.status), so that no client can cost the loop its deadline.
It is started before the loop thread raises its own scheduling class, and
then set just below it (see rtctl.runtime.realtime: a thread sharing the loop's GIL
must not be preempted by ordinary processes).
"""
from __future__ import annotations

import threading
import time

from rtctl.runtime.states import RUNNING, STATE_NAMES
from rtctl.runtime.status import StatusServer, snapshot


class Supervisor:
    def __init__(self, loop, notifier, log, status_path: str = "", interval: float | None = None,
                 clock=time.monotonic):
        self.loop, self.notifier, self.log = loop, notifier, log
        # Each poll takes the GIL from the loop for a moment: poll as seldom as the
        # systemd watchdog allows (twice per ping interval), at most every 0.25 s.
        ping = notifier.watchdog_interval if notifier.watchdog_enabled else None
        self.interval = interval or min(0.25, ping / 2 if ping else 0.25)
        self.clock = clock
        # a refused path (another daemon's socket, a file) is a ConfigError here; the runner makes the
        # supervisor before it enables any drive
        self.server = StatusServer(status_path) if status_path else None
        self.started_at = clock()
        self._last_ticks = -1
        self._last_status = -1e9
        self._last_log = -1e9
        self._logged_overruns = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="rtctl-supervisor", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=2.0)
        if self.server is not None:
            self.server.close()

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.poll()

    def status_line(self) -> str:
        loop = self.loop
        fault = f", fault {loop.fault.reason}" if loop.fault else ""
        return f"{STATE_NAMES[loop.state]}, tick {loop.ticks}, {loop.watchdogs.overruns} overruns{fault}"

    def poll(self) -> None:
        """One look at the loop (the thread calls this every interval; tests call it directly)."""
        now = self.clock()
        loop = self.loop
        ticks = loop.ticks
        if ticks != self._last_ticks and loop.state == RUNNING and loop.fault is None:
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
            self.server.serve(lambda: snapshot(loop, self.started_at, now))
