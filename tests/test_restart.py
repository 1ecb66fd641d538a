"""A daemon killed in motion comes back in hold, never in motion: real processes, SIGKILL, a restart
with the command line the systemd unit uses (config/daemon.yaml), the status and command sockets."""
from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import numpy as np

from rtctl.runtime.states import HOLD
from rtctl.runtime.status import query
from rtctl.runtime.telemetry import read_telemetry

from support import CONFIG, RTCTL, wait_for

DEADLINE = 120.0      # s: a start-up compiles or loads kernels on a shared, noisy VM
# A VM here can stall for 10 ms or more: these tests check the lifecycle, not the machine's latency.
LENIENT = ["--set", "watchdogs.max_command_gap=.inf", "--set", "watchdogs.overrun_threshold=100000",
           "--set", "realtime.mlockall=false", "--set", "realtime.sched_fifo=false",
           "--set", "watchdogs.max_tracking_error=[1.0,1.0]"]


def start(tmp_path: Path, name: str, *extra: str) -> tuple[subprocess.Popen, Path]:
    """The daemon's run file on the pymunk arm, its sockets and telemetry in tmp_path/name."""
    run = tmp_path / name
    run.mkdir()
    cmd = [*RTCTL, "run", str(CONFIG / "daemon.yaml"), "--set", f"telemetry.path={run / 'tel.csv'}",
           "--set", "telemetry.chunk_rows=20", "--set", f"status.socket={run / 'status.sock'}",
           "--set", f"commands.socket={run / 'control.sock'}", *LENIENT, *extra]
    return subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), run


def status(run: Path) -> dict | None:
    try:
        return query(str(run / "status.sock"))
    except Exception:         # noqa: BLE001 -- not up yet: the caller waits
        return None


def in_state(proc: subprocess.Popen, run: Path, state: str, ticks: int = 0) -> bool:
    def there():
        assert proc.poll() is None, f"rtctl exited ({proc.returncode}): {proc.stderr.read()}"
        s = status(run)
        return s is not None and s["state"] == state and s["ticks"] > ticks
    return wait_for(there, timeout=DEADLINE, poll=0.05)


def ctl(run: Path, *command: str) -> subprocess.CompletedProcess:
    return subprocess.run([*RTCTL, "ctl", "--socket", str(run / "control.sock"), *command], capture_output=True,
                          text=True, timeout=60)


def test_the_daemon_killed_in_motion_comes_back_in_hold_at_the_measured_pose(tmp_path):
    first, run1 = start(tmp_path, "first")
    try:
        assert in_state(first, run1, "hold")
        done = ctl(run1, "start")
        assert done.returncode == 0, done.stdout + done.stderr
        assert in_state(first, run1, "run", ticks=400)           # a second of the trajectory
    finally:
        first.send_signal(signal.SIGKILL)
        first.communicate(timeout=60)
    assert first.returncode == -signal.SIGKILL

    # The simulated arm starts over where the killed daemon left it standing: (0.92, -0.86) rad.
    second, run2 = start(tmp_path, "second", "--set", "driver.initial_q=[0.92,-0.86]")
    try:
        assert in_state(second, run2, "hold", ticks=400)         # a second held, nothing commanded
        snapshot = status(run2)
    finally:
        second.send_signal(signal.SIGTERM)
        _, err = second.communicate(timeout=60)
    assert second.returncode == 0, err
    q_ref = [j["q_ref"] for j in snapshot["joints"]]
    np.testing.assert_allclose(q_ref, [0.92, -0.86], atol=1e-4)     # the pose it was measured at
    columns, rows = read_telemetry(run2 / "tel.csv")
    col = {name: rows[:, i] for i, name in enumerate(columns)}
    holding = col["state"] == HOLD
    assert holding[:400].all()                                    # in hold from tick 0
    for j in (1, 2):
        assert np.ptp(col[f"q{j}_ref"][holding]) == 0.0           # the reference never moved
        assert np.abs(col[f"q{j}_meas"][holding] - col[f"q{j}_ref"][holding]).max() < 0.05
    assert np.abs(col["tau1"][holding]).max() < 150.0 and np.abs(col["tau2"][holding]).max() < 15.0   # no saturation
