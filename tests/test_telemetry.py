"""Telemetry: rows go to a CSV file off the control thread, none lost, crash-safe."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime.config import load_run
from rtctl.runtime.telemetry import (
    Q_REF,
    TAU,
    TelemetryConfig,
    TelemetryWriter,
    columns_for,
    joint_column,
    read_telemetry,
)

from support import skip_without_a_private_tmpfs, wait_for

REPO = Path(__file__).resolve().parents[1]


def write_rows(writer: TelemetryWriter, rows: np.ndarray) -> None:
    """What the control loop does each tick: fill the current row, then advance."""
    for values in rows:
        writer.block[writer.row] = values
        writer.advance()


def numbered_rows(n_rows: int, n_cols: int) -> np.ndarray:
    """Row r holds r, r + 1/3, ... : distinct, and not exact in short decimal text."""
    return np.arange(n_rows)[:, None] + np.arange(n_cols)[None, :] / 3.0


def test_columns_are_grouped_per_joint_then_extra():
    assert columns_for(2, ("loop_us",)) == [
        "t",
        "q1_ref", "q1_meas", "dq1_meas", "q1_true", "dq1_true", "tau1_cmd", "tau1",
        "q2_ref", "q2_meas", "dq2_meas", "q2_true", "dq2_true", "tau2_cmd", "tau2",
        "loop_us"]


def test_joint_column_indexes_columns_for():
    columns = columns_for(3)
    assert columns[joint_column(0, Q_REF)] == "q1_ref"
    assert columns[joint_column(2, TAU)] == "tau3"


def test_header_and_rows_round_trip_exactly(tmp_path):
    path = tmp_path / "run.csv"
    columns = columns_for(1, ("x",))
    rows = np.random.default_rng(1).normal(size=(5, len(columns))) * 10.0 ** np.arange(-4, 5)
    rows[0, 1], rows[1, 2] = np.nan, np.inf
    with TelemetryWriter(path, columns) as writer:
        write_rows(writer, rows)
    got_columns, got = read_telemetry(path)
    assert got_columns == columns
    np.testing.assert_array_equal(got, rows)


def test_rows_across_several_chunks_are_all_there_in_order(tmp_path):
    path = tmp_path / "run.csv"
    rows = numbered_rows(1003, 4)
    with TelemetryWriter(path, list("abcd"), chunk_rows=10) as writer:
        write_rows(writer, rows)
    np.testing.assert_array_equal(read_telemetry(path)[1], rows)


def test_a_file_with_only_the_header_reads_as_no_rows(tmp_path):
    path = tmp_path / "run.csv"
    TelemetryWriter(path, ["t", "q1"]).close()
    columns, rows = read_telemetry(path)
    assert columns == ["t", "q1"] and rows.shape == (0, 2)


def test_close_twice_is_safe(tmp_path):
    writer = TelemetryWriter(tmp_path / "run.csv", ["t"])
    write_rows(writer, numbered_rows(3, 1))
    writer.close()
    writer.close()
    assert read_telemetry(tmp_path / "run.csv")[1].shape == (3, 1)


def test_a_full_pool_grows_instead_of_dropping_rows(tmp_path):
    # The file is a pipe nobody reads yet: the writer thread blocks once the
    # pipe's buffer is full, so the blocks the loop hands off pile up.
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    rows = numbered_rows(5000, 3)
    writer = TelemetryWriter(fifo, ["a", "b", "c"], chunk_rows=10, pool_blocks=2)
    write_rows(writer, rows)
    assert writer.extra_blocks > 0
    os.set_blocking(reader, True)
    received = []
    drain = threading.Thread(target=lambda: received.extend(iter(lambda: os.read(reader, 65536), b"")))
    drain.start()
    writer.close()
    drain.join()
    os.close(reader)
    copy = tmp_path / "copy.csv"
    copy.write_bytes(b"".join(received))
    np.testing.assert_array_equal(read_telemetry(copy)[1], rows)


CHILD = textwrap.dedent("""\
    import sys, time
    from rtctl.runtime.telemetry import TelemetryWriter
    writer = TelemetryWriter(sys.argv[1], ["t", "q1", "q2"], chunk_rows=10)
    k = 0
    def tick():
        global k
        writer.block[writer.row] = (k, k / 3.0, -k / 7.0)
        writer.advance()
        k += 1
    for _ in range(55):                 # 5 full blocks, 5 rows still in the block
        tick()
    while writer.rows_written < 50:     # wait until the thread has flushed them
        time.sleep(0.001)
    print("flushed", flush=True)
    while True:                         # keep writing: the kill lands mid-stream
        tick()
        if writer.row == 0:
            time.sleep(0.0005)
    """)


def test_sigkill_leaves_every_flushed_row_and_only_complete_lines(tmp_path):
    path = tmp_path / "run.csv"
    # run in tmp_path: a checkout in the working directory would shadow the installed rtctl
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, cwd=tmp_path,
                             text=True)
    try:
        assert child.stdout.readline() == "flushed\n"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    columns, rows = read_telemetry(path)  # raises if a complete line does not parse
    assert columns == ["t", "q1", "q2"]
    assert rows.shape[0] >= 50
    k = np.arange(rows.shape[0])
    np.testing.assert_array_equal(rows, np.column_stack([k, k / 3.0, -k / 7.0]))


def test_read_drops_a_truncated_last_line(tmp_path):
    path = tmp_path / "run.csv"
    path.write_text("t,q1\n0.0,1.5\n0.0025,1.2")
    np.testing.assert_array_equal(read_telemetry(path)[1], [[0.0, 1.5]])


def test_unwritable_path_is_one_line_naming_it(tmp_path):
    path = tmp_path / "no_such_dir" / "run.csv"
    with pytest.raises(RtctlError) as info:
        TelemetryWriter(path, ["t"])
    message = str(info.value)
    assert "\n" not in message and str(path) in message


def test_full_disk_at_open_is_one_line_naming_it():
    with pytest.raises(RtctlError, match=r"^cannot write telemetry file /dev/full: No space left on device$"):
        TelemetryWriter("/dev/full", ["t"])


def test_write_error_in_the_thread_is_raised_by_close(tmp_path):
    # A pipe whose reader has gone: the thread's write fails with EPIPE.
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    writer = TelemetryWriter(fifo, ["t"], chunk_rows=4)
    os.close(reader)
    write_rows(writer, numbered_rows(4, 1))
    with pytest.raises(RtctlError, match=f"^writing telemetry file {fifo} failed: Broken pipe$"):
        writer.close()


def test_write_error_in_the_thread_sets_failed_and_advance_never_raises(tmp_path):
    # The loop reads the flag each tick; an exception out of advance would skip its safe stop.
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    writer = TelemetryWriter(fifo, ["t"], chunk_rows=1)
    os.close(reader)

    def advance_once() -> bool:
        writer.block[writer.row] = 0.0
        writer.advance()          # hands a block off each time; must not raise
        return writer.failed
    assert wait_for(advance_once, timeout=30.0, poll=1e-4)
    assert str(writer.error) == f"writing telemetry file {fifo} failed: Broken pipe"
    with pytest.raises(RtctlError, match="Broken pipe"):
        writer.close()            # not taken: close reports it


def test_a_write_error_taken_is_not_raised_again_by_close(tmp_path):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    writer = TelemetryWriter(fifo, ["t"], chunk_rows=1)
    os.close(reader)
    writer.block[writer.row] = 0.0
    writer.advance()
    assert wait_for(lambda: writer.failed, timeout=30.0)
    assert "Broken pipe" in str(writer.take_error())
    assert writer.take_error() is None      # once: whoever took it reports it (the loop, as a fault)
    writer.close()


# Writes telemetry in a private mount namespace onto a 64 KiB tmpfs, a real full disk (ENOSPC), and
# copies the file out before the namespace, and the tmpfs with it, goes away.
FULL_DISK_CHILD = textwrap.dedent("""\
    import shutil, sys, time
    from rtctl.runtime.telemetry import TelemetryWriter
    disk, out = sys.argv[1], sys.argv[2]
    writer = TelemetryWriter(disk + "/run.csv", ["t", "q1", "q2"], chunk_rows=100)
    k = 0
    while not writer.failed:
        writer.block[writer.row] = (k, k / 3.0, -k / 7.0)
        writer.advance()
        k += 1
        if writer.row == 0:
            time.sleep(0.001)       # lets the writer thread run
    print(writer.error, flush=True)
    writer.take_error()
    writer.close()
    shutil.copy(disk + "/run.csv", out)
    """)


def test_a_full_disk_sets_failed_and_leaves_complete_lines_only(tmp_path):
    disk, out = tmp_path / "disk", tmp_path / "run.csv"
    disk.mkdir()
    skip_without_a_private_tmpfs(disk)
    script = f'mount -t tmpfs -o size=64k tmpfs "{disk}" && exec "{sys.executable}" -c "$0" "{disk}" "{out}"'
    done = subprocess.run(["unshare", "--mount", "--propagation", "private", "sh", "-c", script, FULL_DISK_CHILD],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"writing telemetry file {disk}/run.csv failed: No space left on device"
    data = out.read_bytes()
    assert data.endswith(b"\n") and len(data) < 64 * 1024  # cut back to the last complete block
    columns, rows = read_telemetry(out)
    k = np.arange(rows.shape[0])
    assert rows.shape[0] > 0 and rows.shape[0] % 100 == 0
    np.testing.assert_array_equal(rows, np.column_stack([k, k / 3.0, -k / 7.0]))


def test_chunk_rows_has_an_upper_bound():
    with pytest.raises(ConfigError, match="chunk_rows"):
        load_run(REPO / "config" / "default.yaml", ["telemetry.chunk_rows=100001"])


def test_config_defaults_mean_no_telemetry():
    cfg = TelemetryConfig()
    assert (cfg.path, cfg.chunk_rows, cfg.fsync) == ("", 400, False)
