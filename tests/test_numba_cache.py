"""Numba's cache is never fatal (rtctl/numba_cache.py), and the commands that run no tick compile nothing.

Every run is a real ``rtctl`` process with its own NUMBA_CACHE_DIR (or none) and real cache files,
damaged the way a power cut or a full disk leaves them.  Taking away every writable location as
root needs a private mount namespace with the package folders bound read-only (``unshare``);
where that is refused, those tests are skipped.  The location chooser's refusals of a private
directory are checked in this process: they are file checks alone, no numba.
"""
from __future__ import annotations

import os
import shutil
import stat
import subprocess
import tempfile
from functools import cache
from pathlib import Path

import pytest

import rtctl
import rtctl.drivers
from rtctl.numba_cache import choose

from support import CONFIG, RTCTL

DEFAULT = str(CONFIG / "default.yaml")
# the cheapest full run to compile (pymunk plant, PID: a dozen kernels, a few seconds cold)
RUN = ["run", DEFAULT, "--duration", "0.05", "--set", f"controller={CONFIG / 'controllers' / 'pid.yaml'}"]
CHECK = ["check", DEFAULT]
GARBAGE = b"\x00not a pickle\xff" * 40
TIMEOUT = 600   # a cold compile on a loaded 2-core VM


def environment(**settings: str | None) -> dict:
    """This process's environment without any NUMBA_ setting, then ``settings`` (None: unset)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    for key, value in settings.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def run_rtctl(args, env: dict, cwd: Path, prefix: list[str] = ()) -> subprocess.CompletedProcess:
    return subprocess.run([*prefix, *RTCTL, *args], env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=TIMEOUT)


def cache_files(root: Path) -> dict[str, tuple[int, int, int]]:
    """Every index and data file under ``root``: inode, mtime and size (numba rewrites a file by
    replacing it, so an unchanged inode means no kernel was saved: every one was a cache hit)."""
    files = {}
    for path in root.rglob("*"):
        if path.suffix in (".nbi", ".nbc"):
            st = path.stat()
            files[str(path.relative_to(root))] = (st.st_ino, st.st_mtime_ns, st.st_size)
    return files


def warnings_of(result: subprocess.CompletedProcess) -> list[str]:
    """The run's stderr lines, asserted to be rtctl warnings only (no traceback, no error)."""
    lines = result.stderr.splitlines()
    assert "Traceback" not in result.stderr, result.stderr
    assert all(line.startswith("rtctl: warning: ") for line in lines), result.stderr
    return lines


def a_regular_file(tmp_path: Path) -> Path:
    """A regular file: no one, not even root, can create a directory under it."""
    path = tmp_path / "a-file"
    path.write_text("not a directory\n")
    return path


# ---------------------------------------------------------------------------- a damaged cache
@pytest.fixture(scope="module")
def warm_cache(tmp_path_factory) -> Path:
    """A cache filled by one real run, copied by each test that damages it."""
    root = tmp_path_factory.mktemp("warm") / "numba"
    result = run_rtctl(RUN, environment(NUMBA_CACHE_DIR=str(root)), root.parent)
    assert result.returncode == 0, result.stderr
    assert cache_files(root)
    return root


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _garbage(path: Path) -> None:
    path.write_bytes(GARBAGE)


def _half(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


@pytest.mark.parametrize("pattern, damage", [
    ("*.nbi", _empty), ("*.nbi", _garbage), ("*.nbc", _empty), ("*.nbc", _half), ("*.nbc", _garbage),
], ids=["index-empty", "index-garbage", "data-empty", "data-truncated", "data-garbage"])
def test_a_damaged_cache_is_a_miss_with_one_warning_and_the_next_run_is_warm(tmp_path, warm_cache, pattern, damage):
    root = tmp_path / "numba"
    shutil.copytree(warm_cache, root)
    damaged = sorted(root.rglob(pattern))
    assert damaged
    for path in damaged:
        damage(path)
    env = environment(NUMBA_CACHE_DIR=str(root))

    first = run_rtctl(RUN, env, tmp_path)
    assert first.returncode == 0, first.stderr
    (warning,) = warnings_of(first)
    assert "damaged or unreadable" in warning and str(root) in warning

    filled = cache_files(root)
    second = run_rtctl(RUN, env, tmp_path)
    assert second.returncode == 0, second.stderr
    assert warnings_of(second) == []
    assert cache_files(root) == filled           # every kernel loaded from the rewritten files


# ---------------------------------------------------------------------------- an unwritable NUMBA_CACHE_DIR
def _under_a_file(tmp_path: Path) -> Path:
    return a_regular_file(tmp_path) / "numba"


def _read_only_directory(tmp_path: Path) -> Path:
    if os.geteuid() == 0:
        pytest.skip("root writes into a chmod 0500 directory; the path under a regular file covers root")
    path = tmp_path / "read-only"
    path.mkdir(mode=0o500)
    return path


@pytest.mark.parametrize("unwritable", [_under_a_file, _read_only_directory], ids=["under-a-file", "chmod-0500"])
def test_an_unwritable_numba_cache_dir_is_bypassed_with_a_warning(tmp_path, unwritable):
    cache_dir = unwritable(tmp_path)
    env = environment(NUMBA_CACHE_DIR=str(cache_dir), HOME=str(tmp_path / "home"),
                      XDG_CACHE_HOME=str(tmp_path / "xdg"), TMPDIR=str(tmp_path))
    for args in (CHECK, RUN):
        result = run_rtctl(args, env, tmp_path)
        assert result.returncode == 0, result.stderr
        (warning,) = warnings_of(result)
        assert f"NUMBA_CACHE_DIR={cache_dir} is not a writable directory" in warning


# ---------------------------------------------------------------------------- check and status compile nothing
def test_check_and_status_compile_nothing_and_run_fills_the_cache(tmp_path):
    root = tmp_path / "numba"
    root.mkdir()
    env = environment(NUMBA_CACHE_DIR=str(root))
    table = str(CONFIG / "trajectories" / "table_example.yaml")     # its spline's solve is a kernel too
    for args in (CHECK, [*CHECK, "--set", f"trajectory={table}"]):
        result = run_rtctl(args, env, tmp_path)
        assert result.returncode == 0, result.stderr
    status = run_rtctl(["status", "--socket", str(tmp_path / "no-such.sock")], env, tmp_path)
    assert status.returncode == 2 and "no status socket" in status.stderr, status.stderr
    assert cache_files(root) == {}

    run = run_rtctl(RUN, env, tmp_path)            # the same cache directory does see a compile
    assert run.returncode == 0, run.stderr
    assert any(name.endswith(".nbi") for name in cache_files(root))


# ---------------------------------------------------------------------------- nowhere to write
@cache
def read_only_prefix() -> tuple[str, ...] | None:
    """The command that runs a child in a private mount namespace where it may bind folders
    read-only (as root, or through a user namespace otherwise); None where this is refused."""
    unshare = shutil.which("unshare")
    if unshare is None:
        return None
    prefix = (unshare, "--mount", "--propagation", "private")
    if os.geteuid() != 0:
        prefix = (unshare, "--map-root-user", "--mount", "--propagation", "private")
    probe = Path(tempfile.mkdtemp())
    try:
        done = subprocess.run([*prefix, "sh", "-c", 'mount -o bind,ro "$1" "$1" && ! mkdir "$1/x" 2>/dev/null',
                               "sh", str(probe)], capture_output=True, timeout=60)
    finally:
        shutil.rmtree(probe)
    return prefix if done.returncode == 0 else None


BIND_READ_ONLY = 'while [ "$1" != -- ]; do mount -o bind,ro "$1" "$1" || exit 97; shift; done; shift; exec "$@"'


def with_package_read_only() -> list[str]:
    """The prefix that runs a command with rtctl's folders (its kernels' __pycache__) read-only."""
    prefix = read_only_prefix()
    if prefix is None:
        pytest.skip("no private mount namespace here (unshare --mount refused): "
                    "cannot make the package read-only for one child process")
    folders = {str(Path(rtctl.__file__).parent), str(Path(rtctl.drivers.__file__).parent)}
    return [*prefix, "sh", "-c", BIND_READ_ONLY, "sh", *sorted(folders), "--"]


def nowhere_writable(tmp_path: Path, tmpdir: Path) -> dict:
    """No NUMBA_CACHE_DIR; home and XDG cache under a regular file; TMPDIR as given."""
    blocked = a_regular_file(tmp_path)
    return environment(NUMBA_CACHE_DIR=None, HOME=str(blocked / "home"), XDG_CACHE_HOME=str(blocked / "xdg"),
                       TMPDIR=str(tmpdir))


def test_with_no_default_location_writable_check_and_run_use_a_private_directory(tmp_path):
    prefix = with_package_read_only()
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    env = nowhere_writable(tmp_path, tmpdir)
    check = run_rtctl(CHECK, env, tmp_path, prefix)
    assert check.returncode == 0, check.stderr
    assert "no locator available" not in check.stderr
    assert warnings_of(check) == []

    run = run_rtctl(RUN, env, tmp_path, prefix)
    assert run.returncode == 0, run.stderr
    (private,) = tmpdir.glob("rtctl-numba-*")
    assert stat.S_IMODE(private.lstat().st_mode) == 0o700
    assert any(name.endswith(".nbi") for name in cache_files(private))


def test_with_nothing_writable_a_run_compiles_uncached_with_one_warning(tmp_path):
    prefix = with_package_read_only()
    env = nowhere_writable(tmp_path, a_regular_file(tmp_path) / "tmp")
    for args in (CHECK, RUN):
        result = run_rtctl(args, env, tmp_path, prefix)
        assert result.returncode == 0, result.stderr
        (warning,) = warnings_of(result)
        assert "every start compiles every kernel, uncached" in warning
    assert cache_files(tmp_path) == {}


# ---------------------------------------------------------------------------- the private directory's checks
@pytest.fixture
def only_the_temp_directory(tmp_path, monkeypatch) -> Path:
    """An environment where the private directory under TMPDIR is the one place left to choose."""
    blocked = a_regular_file(tmp_path)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("HOME", str(blocked / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocked / "xdg"))
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmpdir))
    return tmpdir / f"rtctl-numba-{os.geteuid()}"


def test_the_private_directory_is_created_0700_and_chosen(only_the_temp_directory, tmp_path):
    choice = choose(dirs=[str(a_regular_file(tmp_path) / "pkg")])
    assert choice.enabled and choice.cache_dir == str(only_the_temp_directory) and choice.warning == ""
    assert stat.S_IMODE(only_the_temp_directory.lstat().st_mode) == 0o700


def test_a_symlink_in_place_of_the_private_directory_is_refused(only_the_temp_directory, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(mode=0o700)
    only_the_temp_directory.symlink_to(elsewhere)
    choice = choose(dirs=[str(a_regular_file(tmp_path) / "pkg")])
    assert not choice.enabled and f"{only_the_temp_directory}: a symlink" in choice.warning


def test_a_private_directory_others_can_write_is_refused(only_the_temp_directory, tmp_path):
    only_the_temp_directory.mkdir()
    only_the_temp_directory.chmod(0o777)
    choice = choose(dirs=[str(a_regular_file(tmp_path) / "pkg")])
    assert not choice.enabled and "writable by others" in choice.warning


def test_a_private_directory_of_another_user_is_refused(only_the_temp_directory, tmp_path):
    if os.geteuid() != 0:
        pytest.skip("only root can make a directory owned by another user")
    only_the_temp_directory.mkdir(mode=0o700)
    os.chown(only_the_temp_directory, 65534, 65534)
    choice = choose(dirs=[str(a_regular_file(tmp_path) / "pkg")])
    assert not choice.enabled and "owned by uid 65534" in choice.warning
