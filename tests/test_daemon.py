"""The daemon as systemd runs it: a real process, real signals, a real notify socket, the status socket."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

from rtctl.runtime.states import STOPPED
from rtctl.runtime.status import query
from rtctl.runtime.telemetry import read_telemetry

from support import RTCTL

REPO = Path(__file__).resolve().parents[1]
# A VM here can stall for 10 ms or more: the overrun policy is loosened so that
# these tests check the stop paths, not the machine's latency.
LENIENT = ["--set", "watchdogs.max_consecutive_overruns=100000", "--set", "watchdogs.overrun_threshold=100000",
           "--set", "realtime.mlockall=false"]


class NotifyListener:
    """The systemd side of the notify protocol: a datagram socket bound by the test."""

    def __init__(self, path: Path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.path = path
        self.messages: list[str] = []

    def wait_for(self, prefix: str, timeout: float, proc: subprocess.Popen) -> str:
        """The first message starting with ``prefix``; fails at once if the daemon has exited."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.messages:
                if m.startswith(prefix):
                    return m
            if proc.poll() is not None:
                raise AssertionError(f"the daemon exited ({proc.returncode}): {proc.stderr.read()}")
            self.sock.settimeout(0.2)
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except socket.timeout:
                pass
        raise AssertionError(f"no {prefix!r} within {timeout} s; got {self.messages}")

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.sock.settimeout(max(0.01, end - time.monotonic()))
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except socket.timeout:
                pass


def start_daemon(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, NotifyListener]:
    listener = NotifyListener(tmp_path / "notify.sock")
    env = dict(os.environ, NOTIFY_SOCKET=str(listener.path), WATCHDOG_USEC="200000")
    cmd = [*RTCTL, "run", "--realtime", "--duration", "inf",
           "--set", "driver.backend=analytic", "--set", f"telemetry.path={tmp_path / 'tel.csv'}",
           "--set", "telemetry.chunk_rows=50", "--set", f"status.socket={tmp_path / 'status.sock'}",
           "--summary-json", str(tmp_path / "summary.json"), *LENIENT, *extra]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, listener


def test_sigterm_stops_the_arm_flushes_and_exits_0_with_the_notify_protocol_spoken(tmp_path):
    proc, notify = start_daemon(tmp_path)
    try:
        notify.wait_for("READY=1", 120, proc)           # only after warm-up and enabling the drives
        notify.drain(0.6)
        assert sum(m == "WATCHDOG=1" for m in notify.messages) >= 2
        assert any(m.startswith("STATUS=") for m in notify.messages)
        status = query(str(tmp_path / "status.sock"))
        assert status["state"] == "run" and status["ticks"] > 0 and status["fault"] is None
        assert oct(os.stat(tmp_path / "status.sock").st_mode & 0o777) == "0o660"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "stopped on request" in err
    notify.drain(0.2)
    assert any(m.startswith("STOPPING=1") for m in notify.messages)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["faults"] == [] and summary["stop"]["reason"] == "stop_requested"
    columns, rows = read_telemetry(tmp_path / "tel.csv")
    assert len(rows) == summary["ticks"]                 # every tick's row is on disk
    last = {name: rows[-1, i] for i, name in enumerate(columns)}
    assert last["state"] == STOPPED and last["tau1"] == 0.0 and last["tau2"] == 0.0
    assert set(summary["timing"]) == {"wake_us", "compute_us", "period_us"}
    assert {g["item"] for g in summary["realtime"]} >= {"SCHED_FIFO", "garbage collector"}


def test_sigkill_loses_nothing_already_flushed(tmp_path):
    proc, notify = start_daemon(tmp_path)
    try:
        notify.wait_for("READY=1", 120, proc)
        time.sleep(1.0)                                  # 400 ticks: several blocks of 50 flushed
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        proc.kill()
    columns, rows = read_telemetry(tmp_path / "tel.csv")
    assert len(rows) >= 100
    t = rows[:, columns.index("t")]
    steps = (t[1:] - t[:-1]) / 0.0025
    assert (abs(steps - steps.round()) < 1e-6).all() and (steps.round() >= 1).all()   # whole ticks, in order


def test_a_fault_stops_the_daemon_with_exit_1_and_the_reason_on_one_line(tmp_path):
    proc, notify = start_daemon(tmp_path, "--set", "robot.links.1.q_max=0.2")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert err.strip().splitlines()[-1].startswith("rtctl: stopped on fault: joint_limit")
    notify.drain(0.2)
    assert any(m.startswith("STOPPING=1") for m in notify.messages)
