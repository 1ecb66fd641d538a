"""Telemetry: one row per tick, written to disk by a background thread.

The tick never touches the file (no I/O in the loop).  It fills row
``writer.row`` of the preallocated ``writer.block`` and calls
:meth:`TelemetryWriter.advance`; full blocks go through a queue to a thread
that encodes each one and writes it straight to the file (no buffer in
between), so a crash or SIGKILL leaves every written block on disk.  The
encoder is the file format: :class:`CsvEncoder` here (a header line, one line
per row; only the last line of a killed run may be incomplete, and
:func:`read_telemetry` drops it), or rtctl.runtime.mcapfile's MCAP (a chunk
per block; rtctl.runtime.recording chooses and reads both).  An encoder's
``begin()`` gives a file's first bytes, ``rows(block)`` a block's, and
``end(metadata)`` its last, written when the file is closed or rotated.

A write that fails (a full disk: ENOSPC; a pipe whose reader left: EPIPE)
is cut back to the last complete block, so the file holds complete lines
only, and sets :attr:`TelemetryWriter.failed`, a flag the control loop reads
every tick (no lock, no allocation) and turns into the fault
``telemetry_failed``; the rows after it are discarded.

Files.  A telemetry file is created, never reused: ``O_CREAT | O_EXCL |
O_NOFOLLOW``, mode 0640 (less what the umask takes), so an existing file is
never overwritten and a symbolic link is never followed; either is a
ConfigError naming the path and what is there, raised when the writer is
made, before any drive is enabled.  A FIFO or a character device already
at the path is a stream (a reader process, a terminal, ``/dev/null``):
written as it is, never rotated.

Rotation (``rotate_bytes``, ``rotate_seconds``) starts a new file at a block
boundary once the current one has reached the size, or the run time (the
``t`` column, ticks x period: a simulated run rotates at the same rows every
time) has reached the next multiple of the interval; the writer thread does
it, never the tick.  Every file begins with the header and holds whole rows,
so each reads on its own with :func:`read_telemetry`, and the ``t`` column
runs on from one file into the next.  A file's name is the configured path
with its strftime fields expanded when the file is opened; a name that is
taken (the same second, a path without time fields, a file of another run)
gets a sequence number before its extension, ``telemetry-20261215-101500.csv``
then ``telemetry-20261215-101500.1.csv``.  A next file that cannot be opened
is the same fault as a failed write, naming that file.

Retention (``keep``): the newest ``keep`` files of the path's pattern in its
folder stay, older ones are deleted, oldest first: the files this writer
created in this run, and those found in that folder when it started whose
names the pattern matches (earlier runs).  Only regular files are deleted,
each checked to be the very file counted (device and inode), by name in the
folder opened at the start (never a path outside it); a symbolic link is
never counted, so neither it nor its target is ever deleted.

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
import math
import os
import queue
import re
import stat
import threading
import time
from dataclasses import dataclass

import numpy as np

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.model.schema import param, printable

JOINT_FIELDS = ("q{}_ref", "q{}_meas", "dq{}_meas", "q{}_true", "dq{}_true", "tau{}_cmd", "tau{}")
Q_REF, Q_MEAS, DQ_MEAS, Q_TRUE, DQ_TRUE, TAU_CMD, TAU = range(len(JOINT_FIELDS))
JOINT_STRIDE = len(JOINT_FIELDS)
T_COLUMN = 0

# The writer thread formats this many rows, then yields the GIL: formatting
# 400 rows holds it for a few ms, longer than a tick can wait for it.
_FORMAT_SLICE = 25

FILE_MODE = 0o640
_CREATE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
_STREAM = os.O_WRONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NOCTTY
# The names of files created and deleted a writer lists (the last ones), beside its counts of them.
MAX_LISTED = 1000
# Names tried for one rotated file before giving up (a folder full of this pattern's names).
_MAX_SEQUENCE = 10_000


def columns_for(n_joints: int, extra: tuple[str, ...] | list[str] = ()) -> list[str]:
    """Column names for ``n_joints`` joints (counted from 1), then ``extra``."""
    names = ["t"]
    for i in range(1, n_joints + 1):
        names.extend(field.format(i) for field in JOINT_FIELDS)
    return names + list(extra)


def joint_columns(formats: tuple[str, ...], n_joints: int) -> list[str]:
    """Per-joint column names from ``formats`` ("{}": the joint's number from 1), joint by joint:
    a driver's FEEDBACK, a controller's PROBES."""
    return [f.format(i) for i in range(1, n_joints + 1) for f in formats]


def joint_column(i: int, field: int) -> int:
    """Column index of ``field`` (Q_REF ... TAU) of joint ``i`` counted from 0."""
    return 1 + i * JOINT_STRIDE + field


@dataclass(frozen=True)
class TelemetryConfig:
    path: str = param("", doc="the recording written during the run; $VARS and strftime fields "
                              "(%Y%m%d-%H%M%S) are expanded, the strftime fields again for each rotated "
                              "file; never overwrites a file; empty: no telemetry")
    format: str = param("auto", choices=("auto", "mcap", "csv"),
                        doc="mcap (channels, indexed, for Foxglove and PlotJuggler) or csv (one line per tick); "
                            "auto: csv for a path ending in .csv, mcap otherwise")
    compression: str = param("zstd", choices=("zstd", "none"), doc="MCAP chunk compression")
    # le: three blocks are preallocated (locked in RAM under realtime.mlockall) and the writer holds a
    # block's CSV text twice while it joins it, ~1 kB a row for 2 joints: 100 000 rows is some 15 MB a
    # block and 100 MB at the writer's peak (more joints, more), and already one write per 250 s at 2.5 ms.
    chunk_rows: int = param(400, doc="rows per block handed to the writer thread "
                                     "(400 at 2.5 ms = one write per second)", ge=1, le=100_000)
    fsync: bool = param(False, doc="fsync after every block, so rows survive a power cut too")
    rotate_bytes: int = param(0, unit="bytes", doc="start a new file once the current one holds this many "
                                                   "bytes (checked between blocks: a file may exceed it by "
                                                   "one block); 0: never", ge=0)
    rotate_seconds: float = param(0.0, unit="s", doc="start a new file every this many seconds of run time "
                                                     "(ticks x period, at the first block boundary past each "
                                                     "multiple); 0: never", ge=0.0)
    keep: int = param(0, doc="files of this path's pattern kept in its folder, this run's and earlier "
                             "runs'; older ones are deleted, oldest first; 0: keep all", ge=0)


class CsvEncoder:
    """The CSV of a file: the header line, then one line per row; nothing after the last row."""

    suffix = ".csv"

    def __init__(self, columns):
        self._header = (",".join(columns) + "\n").encode("utf-8")

    def begin(self) -> bytes:
        return self._header

    def rows(self, rows: np.ndarray) -> bytes:
        return _format_rows(rows)

    def end(self, metadata: dict[str, dict[str, str]] | None = None) -> bytes:
        return b""


def _format_rows(rows: np.ndarray) -> bytes:
    """CSV lines for ``rows``; repr gives the shortest text that reads back as the same float."""
    parts = []
    for start in range(0, rows.shape[0], _FORMAT_SLICE):
        parts.extend(",".join(map(repr, r)) + "\n" for r in rows[start:start + _FORMAT_SLICE].tolist())
        os.sched_yield()  # releases the GIL, so a waiting tick takes it now, not in 5 ms
    return "".join(parts).encode("ascii")


class TelemetryWriter:
    """Rows of float64 into files, encoded (``encoder``; default CSV) and written off the control thread.

    ``path``: the file, created (an existing one is refused, see the module
    docstring); the header is written at once.  With ``strftime=True`` it is
    a pattern: its strftime fields are expanded when each file is opened
    (the folder's once, at the start).  ``columns``: the names, e.g. from
    :func:`columns_for`.  ``chunk_rows``: rows per block, i.e. per write.
    ``fsync``: fsync each block.  ``pool_blocks``: blocks preallocated; when
    the thread lags and all are queued, another is allocated (never a row
    dropped) and counted in ``extra_blocks``.  ``rotate_bytes``,
    ``rotate_seconds`` (needs a first column ``t``), ``keep``: as in
    :class:`TelemetryConfig`.  ``rows_written`` counts rows flushed to the
    files; ``files`` lists the files this writer created, oldest first
    (deleted ones included; the last MAX_LISTED, ``files_created`` counts
    them all), ``path`` is the one being written, ``deleted`` the files
    retention removed (likewise, ``files_deleted``) and ``delete_failures``
    what it could not remove or list (one line each, the last few).

    Each tick: fill ``writer.block[writer.row]`` (every column), then call
    :meth:`advance`.  Read ``writer.block`` again after advance: it changes
    when a full block is handed off.

    Raises ConfigError (one line, naming the path) when the file cannot be
    created: something already there, a missing folder, no permission;
    RtctlError when its header cannot be written.  A write error in the
    thread, or a rotated file that cannot be created, never reaches the tick:
    it sets ``failed`` (then ``error``, the RtctlError naming the file), the
    file is cut back to its last complete line, later rows are discarded,
    and :meth:`close` raises the error unless :meth:`take_error` took it first.
    """

    def __init__(self, path, columns, chunk_rows: int = 400, *, fsync: bool = False,
                 pool_blocks: int = 3, rotate_bytes: int = 0, rotate_seconds: float = 0.0, keep: int = 0,
                 strftime: bool = False, encoder=None):
        if chunk_rows < 1 or pool_blocks < 1:
            raise ValueError(f"chunk_rows and pool_blocks must be >= 1, got {chunk_rows}, {pool_blocks}")
        if rotate_bytes < 0 or keep < 0 or not rotate_seconds >= 0.0 or math.isinf(rotate_seconds):
            raise ValueError(f"rotate_bytes, rotate_seconds and keep must be finite and >= 0, got "
                             f"{rotate_bytes}, {rotate_seconds}, {keep}")
        self.columns = list(columns)
        if rotate_seconds and (not self.columns or self.columns[T_COLUMN] != "t"):
            raise ValueError("rotate_seconds needs the run time in the first column, 't'")
        self.fsync = fsync
        self.rotate_bytes, self.rotate_seconds, self.keep = rotate_bytes, float(rotate_seconds), keep
        self.row = 0
        self.extra_blocks = 0
        self.rows_written = 0
        # the last MAX_LISTED names, so an endless run's memory stays bounded; the counts are all of them
        self.files: collections.deque[str] = collections.deque(maxlen=MAX_LISTED)
        self.deleted: collections.deque[str] = collections.deque(maxlen=MAX_LISTED)
        self.files_created = 0
        self.files_deleted = 0
        self.delete_failures: collections.deque[str] = collections.deque(maxlen=10)
        self._encoder = CsvEncoder(self.columns) if encoder is None else encoder
        self._shape = (chunk_rows, len(self.columns))
        self._names = _Names(os.fspath(path), strftime)
        self._size = 0              # bytes of complete lines in the file: where a failed write is cut back to
        self._file_rows = 0         # rows in the current file
        self._next_rotation = math.nan   # run time at which the next file starts (rotate_seconds)
        self._t0 = math.nan              # run time of the first row
        self._kept: collections.deque[tuple[str, int, int]] = collections.deque()  # (name, dev, ino), oldest first
        self._dir = -1
        self._stream = False
        self.path = self._names.display(self._names.first())
        self._file = self._open_first()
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

    @classmethod
    def from_config(cls, cfg: TelemetryConfig, columns, *, pool_blocks: int = 3, encoder=None) -> TelemetryWriter:
        """The writer a run file's ``telemetry`` section asks for: ``$VARS`` expanded once, strftime
        fields at each file's opening; ``encoder`` the format's (default: CSV)."""
        return cls(os.path.expandvars(cfg.path), columns, cfg.chunk_rows, fsync=cfg.fsync,
                   pool_blocks=pool_blocks, rotate_bytes=cfg.rotate_bytes, rotate_seconds=cfg.rotate_seconds,
                   keep=cfg.keep, strftime=True, encoder=encoder)

    # --- opening ---------------------------------------------------------------

    def _open_first(self):
        names = self._names
        shown = self.path
        try:
            self._dir = os.open(names.folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as e:
            raise ConfigError(f"cannot create telemetry file {shown}: {_folder_problem(names.folder, e)}") from None
        try:
            return self._open_first_in_folder(shown)
        except BaseException:
            os.close(self._dir)
            self._dir = -1
            raise

    def _open_first_in_folder(self, shown: str):
        name = self._names.first()
        try:
            fd = os.open(name, _CREATE, FILE_MODE, dir_fd=self._dir)
        except FileExistsError:
            fd = self._open_stream(name, shown)     # a FIFO or a device; anything else is refused
        except OSError as e:
            raise ConfigError(f"cannot create telemetry file {shown}: {_reason(e)}") from None
        f = open(fd, "wb", buffering=0)     # unbuffered: see _write
        st = os.fstat(fd)
        try:
            self._size = _write_all(f, self._encoder.begin())
        except OSError as e:
            _close_quietly(f)
            if not self._stream:
                self._unlink_created(name, st)
            raise RtctlError(f"cannot write telemetry file {shown}: {_reason(e)}") from None
        if not self._stream:
            self._names.taken_first()
            self._kept.extend(self._earlier_files(name))
            self._created(shown, name, st)
        return f

    def _open_stream(self, name: str, shown: str) -> int:
        """The existing FIFO or character device at ``name``, opened as it is (not truncated)."""
        what = self._what_is_there(name)
        if what is not None:
            raise ConfigError(f"cannot create telemetry file {shown}: {what}")
        try:
            fd = os.open(name, _STREAM, dir_fd=self._dir)
        except OSError as e:
            raise ConfigError(f"cannot open telemetry file {shown}: {_reason(e)}") from None
        mode = os.fstat(fd).st_mode
        if not (stat.S_ISFIFO(mode) or stat.S_ISCHR(mode)):     # replaced since it was looked at
            os.close(fd)
            raise ConfigError(f"cannot create telemetry file {shown}: {_kind(mode)} is there now")
        self._stream = True
        return fd

    def _what_is_there(self, name: str) -> str | None:
        """Why the existing ``name`` cannot be written, or None for a FIFO or a character device."""
        try:
            st = os.stat(name, dir_fd=self._dir, follow_symlinks=False)
        except OSError as e:
            return f"something is there that cannot be looked at: {_reason(e)}"
        mode = st.st_mode
        if stat.S_ISFIFO(mode) or stat.S_ISCHR(mode):
            return None
        if stat.S_ISREG(mode):
            return (f"a file of {st.st_size} bytes is already there, and telemetry never overwrites one "
                    f"(move it away, or give telemetry.path strftime fields such as %Y%m%d-%H%M%S)")
        if stat.S_ISLNK(mode):
            try:
                target = printable(os.readlink(name, dir_fd=self._dir))
            except OSError:
                target = "?"
            return f"a symbolic link (to {target}) is there, and telemetry never follows one"
        return f"{_kind(mode)} is there, not a file telemetry can write"

    def _earlier_files(self, current: str) -> list[tuple[str, int, int]]:
        """Regular files of this pattern already in the folder (earlier runs), oldest first."""
        if not self.keep:
            return []
        found = []
        try:
            names = os.listdir(self._dir)
        except OSError as e:
            self.delete_failures.append(f"cannot list the folder {self._names.folder}: {_reason(e)}")
            return []
        for name in names:
            if name == current or not self._names.matches(name):
                continue
            try:
                st = os.stat(name, dir_fd=self._dir, follow_symlinks=False)
            except OSError:
                continue
            if stat.S_ISREG(st.st_mode):
                found.append((st.st_mtime_ns, name, st.st_dev, st.st_ino))
        return [(name, dev, ino) for _, name, dev, ino in sorted(found)]

    # --- the loop's side -------------------------------------------------------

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

    def flush(self) -> RtctlError | None:
        """Write the rows not yet handed off and wait until the thread has written every block; the
        file stays open (for :meth:`close`'s metadata).  Returns the write error not yet taken, if any."""
        if self._closed:
            return None
        self._hand_off_rest()
        written = threading.Event()
        self._full.put(written)
        written.wait()
        return self.take_error()

    def _hand_off_rest(self) -> None:
        if self.row:
            self._full.put((self.block, self.row))
            self.block = self._free.popleft() if self._free else self._grow()
            self.row = 0

    def close(self, metadata: dict[str, dict[str, str]] | None = None) -> None:
        """Write the rows not yet handed off, stop the thread, end and close the file.

        ``metadata``: named string maps the format keeps at the file's end (MCAP: Metadata records,
        such as the run's summary; CSV has nowhere to put them).  Safe to call twice.  Raises a
        pending write error.
        """
        if self._closed:
            return
        self._closed = True
        self._hand_off_rest()
        self._full.put(None)
        self.thread.join()
        self._end_file(metadata)
        try:
            self._file.close()
        except OSError as e:
            self._set_error(e)
        if self._dir >= 0:
            os.close(self._dir)
            self._dir = -1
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
            if isinstance(item, threading.Event):
                item.set()          # flush(): every block before it is written
                continue
            block, n = item
            if self._error is None:
                try:
                    self._store(block[:n])
                except Exception as e:      # noqa: BLE001 -- a thread that died would leave the loop filling blocks
                    self._fail(f"telemetry writer for {self.path} failed: {type(e).__name__}: {e}")
            self._free.append(block)

    def _store(self, rows: np.ndarray) -> None:
        if self._rotation_due(rows):
            self._rotate(float(rows[0, T_COLUMN]) if self.rotate_seconds else 0.0)
        if self._error is None:
            self._write(rows)

    def _write(self, rows: np.ndarray) -> None:
        if self.rotate_seconds and math.isnan(self._t0):
            self._t0 = float(rows[0, T_COLUMN])
            self._next_rotation = self._t0 + self.rotate_seconds
        try:
            # unbuffered: a failed write leaves no bytes behind in a buffer that a later flush or close
            # would append after the file has been cut back to complete lines
            written = _write_all(self._file, self._encoder.rows(rows))
            if self.fsync:
                os.fsync(self._file.fileno())
        except OSError as e:
            self._cut_back()
            self._set_error(e)
            return
        self._size += written
        self._file_rows += rows.shape[0]
        self.rows_written += rows.shape[0]

    def _rotation_due(self, rows: np.ndarray) -> bool:
        """A new file before ``rows``?  Never for a stream, nor for a file without a row yet."""
        if self._stream or not self._file_rows:
            return False
        if self.rotate_bytes and self._size >= self.rotate_bytes:
            return True
        return bool(self.rotate_seconds) and _reached(float(rows[0, T_COLUMN]), self._next_rotation)

    def _rotate(self, t: float) -> None:
        """Close the current file and go on in a new one, whose first row is at run time ``t``; failing,
        the fault, naming the new file."""
        if self.rotate_seconds:
            self._next_rotation = _next_multiple(self._t0, self.rotate_seconds, t)
        try:
            name, f = self._create_next()
        except _CreateFailed as failed:
            self._fail(f"cannot create telemetry file {failed.shown}: {failed.reason}")
            return
        st = os.fstat(f.fileno())
        if not self._end_file():       # the old file's trailer failed: the fault names it
            _close_quietly(f)
            self._unlink_created(name, st)
            return
        try:
            size = _write_all(f, self._encoder.begin())
        except OSError as e:
            _close_quietly(f)
            self._unlink_created(name, st)
            self._fail(f"writing telemetry file {self._names.display(name)} failed: {_reason(e)}")
            return
        old, old_path, self._file = self._file, self.path, f
        self.path, self._size, self._file_rows = self._names.display(name), size, 0
        try:
            old.close()
        except OSError as e:        # its rows were written; the OS's late complaint is still a fault
            self._fail(f"closing telemetry file {old_path} failed: {_reason(e)}")
        self._created(self.path, name, st)

    def _end_file(self, metadata: dict[str, dict[str, str]] | None = None) -> bool:
        """Write the format's trailer (MCAP: its index and footer) to the current file; False, with the
        fault set, if that failed.  Nothing after a failed write: the file ends at its last whole block."""
        if self._error is not None:
            return False
        try:
            data = self._encoder.end(metadata)
            if data:
                self._size += _write_all(self._file, data)
                if self.fsync:
                    os.fsync(self._file.fileno())
        except OSError as e:
            self._cut_back()
            self._set_error(e)
            return False
        return True

    def _create_next(self):
        """The next file: the pattern expanded now, a sequence number if that name is taken."""
        name = ""
        for name, stem, ext, n in self._names.candidates():
            try:
                fd = os.open(name, _CREATE, FILE_MODE, dir_fd=self._dir)
            except FileExistsError:
                continue                    # never overwritten, never followed: the next number
            except OSError as e:
                raise _CreateFailed(self._names.display(name), _reason(e)) from None
            self._names.taken(stem, ext, n)
            return name, open(fd, "wb", buffering=0)
        raise _CreateFailed(self._names.display(name), f"this name and {_MAX_SEQUENCE - 1} numbered ones "
                                                       f"before it are taken")

    def _created(self, shown: str, name: str, st: os.stat_result) -> None:
        """Count the new file ``name``, then delete what ``keep`` no longer keeps."""
        self.files.append(shown)
        self.files_created += 1
        if self.keep:
            self._kept.append((name, st.st_dev, st.st_ino))
            self._retain()

    def _retain(self) -> None:
        """Delete the oldest files of the pattern beyond ``keep`` (never the current one)."""
        if not self.keep:
            return
        while len(self._kept) > self.keep:
            name, dev, ino = self._kept.popleft()
            self._delete(name, dev, ino)

    def _delete(self, name: str, dev: int, ino: int) -> None:
        """Unlink ``name`` in the folder if it is still the regular file counted."""
        shown = self._names.display(name)
        try:
            st = os.stat(name, dir_fd=self._dir, follow_symlinks=False)
            if not stat.S_ISREG(st.st_mode) or (st.st_dev, st.st_ino) != (dev, ino):
                return                      # replaced since: not a file this writer counted
            os.unlink(name, dir_fd=self._dir)
        except FileNotFoundError:
            return                          # someone else removed it
        except OSError as e:
            self.delete_failures.append(f"cannot delete the old telemetry file {shown}: {_reason(e)}")
            return
        self.deleted.append(shown)
        self.files_deleted += 1

    def _unlink_created(self, name: str, created: os.stat_result) -> None:
        """Remove the file just created whose header could not be written: it holds nothing."""
        try:
            st = os.stat(name, dir_fd=self._dir, follow_symlinks=False)
            if stat.S_ISREG(st.st_mode) and (st.st_dev, st.st_ino) == (created.st_dev, created.st_ino):
                os.unlink(name, dir_fd=self._dir)
        except OSError:
            pass

    def _cut_back(self) -> None:
        """Drop the part of a block a failed write left (a full disk takes what fits, then refuses)."""
        try:
            os.ftruncate(self._file.fileno(), self._size)
        except OSError:
            pass        # a pipe or a device cannot be cut back; read_telemetry drops a partial last line

    def _set_error(self, e: OSError) -> None:
        self._fail(f"writing telemetry file {self.path} failed: {_reason(e)}")

    def _fail(self, message: str) -> None:
        if self._error is None:
            self._error = RtctlError(message)
            self.failed = True      # after _error: whoever sees the flag finds the error set


class _CreateFailed(Exception):
    def __init__(self, shown: str, reason: str):
        super().__init__(shown, reason)
        self.shown, self.reason = shown, reason


class _Names:
    """The file names of one telemetry path: the pattern, its expansion, sequence numbers, its regex.

    The folder is expanded once (the writer opens it once); the file name's stem
    and extension for each new file, the sequence number going between them.
    """

    def __init__(self, path: str, expand: bool):
        folder, base = os.path.split(path)
        if not base or base in (".", ".."):
            raise ConfigError(f"cannot create telemetry file {path}: it names a folder, not a file")
        self.expand = expand
        self.shown_folder = self._expand(folder)
        self.folder = self.shown_folder or "."
        self.stem, self.ext = os.path.splitext(base)
        self._regex = re.compile(_pattern_regex(self.stem, expand) + r"(?:\.[0-9]+)?"
                                 + _pattern_regex(self.ext, expand))
        self._last = ("", "", 0)    # the expanded stem and extension of the last file taken, its number
        self._first = self._expand(self.stem), self._expand(self.ext)

    def _expand(self, text: str) -> str:
        if not self.expand or "%" not in text:
            return text
        try:
            return time.strftime(text)
        except ValueError as e:
            raise ConfigError(f"telemetry path {printable(text)}: {e}") from None

    def first(self) -> str:
        """The first file's name (expanded when the writer was made)."""
        return "".join(self._first)

    def display(self, name: str) -> str:
        return os.path.join(self.shown_folder, name)

    def candidates(self):
        """(name, stem, ext, number) for a new file now: the expansion, then with .1, .2, ..., going on
        after the last number taken for the same expansion, so numbers never repeat in a run."""
        stem, ext = self._expand(self.stem), self._expand(self.ext)
        start = self._last[2] + 1 if (stem, ext) == self._last[:2] else 0
        for n in range(start, start + _MAX_SEQUENCE):
            yield (f"{stem}.{n}{ext}" if n else stem + ext), stem, ext, n

    def taken(self, stem: str, ext: str, n: int) -> None:
        self._last = (stem, ext, n)

    def taken_first(self) -> None:
        self._last = (*self._first, 0)

    def matches(self, name: str) -> bool:
        return self._regex.fullmatch(name) is not None


# strftime fields as the text they expand to (glibc, the C locale's digits); others match any text
_FIELD_TEXT = {
    "Y": r"[0-9]{4}", "G": r"[0-9]{4}", "C": r"[0-9]{2}", "y": r"[0-9]{2}", "g": r"[0-9]{2}", "m": r"[0-9]{2}",
    "d": r"[0-9]{2}", "H": r"[0-9]{2}", "I": r"[0-9]{2}", "M": r"[0-9]{2}", "S": r"[0-9]{2}", "U": r"[0-9]{2}",
    "W": r"[0-9]{2}", "V": r"[0-9]{2}", "j": r"[0-9]{3}", "u": r"[0-9]", "w": r"[0-9]", "s": r"[0-9]+",
    "e": r"[ 0-9][0-9]", "F": r"[0-9]{4}-[0-9]{2}-[0-9]{2}", "T": r"[0-9]{2}:[0-9]{2}:[0-9]{2}",
    "R": r"[0-9]{2}:[0-9]{2}", "z": r"[+-][0-9]{4}", "%": "%",
}
_FIELD = re.compile(r"%([-_0^#]*[0-9]*[EO]?)(.)", re.DOTALL)


def _pattern_regex(text: str, expand: bool) -> str:
    """A regex for the names ``time.strftime(text)`` gives at any time (``text`` itself without ``expand``)."""
    if not expand:
        return re.escape(text)
    out, pos = [], 0
    for m in _FIELD.finditer(text):
        out.append(re.escape(text[pos:m.start()]))
        flags, field = m.groups()
        out.append(_FIELD_TEXT.get(field, "[^/]+?") if not flags else "[^/]+?")
        pos = m.end()
    out.append(re.escape(text[pos:]))
    return "".join(out)


def _reached(t: float, at: float) -> bool:
    """``t >= at`` but for rounding: ``k * period`` may land a hair below a multiple of the interval."""
    return t >= at - 1e-9 * max(1.0, abs(at))


def _next_multiple(t0: float, interval: float, t: float) -> float:
    """The first ``t0 + i * interval`` that ``t`` has not :func:`_reached`: the run's own grid, which a
    rotation by size does not shift."""
    i = math.floor((t - t0) / interval + 1e-9) + 1
    return t0 + i * interval


def _reason(e: OSError) -> str:
    return e.strerror or str(e)


def _folder_problem(folder: str, e: OSError) -> str:
    if e.errno == errno.ENOENT:
        return f"the folder {folder} does not exist"
    if e.errno == errno.ENOTDIR:
        return f"{folder} is not a folder"
    return f"the folder {folder}: {_reason(e)}"


def _kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISLNK, "a symbolic link"), (stat.S_ISREG, "a file"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device")):
        if test(mode):
            return kind
    return "something that is not a file"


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
