"""The loop's two clocks: one interface, simulated or real time.

``wait(k)`` returns when tick k may start and says how many whole periods
were missed on the way (0 when on time).  Tick k's deadline is
``start + (k + 1) T``: absolute, so lateness never accumulates as drift.
"""
from __future__ import annotations

import time


class SimulatedClock:
    """Free-running simulated time: tick k is at k T, nothing ever waits."""

    realtime = False

    def __init__(self, period: float):
        self.period = period

    def start(self) -> None:
        pass

    def wait(self, k: int) -> int:
        return 0

    def now(self) -> float:
        return 0.0

    def late(self, k: int) -> bool:
        return False


class RealtimeClock:
    """Absolute deadlines on the monotonic clock.

    CPython's ``time.sleep`` takes a relative duration, so the remaining time
    is computed from the absolute deadline on every wait; lateness of one
    tick therefore never shifts the next one.
    """

    realtime = True

    def __init__(self, period: float, monotonic=time.monotonic, sleep=time.sleep):
        self.period = period
        self._monotonic = monotonic
        self._sleep = sleep
        self.t0 = 0.0

    def start(self) -> None:
        self.t0 = self._monotonic()

    def now(self) -> float:
        return self._monotonic() - self.t0

    def wait(self, k: int) -> int:
        """Sleep until tick k's start; return how many periods it is already past."""
        remaining = self.t0 + k * self.period - self._monotonic()
        if remaining > 0:
            self._sleep(remaining)
            return 0
        return int(-remaining // self.period)

    def late(self, k: int) -> bool:
        """True when tick k ended after its deadline (an overrun)."""
        return self._monotonic() > self.t0 + (k + 1) * self.period
