"""The loop's two clocks: one interface, simulated or real time.

``wait(k)`` returns the index of the tick to run now: k when on time, or a
later one when whole periods have already passed (they are skipped, never
run in a burst to catch up).  Tick k is scheduled at ``start + k T`` and its
deadline is ``start + (k + 1) T``: absolute, so lateness never accumulates as
drift.  After ``wait``, ``latency`` is how late (s) the loop woke after the
start of the tick it waited for, skipped periods included (what cyclictest
calls latency).
"""
from __future__ import annotations

import time


class SimulatedClock:
    """Free-running simulated time: tick k is at k T, nothing ever waits."""

    realtime = False

    def __init__(self, period: float):
        self.period = period
        self.latency = 0.0

    def start(self) -> None:
        pass

    def wait(self, k: int) -> int:
        return k

    def resume(self, k: int) -> None:
        pass

    def now(self) -> float:
        return time.perf_counter()


class RealtimeClock:
    """Absolute deadlines on the monotonic clock.

    CPython's ``time.sleep`` takes a relative duration, so the remaining time
    is computed from the absolute deadline on every wait.  With a spin margin
    the clock sleeps until that long before the tick's start and busy-waits
    the rest, which trades CPU time for a smaller, steadier wake-up latency.
    """

    realtime = True

    def __init__(self, period: float, spin_margin: float = 0.0, monotonic=time.monotonic, sleep=time.sleep):
        self.period = period
        self.spin_margin = spin_margin
        self._monotonic = monotonic
        self._sleep = sleep
        self.t0 = 0.0
        self.latency = 0.0

    def start(self) -> None:
        self.t0 = self._monotonic()

    def now(self) -> float:
        return self._monotonic()

    def resume(self, k: int) -> None:
        """Tick k + 1 starts one period from now: the time tick k spent (enabling the drives
        again, a blocking exchange) is not a missed deadline."""
        self.t0 = self._monotonic() - k * self.period

    def wait(self, k: int) -> int:
        """Sleep until tick k's start; if it is already a whole period past, skip ahead."""
        start = self.t0 + k * self.period
        remaining = start - self._monotonic()
        if remaining > self.spin_margin:
            self._sleep(remaining - self.spin_margin)
        if self.spin_margin > 0.0:
            while self._monotonic() < start:
                pass
        self.latency = self._monotonic() - start
        missed = int(self.latency // self.period) if self.latency >= self.period else 0
        return k + missed

    def late(self, k: int) -> bool:
        """True when tick k ended after its deadline (an overrun)."""
        return self._monotonic() > self.t0 + (k + 1) * self.period
