"""A progress bar for long simulated runs in a terminal: ``rtctl run`` with stderr a TTY.

A side thread reads the loop's tick count (never waits for the loop) twice a
second and redraws one line on stderr: the bar, the simulated time done and
the wall time left at the pace so far.  Nothing is drawn when stderr is not a
terminal (a pipe, a file, the journal), nor for a run without an end, nor on
the real-time clock: there the loop runs under SCHED_FIFO and every thread
that shares its interpreter lock must run just below it (the supervisor
does, rtctl.runtime.realtime), and a daemon's progress is ``rtctl status``.

:class:`Counter` is the same line for a count of items (``rtctl compare``'s
runs, ``rtctl tune``'s candidates), redrawn by its owner after each item, with
the time left at the mean wall time per item so far; again only on a terminal.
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


def _bar(fraction: float) -> str:
    """``[#####.....]  45%``: the bar and the percentage, as every line here starts."""
    filled = int(round(fraction * WIDTH))
    return f"[{'#' * filled}{'.' * (WIDTH - filled)}] {fraction * 100:3.0f}%"


def line(done: int, total: int, period: float, elapsed: float) -> str:
    """One redraw: ``[#####.....]  45%  9.0 / 20.0 s  2 s left``."""
    fraction = min(done / total, 1.0) if total else 1.0
    left = elapsed * (1.0 - fraction) / fraction if fraction > 0 else float("nan")
    eta = f"{left:.0f} s left" if left == left else "..."
    return f"{_bar(fraction)}  {done * period:.1f} / {total * period:.1f} s  {eta}"


def time_left(seconds: float) -> str:
    """``5 s``, ``1 min 5 s``, ``2 h 3 min``: whole seconds, and no seconds once it is hours."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s"
    return f"{s // 3600} h {s % 3600 // 60} min"


def count_line(done: int, total: int, unit: str, elapsed: float) -> str:
    """One redraw of a count: ``[############..................]  40%  12 / 30 runs  1 min 5 s left``.

    The time left is the mean wall time per item so far times the items left;
    ``...`` before the first item is done (nothing to measure yet).
    """
    done = min(done, total)
    fraction = done / total if total else 1.0
    eta = time_left(elapsed / done * (total - done)) + " left" if done else "..."
    return f"{_bar(fraction)}  {done} / {total} {unit}  {eta}"


class Counter:
    """:func:`count_line` on ``stream`` for ``total`` items, redrawn on :meth:`step`; a terminal only.

    Used as a context manager: entering draws ``0 / N`` and starts the clock,
    leaving (an error too) clears the line, so what prints next starts on a
    clean one.  :meth:`write` puts a whole line of text above the bar.  Off a
    terminal nothing is drawn and :meth:`write` writes the text as it is.
    """

    def __init__(self, total: int, unit: str, stream=None, clock=time.monotonic):
        self.total, self.unit, self.clock = total, unit, clock
        self.stream = sys.stderr if stream is None else stream
        self.done = 0
        self._started = None
        self._drawn = False
        try:
            self.enabled = bool(self.stream.isatty())
        except (AttributeError, OSError, ValueError):   # no isatty, or a closed stream
            self.enabled = False

    def __enter__(self) -> Counter:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.clear()

    def start(self) -> None:
        self._started = self.clock()
        self._draw()

    def step(self, n: int = 1) -> None:
        """``n`` more items done: redraw."""
        self.done += n
        self._draw()

    def write(self, text: str) -> None:
        """``text`` (a line, with its newline) on the stream, the bar redrawn below it."""
        if not self.enabled:            # a pipe, a file: the text alone, its errors the caller's
            self.stream.write(text)
            self.stream.flush()
            return
        self.clear()
        self._write(text)
        self._draw()

    def clear(self) -> None:
        if self._drawn:
            self._write("\r\x1b[2K")
            self._drawn = False

    def _draw(self) -> None:
        if not self.enabled or self._started is None:
            return
        self._write("\r\x1b[2K" + count_line(self.done, self.total, self.unit, self.clock() - self._started))
        self._drawn = self.enabled    # False once a write failed

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):     # the terminal went away: the work goes on, undrawn
            self.enabled = self._drawn = False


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
