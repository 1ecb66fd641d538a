"""Every signal a service manager or a terminal sends to rtctl run has a defined reaction (the policy:
rtctl.runtime.runner's module doc), checked on real processes with real signals; and a full disk is a
fault, not a crash."""
from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
from pathlib import Path

import pytest

from rtctl.runtime.states import RUN, STOPPED
from rtctl.runtime.status import query
from rtctl.runtime.telemetry import read_telemetry

from support import CONFIG, RTCTL, skip_without_a_private_tmpfs, wait_for

# A VM here can stall for 10 ms or more: the overrun policy is loosened so that these tests check the
# reactions to signals, not the machine's latency (as tests/test_daemon.py does).
LENIENT = ["--set", "watchdogs.max_consecutive_overruns=100000", "--set", "watchdogs.overrun_threshold=100000",
           "--set", "realtime.mlockall=false"]
DEADLINE = 120.0      # s: a start-up compiles or loads kernels on a shared, noisy VM


def start_run(tmp_path: Path, *extra: str, realtime: bool = True, env: dict | None = None,
              preexec_fn=None) -> subprocess.Popen:
    """rtctl run on the analytic plant until stopped, with telemetry and a summary in tmp_path (and
    with --realtime, the status socket there too)."""
    cmd = [*RTCTL, "run", str(CONFIG / "default.yaml"), "--duration", "inf", "--set", "driver.backend=analytic",
           "--telemetry", str(tmp_path / "tel.csv"), "--set", "telemetry.chunk_rows=50",
           "--summary-json", str(tmp_path / "summary.json"), *LENIENT, *extra]
    if realtime:
        cmd += ["--realtime", "--set", f"status.socket={tmp_path / 'status.sock'}"]
    return subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec_fn)


def status_or_none(tmp_path: Path) -> dict | None:
    try:
        return query(str(tmp_path / "status.sock"))
    except Exception:         # noqa: BLE001 -- not up yet, or gone: the caller waits or fails on its own terms
        return None


def current_status(tmp_path: Path) -> dict:
    """The daemon's status snapshot, waiting out a moment when the socket does not answer."""
    found = []
    assert wait_for(lambda: found.append(status_or_none(tmp_path)) or found[-1] is not None, timeout=DEADLINE)
    return found[-1]


def wait_ticking(proc: subprocess.Popen, tmp_path: Path, realtime: bool = True) -> None:
    """Until the loop has run ticks (the status socket, or telemetry rows on disk); fails if rtctl exits."""
    def ticking():
        assert proc.poll() is None, f"rtctl exited ({proc.returncode}): {proc.stderr.read()}"
        if realtime:
            status = status_or_none(tmp_path)
            return status is not None and status["state"] == "run" and status["ticks"] > 0
        tel = tmp_path / "tel.csv"
        return tel.exists() and read_telemetry(tel)[1].shape[0] > 0
    assert wait_for(ticking, timeout=DEADLINE, poll=0.05), "the loop did not start"


def finish(proc: subprocess.Popen) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=DEADLINE)
    finally:
        proc.kill()


def last_row(tmp_path: Path) -> dict:
    columns, rows = read_telemetry(tmp_path / "tel.csv")
    return dict(zip(columns, rows[-1]))


def summary_of(tmp_path: Path) -> dict:
    return json.loads((tmp_path / "summary.json").read_text())


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGHUP], ids=["SIGINT", "SIGHUP"])
def test_sigint_and_sighup_mid_run_are_a_controlled_stop_with_exit_0(tmp_path, sig):
    proc = start_run(tmp_path)
    wait_ticking(proc, tmp_path)
    proc.send_signal(sig)
    out, err = finish(proc)
    assert proc.returncode == 0, err
    assert err.strip().splitlines()[-1].startswith("rtctl: stopped on request at tick")
    summary = summary_of(tmp_path)
    assert summary["faults"] == [] and summary["stop"]["reason"] == "stop_requested"
    # at rest within the stop's time-out (2 s: 800 periods of the clock), then the drives are disabled
    assert summary["safe_stop"]["action"] == "ss1" and 0 < summary["safe_stop"]["stop_ticks"] < 800
    last = last_row(tmp_path)
    assert last["state"] == STOPPED and last["tau1"] == 0.0 and last["tau2"] == 0.0


def test_sigusr1_sigusr2_and_job_control_signals_are_ignored(tmp_path):
    proc = start_run(tmp_path)
    wait_ticking(proc, tmp_path)
    for sig in (signal.SIGUSR1, signal.SIGUSR2, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU):
        proc.send_signal(sig)
        ticks = current_status(tmp_path)["ticks"]
        assert wait_for(lambda: current_status(tmp_path)["ticks"] > ticks, timeout=DEADLINE), \
            f"the loop stopped ticking after {sig.name}"
        assert current_status(tmp_path)["state"] == "run" and proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    out, err = finish(proc)
    assert proc.returncode == 0, err
    summary = summary_of(tmp_path)
    assert summary["faults"] == [] and summary["stop"]["reason"] == "stop_requested"


def test_sigterm_during_the_warm_up_ends_the_run_before_any_tick_with_exit_0(tmp_path):
    # An empty Numba cache: the warm-up compiles every kernel, which takes seconds.
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    proc = start_run(tmp_path, realtime=False, env=env)
    try:
        assert proc.stdout.readline().startswith("rtctl run ")      # printed before the build and warm-up
        proc.send_signal(signal.SIGTERM)
    finally:
        out, err = finish(proc)
    assert proc.returncode == 0, err
    assert err.strip().splitlines()[-1] == "rtctl: stopped on request before the first tick (no drive was enabled)"
    summary = summary_of(tmp_path)
    assert summary["ticks"] == 0 and summary["faults"] == [] and summary["stop"]["reason"] == "stop_requested"
    tel = tmp_path / "tel.csv"
    assert not tel.exists() or read_telemetry(tel)[1].shape[0] == 0      # not one tick ran


def test_a_second_sigterm_during_the_controlled_stop_cuts_the_torque_at_once(tmp_path):
    # A gentle deceleration and a long rest time: the stop takes seconds (3200 ticks at least)
    proc = start_run(tmp_path, "--set", "motion.max_deceleration=[0.5,0.5]", "--set", "safe_stop.rest_time=8",
                     "--set", "safe_stop.stop_timeout=8")
    wait_ticking(proc, tmp_path)
    proc.send_signal(signal.SIGTERM)
    assert wait_for(lambda: current_status(tmp_path)["state"] == "stopping", timeout=DEADLINE)
    proc.send_signal(signal.SIGTERM)
    out, err = finish(proc)
    assert proc.returncode == 0, err
    assert "cut short" in err.strip().splitlines()[-1]
    summary = summary_of(tmp_path)
    assert summary["faults"] == [] and summary["stop"]["reason"] == "stop_requested"
    assert summary["safe_stop"]["action"] == "ss1_cut" and 0 < summary["safe_stop"]["stop_ticks"] < 3200
    last = last_row(tmp_path)
    assert last["state"] == STOPPED and last["tau1"] == 0.0 and last["tau2"] == 0.0


def test_sigterm_ends_a_stop_whose_time_out_is_80000_ticks(tmp_path):
    # The shortest period and the longest stop time-out the config takes; simulated time, as fast as it
    # computes; a deceleration that cannot bring the elbow to rest in time (and takes it past any angle
    # limit: there is none here).
    no_limits = [arg for i in (0, 1) for key in ("q_min", "q_max") for arg in ("--set", f"robot.links.{i}.{key}=null")]
    proc = start_run(tmp_path, "--set", "loop.period=0.0001", "--set", "safe_stop.stop_timeout=8",
                     "--set", "motion.max_deceleration=[0.001,0.001]", *no_limits, realtime=False)
    wait_ticking(proc, tmp_path, realtime=False)
    proc.send_signal(signal.SIGTERM)
    out, err = finish(proc)
    assert proc.returncode == 0, err
    summary = summary_of(tmp_path)
    assert summary["stop"]["reason"] == "stop_requested"
    assert summary["safe_stop"]["action"] in ("ss1", "ss1_timeout")
    assert summary["safe_stop"]["stop_ticks"] <= 80_000
    last = last_row(tmp_path)
    assert last["state"] == STOPPED and last["tau1"] == 0.0 and last["tau2"] == 0.0


def test_a_closed_stdout_and_stderr_do_not_end_the_run(tmp_path):
    # The reader of both pipes goes away (rtctl run | head -1): writes fail with EPIPE, SIGPIPE is ignored.
    proc = start_run(tmp_path, "--duration", "3", realtime=False)
    try:
        assert proc.stdout.readline().startswith("rtctl run ")
    finally:
        proc.stdout.close()
        proc.stderr.close()
    assert proc.wait(timeout=DEADLINE) == 0
    summary = summary_of(tmp_path)
    assert summary["ticks"] == 1200 and summary["faults"] == [] and summary["stop"] is None


def test_sigquit_keeps_pythons_default_a_core_dump(tmp_path):
    # A debugging signal: Python's default action (terminate with a core; the core limit set to 0 here
    # so that the test leaves none).  The drives stop on their own command time-out, as after SIGKILL.
    proc = start_run(tmp_path, realtime=False, preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_CORE, (0, 0)))
    wait_ticking(proc, tmp_path, realtime=False)
    proc.send_signal(signal.SIGQUIT)
    finish(proc)
    assert proc.returncode == -signal.SIGQUIT


def test_a_full_disk_mid_run_is_the_fault_telemetry_failed_with_the_controlled_stop(tmp_path):
    # A real full disk: the telemetry goes to a 64 KiB tmpfs in a private mount namespace, the summary
    # outside it.  The file is copied out before the namespace, and the tmpfs with it, goes away.
    disk, kept = tmp_path / "disk", tmp_path / "kept.csv"
    disk.mkdir()
    skip_without_a_private_tmpfs(disk)
    run = [*RTCTL, "run", str(CONFIG / "default.yaml"), "--duration", "inf", "--set", "driver.backend=analytic",
           "--set", "safe_stop.on_fault=ss1", "--set", "telemetry.chunk_rows=50", "--telemetry", str(disk / "tel.csv"),
           "--summary-json", str(tmp_path / "summary.json")]
    script = (f'mount -t tmpfs -o size=64k tmpfs "{disk}" || exit 99; '
              f'"$@"; rc=$?; cp "{disk}/tel.csv" "{kept}"; exit $rc')
    done = subprocess.run(["unshare", "--mount", "--propagation", "private", "sh", "-c", script, "sh", *run],
                          cwd=tmp_path, capture_output=True, text=True, timeout=DEADLINE)
    assert done.returncode == 1, done.stderr
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith("rtctl: stopped on fault: telemetry_failed at tick ")
    assert line.endswith(f"writing telemetry file {disk}/tel.csv failed: No space left on device")
    summary = summary_of(tmp_path)
    fault = summary["faults"][0]
    assert fault["reason"] == "telemetry_failed" and summary["stop"]["reason"] == "telemetry_failed"
    assert summary["safe_stop"]["action"] == "ss1"                               # the controlled stop ran
    assert summary["ticks"] == fault["tick"] + summary["safe_stop"]["stop_ticks"]
    data = kept.read_bytes()
    assert data.endswith(b"\n")                                                  # complete lines only
    columns, rows = read_telemetry(kept)
    assert 0 < rows.shape[0] < fault["tick"] and rows.shape[0] % 50 == 0        # whole blocks, until the disk was full
    assert (rows[:, columns.index("state")] == RUN).all()
