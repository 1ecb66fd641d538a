"""Telemetry: one CSV row per tick, written to disk by a background thread.

The tick never touches the file (no I/O in the loop).  It fills row
``writer.row`` of the preallocated ``writer.block`` and calls
:meth:`TelemetryWriter.advance`; full blocks go through a queue to a thread
that formats each one as CSV text and writes it straight to the file (no
buffer in between), so a crash or SIGKILL leaves every written row on disk
and only the last line possibly incomplete.  :func:`read_telemetry` drops
such a line.

A write that fails (a full disk: ENOSPC; a pipe whose reader left: EPIPE)
is cut back to the last complete block, so the file holds complete lines
only, and sets :attr:`TelemetryWriter.failed`, a flag the control loop reads
every tick (no lock, no allocation) and turns into the fault
``telemetry_failed``; the rows after it are discarded.

Columns are grouped per joint (everything about joint 1, then joint 2, ...),
so a joint's columns sit side by side and the index of a quantity is
``joint_column(i, field)``::

    t, q1_ref, q1_meas, dq1_meas, q1_true, dq1_true, tau1_cmd, tau1, q2_ref, ..., extra...

Units: t s; q rad; dq rad/s; tau Nm.  ``*_ref`` is the reference, ``*_meas``
what the controller saw, ``*_true`` the plant's state (NaN where unknown,
e.g. on hardware), ``tau*_cmd`` the controller's output and ``tau*`` the
torque applied after the limits.
"""
from __future__ import annotations

import collections
import errno
import os
import queue
import threading
from dataclasses import dataclass

import numpy as np

from rtctl.model.errors import RtctlError
from rtctl.model.schema import param

JOINT_FIELDS = ("q{}_ref", "q{}_meas", "dq{}_meas", "q{}_true", "dq{}_true", "tau{}_cmd", "tau{}")
Q_REF, Q_MEAS, DQ_MEAS, Q_TRUE, DQ_TRUE, TAU_CMD, TAU = range(len(JOINT_FIELDS))
JOINT_STRIDE = len(JOINT_FIELDS)
T_COLUMN = 0

# The writer thread formats this many rows, then yields the GIL: formatting
# 400 rows holds it for a few ms, longer than a tick can wait for it.
_FORMAT_SLICE = 25


def columns_for(n_joints: int, extra: tuple[str, ...] | list[str] = ()) -> list[str]:
    """Column names for ``n_joints`` joints (counted from 1), then ``extra``."""
    names = ["t"]
    for i in range(1, n_joints + 1):
        names.extend(field.format(i) for field in JOINT_FIELDS)
    return names + list(extra)


def joint_column(i: int, field: int) -> int:
    """Column index of ``field`` (Q_REF ... TAU) of joint ``i`` counted from 0."""
    return 1 + i * JOINT_STRIDE + field


@dataclass(frozen=True)
class TelemetryConfig:
    path: str = param("", doc="CSV file written during the run; $VARS and strftime fields (%Y%m%d-%H%M%S) "
                              "are expanded; empty: no telemetry")
    # le: three blocks are preallocated (locked in RAM under realtime.mlockall) and the writer holds a
    # block's CSV text twice while it joins it, ~1 kB a row for 2 joints: 100 000 rows is some 15 MB a
    # block and 100 MB at the writer's peak (more joints, more), and already one write per 250 s at 2.5 ms.
    chunk_rows: int = param(400, doc="rows per block handed to the writer thread "
                                     "(400 at 2.5 ms = one write per second)", ge=1, le=100_000)
    fsync: bool = param(False, doc="fsync after every block, so rows survive a power cut too")


def _format_rows(rows: np.ndarray) -> bytes:
    """CSV lines for ``rows``; repr gives the shortest text that reads back as the same float."""
    parts = []
    for start in range(0, rows.shape[0], _FORMAT_SLICE):
        parts.extend(",".join(map(repr, r)) + "\n" for r in rows[start:start + _FORMAT_SLICE].tolist())
        os.sched_yield()  # releases the GIL, so a waiting tick takes it now, not in 5 ms
    return "".join(parts).encode("ascii")


class TelemetryWriter:
    """Rows of float64 into a CSV file, written off the control thread.

    ``path``: the file (created or truncated; the header is written at once).
    ``columns``: the names, e.g. from :func:`columns_for`.
    ``chunk_rows``: rows per block, i.e. per write.  ``fsync``: fsync each
    block.  ``pool_blocks``: blocks preallocated; when the thread lags and
    all are queued, another is allocated (never a row dropped) and counted
    in ``extra_blocks``.  ``rows_written`` counts rows flushed to the file.

    Each tick: fill ``writer.block[writer.row]`` (every column), then call
    :meth:`advance`.  Read ``writer.block`` again after advance: it changes
    when a full block is handed off.

    Raises RtctlError (one line, naming the path) when the file cannot be
    opened or its header written.  A write error in the thread never reaches
    the tick: it sets ``failed`` (then ``error``, the RtctlError), the file is
    cut back to its last complete line, later rows are discarded, and
    :meth:`close` raises the error unless :meth:`take_error` took it first.
    """

    def __init__(self, path, columns, chunk_rows: int = 400, *, fsync: bool = False,
                 pool_blocks: int = 3):
        if chunk_rows < 1 or pool_blocks < 1:
            raise ValueError(f"chunk_rows and pool_blocks must be >= 1, got {chunk_rows}, {pool_blocks}")
        self.path = os.fspath(path)
        self.columns = list(columns)
        self.fsync = fsync
        self.row = 0
        self.extra_blocks = 0
        self.rows_written = 0
        self._shape = (chunk_rows, len(self.columns))
        self._size = 0              # bytes of complete lines in the file: where a failed write is cut back to
        self._file = self._open()
        self.block = np.zeros(self._shape)
        self._free = collections.deque(np.zeros(self._shape) for _ in range(pool_blocks - 1))
        self._full: queue.SimpleQueue = queue.SimpleQueue()
        self._error: RtctlError | None = None
        self._error_reported = False
        self.failed = False         # set once by the thread after a failed write; read by the loop every tick
        self._closed = False
        # daemon: a run that dies without close() must still exit; use `with`.
        self.thread = threading.Thread(target=self._drain, name="telemetry", daemon=True)
        self.thread.start()

    def _open(self):
        try:
            # unbuffered: a failed write leaves no bytes behind in a buffer that a later flush or close
            # would append after the file has been cut back to complete lines
            f = open(self.path, "wb", buffering=0)
        except OSError as e:
            raise RtctlError(f"cannot open telemetry file {self.path}: {e.strerror or e}") from None
        try:
            self._size = _write_all(f, (",".join(self.columns) + "\n").encode("utf-8"))
        except OSError as e:
            _close_quietly(f)
            raise RtctlError(f"cannot write telemetry file {self.path}: {e.strerror or e}") from None
        return f

    def advance(self) -> None:
        """Commit the current row; hands the block to the writer thread when it is full.  Never raises:
        a failed write shows as ``failed``."""
        self.row += 1
        if self.row == self._shape[0]:
            self._hand_off()

    def _hand_off(self) -> None:
        self._full.put((self.block, self.row))
        self.block = self._free.popleft() if self._free else self._grow()
        self.row = 0

    def _grow(self) -> np.ndarray:
        self.extra_blocks += 1
        return np.zeros(self._shape)

    def close(self) -> None:
        """Write the rows not yet handed off, stop the thread, close the file.

        Safe to call twice.  Raises a pending write error.
        """
        if self._closed:
            return
        self._closed = True
        if self.row:
            self._full.put((self.block, self.row))
            self.row = 0
        self._full.put(None)
        self.thread.join()
        try:
            self._file.close()
        except OSError as e:
            self._set_error(e)
        if self._error is not None:
            self._report_error()

    def __enter__(self) -> TelemetryWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def error(self) -> RtctlError | None:
        """The failed write (one line naming the path and the OS's reason), or None."""
        return self._error

    def take_error(self) -> RtctlError | None:
        """The write error, once (None before ``failed`` or after it was taken): whoever takes it
        reports it (the loop latches it as a fault), so :meth:`close` does not raise it again."""
        if self._error is None or self._error_reported:
            return None
        self._error_reported = True
        return self._error

    def _report_error(self) -> None:
        if (error := self.take_error()) is not None:
            raise error

    # --- the writer thread ---------------------------------------------------

    def _drain(self) -> None:
        while (item := self._full.get()) is not None:
            block, n = item
            if self._error is None:
                self._write(block[:n])
            self._free.append(block)

    def _write(self, rows: np.ndarray) -> None:
        try:
            written = _write_all(self._file, _format_rows(rows))
            if self.fsync:
                os.fsync(self._file.fileno())
        except OSError as e:
            self._cut_back()
            self._set_error(e)
            return
        self._size += written
        self.rows_written += rows.shape[0]

    def _cut_back(self) -> None:
        """Drop the part of a block a failed write left (a full disk takes what fits, then refuses)."""
        try:
            os.ftruncate(self._file.fileno(), self._size)
        except OSError:
            pass        # a pipe or a device cannot be cut back; read_telemetry drops a partial last line

    def _set_error(self, e: OSError) -> None:
        if self._error is None:
            self._error = RtctlError(f"writing telemetry file {self.path} failed: {e.strerror or e}")
            self.failed = True      # after _error: whoever sees the flag finds the error set


def _write_all(f, data: bytes) -> int:
    """Write all of ``data`` to the unbuffered file ``f`` (a raw write may take part of it); its length."""
    view = memoryview(data)
    while view:
        n = f.write(view)
        if not n:           # None: it would block; 0: nothing taken.  Neither happens on a blocking file
            raise OSError(errno.EIO, "the write took no bytes")
        view = view[n:]
    return len(data)


def _close_quietly(f) -> None:
    """Close a file whose last write failed, ignoring a second failure."""
    try:
        f.close()
    except OSError:
        pass


def read_telemetry(path) -> tuple[list[str], np.ndarray]:
    """Columns and rows (n_rows, n_cols) of a telemetry CSV.

    A last line without its newline (the run was killed mid-write) is
    dropped.  Raises RtctlError for an unreadable file, a missing header or
    a complete line that does not parse.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().split("\n")
    except (OSError, UnicodeDecodeError) as e:
        raise RtctlError(f"cannot read telemetry file {path}: {getattr(e, 'strerror', None) or e}") from None
    complete = lines[:-1]  # the piece after the last newline is empty or truncated
    if not complete:
        raise RtctlError(f"telemetry file {path}: no header line")
    columns = complete[0].split(",")
    rows = [_parse_line(path, lineno, line, len(columns))
            for lineno, line in enumerate(complete[1:], start=2)]
    return columns, np.array(rows, dtype=float).reshape(len(rows), len(columns))


def _parse_line(path: str, lineno: int, line: str, n_cols: int) -> list[float]:
    cells = line.split(",")
    if len(cells) != n_cols:
        raise RtctlError(f"telemetry file {path}: line {lineno}: {len(cells)} cells, expected {n_cols}")
    try:
        return [float(c) for c in cells]
    except ValueError as e:
        raise RtctlError(f"telemetry file {path}: line {lineno}: {e}") from None
