"""systemd/rtctl@.service: systemd's own verifier and security analyser accept it.

``systemd-analyze verify`` checks that ExecStart's binary exists, and it
exits 0 even for unknown keys or bad values (it only logs them).  So the
unit is verified byte for byte inside a throw-away root (``--root``) that
holds the binary's path and the stock targets, and any output at all fails
the test.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "rtctl@.service"
SYSTEM_UNIT_DIRS = (Path("/usr/lib/systemd/system"), Path("/lib/systemd/system"))
MAX_EXPOSURE = 2.0

pytestmark = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                reason="systemd-analyze is not installed (Debian: apt-get install systemd)")


def _settings(section: str) -> dict[str, list[str]]:
    """Every ``key -> [values]`` of one section of the unit (keys may repeat)."""
    out: dict[str, list[str]] = {}
    current = None
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            current = line.strip("[]")
        elif current == section:
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def _analyze(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["systemd-analyze", *args], capture_output=True, text=True, timeout=60)


@pytest.fixture
def unit_root(tmp_path) -> Path:
    """A root with the unit, a stand-in for its ExecStart binary and the stock targets."""
    system_dir = next((d for d in SYSTEM_UNIT_DIRS if (d / "sysinit.target").exists()), None)
    if system_dir is None:
        pytest.fail("no stock systemd targets found in " + ", ".join(map(str, SYSTEM_UNIT_DIRS)))
    (tmp_path / "etc/systemd/system").mkdir(parents=True)
    shutil.copy(UNIT, tmp_path / "etc/systemd/system" / UNIT.name)
    stock = tmp_path / "usr/lib/systemd/system"
    stock.mkdir(parents=True)
    for pattern in ("*.target", "*.slice"):
        for unit in system_dir.glob(pattern):
            if unit.is_file():
                shutil.copy(unit, stock / unit.name)
    binary = tmp_path / _settings("Service")["ExecStart"][0].split()[0].lstrip("/")
    binary.parent.mkdir(parents=True)
    binary.write_text("#!/bin/sh\n")
    binary.chmod(0o755)
    return tmp_path


def test_instance_passes_systemd_analyze_verify_without_a_warning(unit_root):
    result = _analyze("verify", f"--root={unit_root}", "rtctl@arm.service")
    assert result.returncode == 0, result.stderr
    output = result.stdout + result.stderr
    assert output == "", output


def test_offline_security_exposure_is_at_most_2_0():
    result = _analyze("security", "--offline=yes", "--no-pager", str(UNIT))
    assert result.returncode == 0, result.stderr
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", result.stdout)
    assert match, result.stdout[-2000:]
    assert float(match.group(1)) <= MAX_EXPOSURE, result.stdout


def test_runs_the_instance_config_in_realtime():
    argv = _settings("Service")["ExecStart"][0].split()
    assert argv[1:] == ["run", "/etc/rtctl/%i.yaml", "--realtime"]


def test_is_a_notify_service_with_a_watchdog_from_its_main_process():
    service = _settings("Service")
    assert service["Type"] == ["notify"]
    assert service["NotifyAccess"] == ["main"]
    assert service["WatchdogSec"] != ["0"]


def test_sandbox_still_permits_sched_fifo_mlockall_and_the_jit():
    service = _settings("Service")
    assert service.get("RestrictRealtime", ["no"]) == ["no"]
    assert service.get("MemoryDenyWriteExecute", ["no"]) == ["no"]
    assert int(service["LimitRTPRIO"][0]) > 0
    assert service["LimitMEMLOCK"] == ["infinity"]


def _expand(name: str) -> set[str]:
    """The system calls of a filter group (nested groups expanded), or the name itself."""
    if not name.startswith("@"):
        return {name}
    listing = _analyze("syscall-filter", name).stdout.splitlines()
    entries = [line.split()[0] for line in listing[1:] if line.strip() and not line.strip().startswith("#")]
    return set().union(*(_expand(e) for e in entries)) if entries else set()


def test_system_call_filter_allows_sched_setscheduler_sched_setaffinity_and_mlockall():
    allowed, denied = set(), set()
    for line in _settings("Service")["SystemCallFilter"]:  # a leading ~ denies the whole line
        names = line.lstrip("~").split()
        (denied if line.startswith("~") else allowed).update(*(_expand(n) for n in names))
    needed = {"sched_setscheduler", "sched_setaffinity", "mlockall", "clock_nanosleep", "mprotect"}
    assert needed <= allowed - denied


def _seconds(span: str) -> float:
    """A systemd time span of one unit (``20s``, ``5min``, ``300``: seconds) in seconds."""
    match = re.fullmatch(r"(\d+(?:\.\d+)?)\s*(ms|s|sec|min|m|h)?", span.strip())
    assert match, f"time span {span!r} is not of one unit"
    scale = {"ms": 1e-3, None: 1.0, "s": 1.0, "sec": 1.0, "min": 60.0, "m": 60.0, "h": 3600.0}[match.group(2)]
    return float(match.group(1)) * scale


def _restart_policy() -> tuple[float, float, int]:
    """(RestartSec, StartLimitIntervalSec, StartLimitBurst) of the unit, in seconds and starts."""
    unit, service = _settings("Unit"), _settings("Service")
    return (_seconds(service["RestartSec"][0]), _seconds(unit["StartLimitIntervalSec"][0]),
            int(unit["StartLimitBurst"][0]))


def test_restarts_on_exit_3_hardware_unavailable_and_never_on_1_or_2():
    service = _settings("Service")
    assert service["Restart"] == ["on-failure"]                  # restarts on every non-zero exit ...
    prevented = service["RestartPreventExitStatus"][0].split()
    assert {"1", "2"} <= set(prevented)                          # ... but a latched fault or a bad config
    assert "3" not in prevented


def test_backs_off_at_least_10_s_between_starts():
    restart, _, _ = _restart_policy()
    assert restart >= 10


def test_a_drive_off_for_a_minute_does_not_exhaust_the_start_limit():
    # worst case: a start that finds no drive fails at once, so starts come every RestartSec;
    # the last start the limit allows must still come a minute or more after the first
    restart, _, burst = _restart_policy()
    assert (burst - 1) * restart >= 60


def test_a_crash_loop_still_ends_in_the_start_limit():
    # back-to-back failed starts exceed the burst within the interval, so the unit does give up
    restart, interval, burst = _restart_policy()
    assert burst * restart < interval


def test_uses_no_restart_setting_newer_than_systemd_252():
    """RestartSteps= and RestartMaxDelaySec= came with systemd 254; 252 (Debian 12) logs them as unknown."""
    assert not {"RestartSteps", "RestartMaxDelaySec"} & set(_settings("Service"))
