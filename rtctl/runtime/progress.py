"""A progress bar for long simulated runs in a terminal: ``rtctl run`` with stderr a TTY.

A side thread reads the loop's tick count (never waits for the loop) twice a
second and redraws one line on stderr: the bar, the simulated time done and
the wall time left at the pace so far.  Nothing is drawn when stderr is not a
terminal (a pipe, a file, the journal), nor for a run without an end, nor on
the real-time clock: there the loop runs under SCHED_FIFO and every thread
that shares its interpreter lock must run just below it (the supervisor
does, rtctl.runtime.realtime), and a daemon's progress is ``rtctl status``.
"""
from __future__ import annotations

import sys
import threading
import time

WIDTH = 30              # characters of the bar
INTERVAL = 0.5          # s between redraws


def wanted(stream, n_ticks: int | None, realtime: bool) -> bool:
    """Whether a run of ``n_ticks`` (None: until stopped) shows a bar on ``stream``."""
    return n_ticks is not None and not realtime and stream.isatty()


def line(done: int, total: int, period: float, elapsed: float) -> str:
    """One redraw: ``[#####.....]  45%  9.0 / 20.0 s  2 s left``."""
    fraction = min(done / total, 1.0) if total else 1.0
    filled = int(round(fraction * WIDTH))
    left = elapsed * (1.0 - fraction) / fraction if fraction > 0 else float("nan")
    eta = f"{left:.0f} s left" if left == left else "..."
    return (f"[{'#' * filled}{'.' * (WIDTH - filled)}] {fraction * 100:3.0f}%  "
            f"{done * period:.1f} / {total * period:.1f} s  {eta}")


class ProgressBar:
    """Draws :func:`line` for ``loop`` (its ``ticks``) out of ``n_ticks`` on ``stream`` until stopped."""

    def __init__(self, loop, n_ticks: int, period: float, stream=sys.stderr):
        self.loop, self.n_ticks, self.period, self.stream = loop, n_ticks, period, stream
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rtctl-progress", daemon=True)
        self._drawn = False

    def start(self) -> None:
        self._started = time.perf_counter()
        self._thread.start()

    def stop(self) -> None:
        """Stop drawing and clear the line, so the run's report starts on a clean line."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._drawn:
            self._write("\r\x1b[2K")

    def _run(self) -> None:
        while not self._stop.wait(INTERVAL):
            self._write("\r" + line(self.loop.ticks, self.n_ticks, self.period,
                                    time.perf_counter() - self._started))
            self._drawn = True

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):     # the terminal went away: the run goes on
            self._stop.set()
