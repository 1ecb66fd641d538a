"""Telemetry: rows go to CSV files off the control thread, none lost, crash-safe, never over an
existing file; rotated by size and by run time, the oldest deleted beyond a retention count."""
from __future__ import annotations

import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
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

from support import CONFIG, RTCTL, skip_without_a_private_tmpfs, wait_for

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
    assert (cfg.rotate_bytes, cfg.rotate_seconds, cfg.keep) == (0, 0.0, 0)      # one file, nothing deleted


# --- files: created, never overwritten, never through a link ----------------------------------------

def test_the_file_is_created_mode_0640_less_the_umask(tmp_path):
    path = tmp_path / "run.csv"
    TelemetryWriter(path, ["t"]).close()
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o640 & ~umask


def test_an_existing_file_is_refused_before_anything_is_written_and_kept_as_it_was(tmp_path):
    path = tmp_path / "run.csv"
    path.write_text("the last run's evidence\n")
    with pytest.raises(ConfigError) as info:
        TelemetryWriter(path, ["t", "q1"])
    message = str(info.value)
    assert message.startswith(f"cannot create telemetry file {path}: a file of 24 bytes is already there, "
                              f"and telemetry never overwrites one")
    assert "\n" not in message
    assert path.read_text() == "the last run's evidence\n"


@pytest.mark.parametrize("target_exists", [True, False], ids=["to a file", "dangling"])
def test_a_symlink_is_refused_and_its_target_is_untouched(tmp_path, target_exists):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    target = elsewhere / "precious.csv"
    if target_exists:
        target.write_text("precious\n")
    link = tmp_path / "run.csv"
    link.symlink_to(target)
    with pytest.raises(ConfigError, match=re.escape(f"cannot create telemetry file {link}: a symbolic link "
                                                    f"(to {target}) is there, and telemetry never follows one")):
        TelemetryWriter(link, ["t"])
    assert link.is_symlink()
    if target_exists:
        assert target.read_text() == "precious\n"
    else:
        assert not target.exists()          # not created through the link either


def test_a_directory_at_the_path_is_refused_naming_it(tmp_path):
    (tmp_path / "run.csv").mkdir()
    with pytest.raises(ConfigError, match=re.escape(f"telemetry file {tmp_path / 'run.csv'}: a directory is "
                                                    f"there")):
        TelemetryWriter(tmp_path / "run.csv", ["t"])


def test_a_missing_folder_is_one_line_naming_it(tmp_path):
    with pytest.raises(ConfigError, match=re.escape(f"cannot create telemetry file {tmp_path}/no/run.csv: the "
                                                    f"folder {tmp_path}/no does not exist") + "$"):
        TelemetryWriter(tmp_path / "no" / "run.csv", ["t"])


@pytest.fixture
def locked_folder():
    """A folder that everybody may enter and only its owner write, outside pytest's private (0700) tree."""
    top = Path(tempfile.mkdtemp(prefix="rtctl-locked-"))
    top.chmod(0o755)
    folder = top / "locked"
    folder.mkdir(mode=0o755)
    if os.geteuid() != 0:
        folder.chmod(0o555)
    yield folder
    folder.chmod(0o755)
    shutil.rmtree(top)


def test_a_folder_without_write_permission_is_one_line_naming_the_file(locked_folder):
    # root writes anywhere: a forked child drops to nobody (uid 65534)
    folder = locked_folder
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:                                   # the child: report in one line, exit without cleanup
        try:
            if os.geteuid() == 0:
                os.setgid(65534)
                os.setuid(65534)
            TelemetryWriter(folder / "run.csv", ["t"]).close()
            os.write(write_end, b"no error")
        except BaseException as e:                 # noqa: BLE001 -- whatever it is, the parent shows it
            os.write(write_end, f"{type(e).__name__} {e}".encode())
        finally:
            os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as f:
        said = f.read().decode()
    os.waitpid(pid, 0)
    assert said == f"ConfigError cannot create telemetry file {folder}/run.csv: Permission denied"
    assert not (folder / "run.csv").exists()


def test_a_fifo_is_a_stream_that_never_rotates(tmp_path):
    # a reader process (the runner's "telemetry into a pipe") takes everything, in one stream
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    received = []
    writer = TelemetryWriter(fifo, ["t", "a"], chunk_rows=10, rotate_bytes=1, keep=1)
    os.set_blocking(reader, True)
    drain = threading.Thread(target=lambda: received.extend(iter(lambda: os.read(reader, 65536), b"")))
    drain.start()
    write_rows(writer, numbered_rows(100, 2))
    writer.close()
    drain.join()
    os.close(reader)
    assert not writer.files and not writer.deleted and writer.files_created == 0 and fifo.exists()
    assert b"".join(received).count(b"t,a\n") == 1


# --- rotation -----------------------------------------------------------------------------------------

def read_files(paths) -> tuple[list[list[str]], list[np.ndarray]]:
    """Each file read on its own (read_telemetry raises for a file that is not complete and readable)."""
    read = [read_telemetry(p) for p in paths]
    return [c for c, _ in read], [r for _, r in read]


def test_rotation_by_size_gives_whole_files_each_with_its_header_and_rows_running_on(tmp_path):
    path = tmp_path / "run.csv"
    columns = ["t", "a", "b"]
    rows = numbered_rows(1000, 3)
    with TelemetryWriter(path, columns, chunk_rows=10, rotate_bytes=2000) as writer:
        write_rows(writer, rows)
    names = [Path(p).name for p in writer.files]
    assert names[:3] == ["run.csv", "run.1.csv", "run.2.csv"] and len(names) == writer.files_created > 5
    assert sorted(os.listdir(tmp_path)) == sorted(names)
    got_columns, parts = read_files(writer.files)
    assert all(c == columns for c in got_columns)
    np.testing.assert_array_equal(np.concatenate(parts), rows)      # not a row lost, split or repeated
    assert all(part.shape[0] % 10 == 0 for part in parts)           # rotated at block boundaries only
    block_bytes = max(len(_text(rows[i:i + 10])) for i in range(0, 1000, 10))
    for p in list(writer.files)[:-1]:                               # each reached the size, by less than a block
        assert 2000 <= os.path.getsize(p) < 2000 + block_bytes


def _text(rows: np.ndarray) -> bytes:
    return "".join(",".join(map(repr, r)) + "\n" for r in rows.tolist()).encode()


def tick_rows(n_rows: int, period: float = 0.0025) -> np.ndarray:
    """The loop's rows: t = k * period in the first column."""
    k = np.arange(n_rows)
    return np.column_stack([k * period, k / 3.0])


def test_rotation_by_run_time_starts_each_file_at_a_multiple_of_the_interval(tmp_path):
    # 1 s at 2.5 ms is 400 ticks: ten blocks of 40; the t column, not the wall clock, decides
    path = tmp_path / "run.csv"
    rows = tick_rows(2000)
    with TelemetryWriter(path, ["t", "x"], chunk_rows=40, rotate_seconds=1.0) as writer:
        write_rows(writer, rows)
    assert [Path(p).name for p in writer.files] == ["run.csv", "run.1.csv", "run.2.csv", "run.3.csv", "run.4.csv"]
    _, parts = read_files(writer.files)
    assert [part.shape[0] for part in parts] == [400] * 5
    assert [part[0, 0] for part in parts] == [rows[400 * i, 0] for i in range(5)]
    np.testing.assert_array_equal(np.concatenate(parts), rows)


def test_rotation_by_time_keeps_to_its_grid_when_size_rotates_in_between(tmp_path):
    # blocks of 0.1 s; time rotation every 1 s; the size rotates after about 0.35 s of rows
    rows = tick_rows(1600)
    with TelemetryWriter(tmp_path / "run.csv", ["t", "x"], chunk_rows=40, rotate_seconds=1.0,
                         rotate_bytes=4000) as writer:
        write_rows(writer, rows)
    _, parts = read_files(writer.files)
    starts = [round(part[0, 0], 6) for part in parts]
    assert 1.0 in starts and 2.0 in starts and 3.0 in starts            # the grid is the run's, not the files'
    np.testing.assert_array_equal(np.concatenate(parts), rows)


def test_the_strftime_pattern_is_expanded_at_each_file_with_a_number_when_the_name_repeats(tmp_path, monkeypatch):
    clock = {"now": "20261215-101500"}
    real = time.strftime
    monkeypatch.setattr(time, "strftime", lambda fmt, *a: fmt.replace("%Y%m%d-%H%M%S", clock["now"])
                        if not a else real(fmt, *a))
    pattern = str(tmp_path / "telemetry-%Y%m%d-%H%M%S.csv")
    writer = TelemetryWriter(pattern, ["t", "x"], chunk_rows=10, rotate_seconds=0.025, strftime=True)
    rows = tick_rows(60)
    for i, when in enumerate(["101500", "101500", "101500", "101501", "101501", "101502"]):
        clock["now"] = "20261215-" + when
        write_rows(writer, rows[10 * i:10 * i + 10])
        assert wait_for(lambda i=i: writer.rows_written == 10 * i + 10, timeout=30.0)
    writer.close()
    assert [Path(p).name for p in writer.files] == [
        "telemetry-20261215-101500.csv", "telemetry-20261215-101500.1.csv", "telemetry-20261215-101500.2.csv",
        "telemetry-20261215-101501.csv", "telemetry-20261215-101501.1.csv", "telemetry-20261215-101502.csv"]
    np.testing.assert_array_equal(np.concatenate(read_files(writer.files)[1]), rows)


def test_a_rotated_name_taken_by_a_file_or_a_link_is_skipped_never_written(tmp_path):
    (tmp_path / "run.1.csv").write_text("someone else's\n")
    target = tmp_path / "elsewhere.txt"
    target.write_text("precious\n")
    (tmp_path / "run.2.csv").symlink_to(target)
    rows = tick_rows(30)
    with TelemetryWriter(tmp_path / "run.csv", ["t", "x"], chunk_rows=10, rotate_seconds=0.025) as writer:
        write_rows(writer, rows)
    assert [Path(p).name for p in writer.files] == ["run.csv", "run.3.csv", "run.4.csv"]
    assert (tmp_path / "run.1.csv").read_text() == "someone else's\n"
    assert (tmp_path / "run.2.csv").is_symlink() and target.read_text() == "precious\n"
    np.testing.assert_array_equal(np.concatenate(read_files(writer.files)[1]), rows)


def test_a_next_file_that_cannot_be_created_is_the_write_fault_naming_it(tmp_path):
    # The folder goes away under the run (its file moved out, the folder removed): no new file can be made
    # in it, even by root.  The rows already written stay in the file, which stays complete.
    folder = tmp_path / "run"
    folder.mkdir()
    writer = TelemetryWriter(folder / "tel.csv", ["t", "x"], chunk_rows=10, rotate_seconds=0.025)
    rows = tick_rows(30)
    write_rows(writer, rows[:10])
    assert wait_for(lambda: writer.rows_written == 10, timeout=30.0)
    os.rename(folder / "tel.csv", tmp_path / "tel.csv")
    folder.rmdir()
    write_rows(writer, rows[10:])
    assert wait_for(lambda: writer.failed, timeout=30.0)
    assert str(writer.error) == f"cannot create telemetry file {folder}/tel.1.csv: No such file or directory"
    with pytest.raises(RtctlError, match="tel.1.csv"):
        writer.close()
    np.testing.assert_array_equal(read_telemetry(tmp_path / "tel.csv")[1], rows[:10])


# --- retention ------------------------------------------------------------------------------------

def test_keep_deletes_the_oldest_files_of_the_run(tmp_path):
    rows = tick_rows(100)
    with TelemetryWriter(tmp_path / "run.csv", ["t", "x"], chunk_rows=10, rotate_seconds=0.025,
                         keep=3) as writer:
        write_rows(writer, rows)
    files = list(writer.files)
    assert len(files) == writer.files_created == 10
    assert sorted(os.listdir(tmp_path)) == sorted(Path(p).name for p in files[-3:])
    assert list(writer.deleted) == files[:-3] and writer.files_deleted == 7 and not writer.delete_failures
    np.testing.assert_array_equal(np.concatenate(read_files(files[-3:])[1]), rows[70:])


def test_keep_counts_earlier_runs_files_of_the_pattern_and_deletes_nothing_else(tmp_path):
    folder = tmp_path / "state"
    folder.mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    outside = elsewhere / "telemetry-20200101-000000.csv"
    outside.write_text("the link's target\n")
    earlier = ["telemetry-20240101-000000.csv", "telemetry-20240101-000000.1.csv", "telemetry-20240102-120000.csv"]
    for age, name in enumerate(reversed(earlier)):            # the first is the oldest
        (folder / name).write_text("t\n")
        os.utime(folder / name, (1e9 - age * 1000, 1e9 - age * 1000))
    (folder / "telemetry-20190101-000000.csv").symlink_to(outside)      # old, matching, but a link
    (folder / "telemetry-20190101-000001.csv").mkdir()                  # old, matching, but a directory
    (folder / "notes.csv").write_text("mine\n")                         # not the pattern
    (folder / "telemetry-latest.csv").write_text("mine too\n")          # not the pattern either
    (tmp_path / "telemetry-20000101-000000.csv").write_text("outside the folder\n")
    os.utime(folder / "notes.csv", (1, 1))
    pattern = str(folder / "telemetry-%Y%m%d-%H%M%S.csv")
    writer = TelemetryWriter(pattern, ["t", "x"], chunk_rows=10, keep=3, strftime=True)
    write_rows(writer, tick_rows(10))
    writer.close()
    # this run's file and the two newest earlier ones stay; the oldest earlier one went
    assert list(writer.deleted) == [str(folder / earlier[0])]
    left = set(os.listdir(folder))
    assert left == set(earlier[1:]) | {Path(writer.files[0]).name, "telemetry-20190101-000000.csv",
                                       "telemetry-20190101-000001.csv", "notes.csv", "telemetry-latest.csv"}
    assert outside.read_text() == "the link's target\n"
    assert (tmp_path / "telemetry-20000101-000000.csv").exists()


def test_keep_without_rotation_trims_earlier_runs_at_the_start(tmp_path):
    for i in range(5):
        (tmp_path / f"run.{i + 1}.csv").write_text("t\n")
        os.utime(tmp_path / f"run.{i + 1}.csv", (1e9 + i, 1e9 + i))
    with TelemetryWriter(tmp_path / "run.csv", ["t"], keep=2) as writer:
        assert sorted(os.listdir(tmp_path)) == ["run.5.csv", "run.csv"]
    assert list(writer.files) == [str(tmp_path / "run.csv")] and writer.files_deleted == 4


def test_daemon_config_rotates_and_keeps_a_bounded_number_of_files():
    tel = load_run(CONFIG / "daemon.yaml").telemetry
    assert tel.rotate_bytes > 0 and tel.keep > 0
    assert tel.keep * (tel.rotate_bytes + 2 * 1024 * tel.chunk_rows) < 8 * 2 ** 30      # under 8 GiB on disk


def test_rotation_keys_are_checked():
    for bad in ("telemetry.rotate_bytes=-1", "telemetry.keep=-1", "telemetry.rotate_seconds=-0.5",
                "telemetry.rotate_seconds=.inf"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            load_run(REPO / "config" / "default.yaml", [bad])


# --- a real run killed: every file complete, every flushed row there --------------------------------

# rtctl run on the simulated clock (as fast as it goes, some 30 000 ticks a second: no tick is skipped,
# so the rows are every k), the file named by the daemon's strftime pattern, rotating every 5 s of run
# time (2000 ticks, 20 blocks of 100), keeping 4 files.
KILLED_RUN = ["run", str(CONFIG / "default.yaml"), "--duration", "inf", "--set", "driver.backend=analytic",
              "--set", "telemetry.chunk_rows=100", "--set", "telemetry.rotate_seconds=5", "--set", "telemetry.keep=4"]


def test_sigkill_of_a_rotating_run_leaves_each_file_complete_and_every_flushed_row(tmp_path):
    folder = tmp_path / "tel"
    folder.mkdir()
    cmd = [*RTCTL, *KILLED_RUN, "--telemetry", str(folder / "tel-%Y%m%d-%H%M%S.csv")]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def rotated_past_keep() -> bool:
        assert proc.poll() is None, f"rtctl exited ({proc.returncode}): {proc.stderr.read()}"
        names = os.listdir(folder)
        assert all(size(folder / n) < 4_000_000 for n in names), "a file grew past 2000 rows: no rotation"
        # retention has run (the file that began at t = 0 is gone) and 4 files are there
        return len(names) >= 4 and not any(first_t(folder / n) == 0.0 for n in names)
    try:
        assert wait_for(rotated_past_keep, timeout=120.0, poll=0.01), os.listdir(folder)
    finally:
        proc.send_signal(signal.SIGKILL)         # mid-stream: the loop never waits on the simulated clock
        proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    names = sorted(os.listdir(folder))
    assert 4 <= len(names) <= 5                 # 5: killed between a file's creation and the oldest's deletion
    assert all(re.fullmatch(r"tel-[0-9]{8}-[0-9]{6}(\.[0-9]+)?\.csv", n) for n in names), names
    read = [read_telemetry(folder / n) for n in names]        # each complete and readable on its own
    columns = read[0][0]
    assert columns[:2] == ["t", "q1_ref"] and all(c == columns for c, _ in read)
    parts = sorted((rows for _, rows in read if rows.shape[0]), key=lambda rows: rows[0, 0])
    k = np.rint(np.concatenate([rows[:, 0] for rows in parts]) / 0.0025)
    np.testing.assert_array_equal(np.diff(k), 1.0)            # every tick, across the files: none lost or repeated
    assert [np.rint(rows[0, 0] / 0.0025) % 2000 for rows in parts] == [0.0] * len(parts)  # a file each 5 s
    assert [rows.shape[0] for rows in parts[:-1]] == [2000] * (len(parts) - 1)              # whole files


def size(path: Path) -> int:
    """Bytes in the file, 0 if it went away (retention) meanwhile."""
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0


def first_t(path: Path) -> float | None:
    """The t of a file's first row, None if it has none yet or went away (retention) meanwhile."""
    try:
        rows = read_telemetry(path)[1]
    except RtctlError:
        return None
    return float(rows[0, 0]) if rows.shape[0] else None
