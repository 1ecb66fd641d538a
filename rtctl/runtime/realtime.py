"""Real-time process setup: scheduling, CPU affinity, locked memory, the garbage collector.

Each item is requested by config and reported as granted or refused; a
refusal (not root, no CAP_SYS_NICE, RT group scheduling, a container) is a
warning and a fallback, never a crash: the loop still runs, with the
deadlines it can keep, and the run summary says what it had.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
import threading
from dataclasses import dataclass

from rtctl.model.schema import param

MCL_CURRENT, MCL_FUTURE = 1, 2
SWITCH_INTERVAL = 0.0005   # s; CPython's default 5 ms is two periods


@dataclass(frozen=True)
class RealtimeConfig:
    sched_fifo: bool = param(True, doc="run the loop thread under SCHED_FIFO")
    priority: int = param(80, doc="SCHED_FIFO priority (1-99; cyclictest's default is 80)", ge=1, le=99)
    # 0 .. 8191: Linux's largest NR_CPUS (and 2^62 made sched_setaffinity raise OverflowError)
    cpus: tuple[int, ...] = param((), doc="CPUs the process may run on; empty: leave as is", ge=0, le=8191)
    mlockall: bool = param(True, doc="lock current and future memory, so no page fault stalls a tick")
    gc: str = param("freeze", doc="garbage collector while the loop runs: freeze (move every object to a "
                                  "permanent generation, then disable), disable, or normal",
                    choices=("freeze", "disable", "normal"))
    spin_margin_us: float = param(0.0, doc="sleep until this long before a deadline, then spin to it "
                                           "(trades a core for wake-up latency); 0: sleep only", unit="us", ge=0,
                                   le=1e6)   # the longest period (1 s): more spins every period anyway


@dataclass(frozen=True)
class Grant:
    """One real-time item: what was asked, and whether the system granted it."""
    item: str
    granted: bool
    detail: str

    def __str__(self) -> str:
        return f"{self.item}: {'granted' if self.granted else 'REFUSED'} ({self.detail})"


def _sched_fifo(priority: int) -> Grant:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return Grant("SCHED_FIFO", True, f"priority {priority}")
    except (PermissionError, OSError) as exc:
        return Grant("SCHED_FIFO", False, f"{exc.strerror or exc}; running under SCHED_OTHER: expect "
                     "millisecond wake-up latencies (see docs/install.md)")


def _affinity(cpus: tuple[int, ...]) -> Grant:
    try:
        os.sched_setaffinity(0, set(cpus))
        return Grant("CPU affinity", True, f"CPUs {sorted(os.sched_getaffinity(0))}")
    except (OSError, ValueError) as exc:
        return Grant("CPU affinity", False, f"{exc}; running on CPUs {sorted(os.sched_getaffinity(0))}")


def _mlockall() -> Grant:
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        return Grant("mlockall", True, "current and future pages locked")
    err = ctypes.get_errno()
    return Grant("mlockall", False, f"{os.strerror(err)} (raise LimitMEMLOCK / ulimit -l); pages may fault")


def _helper_priority(thread: threading.Thread, priority: int) -> Grant:
    name = f"SCHED_FIFO for thread {thread.name}"
    try:
        os.sched_setscheduler(thread.native_id, os.SCHED_FIFO, os.sched_param(priority))
        return Grant(name, True, f"priority {priority}")
    except (PermissionError, OSError, TypeError) as exc:
        return Grant(name, False, f"{exc}; it may hold the GIL while descheduled and delay the loop")


class RealtimeSetup:
    """Apply the config's items with :meth:`enter`, undo what can be undone with :meth:`exit`.

    The loop thread's helpers (telemetry writer, supervisor) share its GIL: a
    helper holding the GIL while preempted by an ordinary process would stall
    the loop for a whole time slice (priority inversion).  So they run under
    SCHED_FIFO too, just below the loop, and the interpreter's switch interval
    is shortened, bounding how long the loop waits for a helper to let go.
    """

    def __init__(self, cfg: RealtimeConfig):
        self.cfg = cfg
        self.grants: list[Grant] = []
        self._gc_was_enabled = gc.isenabled()
        self._policy = None
        self._switch = None

    def enter(self, helpers: list[threading.Thread] = ()) -> list[Grant]:
        """Make the calling thread the real-time loop thread; ``helpers`` run just below it."""
        cfg = self.cfg
        self._policy = (os.sched_getscheduler(0), os.sched_getparam(0))
        self._switch = sys.getswitchinterval()
        if cfg.cpus:
            self.grants.append(_affinity(cfg.cpus))
        if cfg.mlockall:
            self.grants.append(_mlockall())
        if cfg.sched_fifo:
            self.grants.append(_sched_fifo(cfg.priority))
            for thread in helpers:
                self.grants.append(_helper_priority(thread, max(1, cfg.priority - 1)))
        sys.setswitchinterval(SWITCH_INTERVAL)
        self.grants.append(Grant("GIL switch interval", True, f"{SWITCH_INTERVAL * 1e3:g} ms"))
        if cfg.gc != "normal":
            if cfg.gc == "freeze":
                gc.collect()
                gc.freeze()
            gc.disable()
            self.grants.append(Grant("garbage collector", True, f"{cfg.gc} while the loop runs"))
        return self.grants

    def exit(self) -> None:
        """Back to normal scheduling and garbage collection (memory stays locked)."""
        if self._switch is not None:
            sys.setswitchinterval(self._switch)
        if self.cfg.gc != "normal":
            if self._gc_was_enabled:
                gc.enable()
            if self.cfg.gc == "freeze":
                gc.unfreeze()
        if self._policy is not None and self.cfg.sched_fifo:
            try:
                os.sched_setscheduler(0, *self._policy)
            except OSError:
                pass
