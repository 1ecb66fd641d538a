"""What a running process costs, read from /proc: memory, open files, threads, CPU time.

A soak runs the daemon for hours; a leak shows as a slope in these numbers
long before it shows as a crash.  :func:`sample` reads them once;
:class:`Sampler` reads them on a fixed schedule from a thread of the
harness, never from the daemon itself (the daemon must not pay for being
watched), and follows the daemon across restarts (:meth:`Sampler.watch`).

A process that is gone, or a zombie (exited, not yet reaped), samples as
None: its numbers no longer describe a running daemon.
"""
from __future__ import annotations

import os
import threading
import time

CLK_TCK = os.sysconf("SC_CLK_TCK")      # the unit of /proc/PID/stat's times
KB = 1024                               # /proc/PID/status counts in kB


def sample(pid: int) -> dict | None:
    """{"rss_bytes", "fds", "threads", "cpu_s", "age_s"} of process ``pid``, or None when it is gone.

    rss_bytes: VmRSS; fds: the entries of /proc/PID/fd (None when another user's process hides
    them); threads: Threads; cpu_s: user + system time; age_s: seconds since the process
    started (from its start time in /proc/PID/stat), so a warm-up can be cut per process.
    """
    base = f"/proc/{pid}"
    try:
        with open(f"{base}/stat") as f:
            stat = f.read()
        with open(f"{base}/status") as f:
            status = f.read()
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        fields = stat.rpartition(")")[2].split()        # from field 3 on: comm may hold spaces and ')'
        if fields[0] == "Z":
            return None
        values = _status_values(status)
        if "VmRSS" not in values:                       # a kernel thread, or exiting right now
            return None
        fds = _count_fds(f"{base}/fd")
    except (FileNotFoundError, ProcessLookupError):
        return None
    return {"rss_bytes": int(values["VmRSS"].split()[0]) * KB,
            "fds": fds,
            "threads": int(values["Threads"]),
            "cpu_s": (int(fields[11]) + int(fields[12])) / CLK_TCK,
            "age_s": uptime - int(fields[19]) / CLK_TCK}


def _status_values(status: str) -> dict[str, str]:
    out = {}
    for line in status.splitlines():
        key, _, value = line.partition(":")
        out[key] = value.strip()
    return out


def _count_fds(path: str) -> int | None:
    try:
        return len(os.listdir(path))
    except PermissionError:
        return None


class Sampler:
    """Samples one process every ``every`` seconds on a thread, into ``samples``.

    Each sample is {"t_s": seconds since :meth:`start`, "pid", and :func:`sample`'s figures}.
    The harness points it at the daemon (:meth:`watch`) after each start, and at None while
    no daemon runs; nothing is appended then, nor while the process is gone.  The schedule is
    absolute (start + i * every), so a slow read does not stretch the series.
    """

    def __init__(self, pid: int | None = None, every: float = 1.0, *, clock=time.monotonic):
        if not every > 0:
            raise ValueError(f"every must be > 0 s, got {every}")
        self.every = every
        self.samples: list[dict] = []
        self._pid = pid
        self._clock = clock
        self._t0 = 0.0
        self._lock = threading.Lock()
        self._stopped = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def pid(self) -> int | None:
        return self._pid

    def watch(self, pid: int | None) -> None:
        """Sample ``pid`` from now on (None: nothing, while no daemon runs)."""
        with self._lock:
            self._pid = pid

    def start(self) -> Sampler:
        if self._thread is not None:
            raise RuntimeError("Sampler.start: already started")
        self._t0 = self._clock()
        # daemon: a harness that dies without stop() must still exit
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> list[dict]:
        """Stop sampling (after a last sample, so the series reaches the end); the samples."""
        self._stopped.set()
        if self._thread is not None:
            self._thread.join()
        return self.samples

    def sample_now(self) -> dict | None:
        """Take one sample at once (before a planned kill, say), appended as the scheduled ones."""
        with self._lock:
            pid = self._pid
            if pid is None:
                return None
            figures = sample(pid)
            if figures is None:
                return None
            row = {"t_s": self._clock() - self._t0, "pid": pid, **figures}
            self.samples.append(row)
            return row

    def _run(self) -> None:
        i = 0
        while True:
            self.sample_now()
            i += 1
            delay = self._t0 + i * self.every - self._clock()
            if delay < 0:                       # fell behind (a stalled machine): skip the missed slots
                i += int(-delay // self.every) + 1
                delay = self._t0 + i * self.every - self._clock()
            if self._stopped.wait(max(0.0, delay)):
                self.sample_now()
                return
