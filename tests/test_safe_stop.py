"""Faults and stop requests end in a defined safe stop: STO in the same tick, or SS1 under feedback."""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.states import FAULT, RUN, STOPPED, STOPPING
from rtctl.runtime.telemetry import read_telemetry

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "default.yaml"
T = 0.0025


def run(tmp_path, *overrides, before=None):
    """The default run on the analytic plant with telemetry; ``before(parts)`` may inject a fault."""
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", *overrides]))
    if before:
        before(parts)
    summary = runner.execute(parts, log=lambda message: None)
    columns, rows = read_telemetry(tel)
    return summary, {name: rows[:, i] for i, name in enumerate(columns)}


def test_a_joint_limit_crossing_cuts_the_torque_in_the_same_tick(tmp_path):
    summary, tel = run(tmp_path, "loop.duration=2", "robot.links.1.q_max=0.3")
    fault = summary["faults"][0]
    assert fault["reason"] == "joint_limit" and fault["joint"] == 2
    last = len(tel["t"]) - 1
    assert fault["tick"] == last and summary["ticks"] == last + 1
    assert tel["q2_meas"][last] > 0.3 >= tel["q2_meas"][last - 1]
    assert tel["tau1"][last] == 0.0 and tel["tau2"][last] == 0.0     # STO in the faulting tick
    assert tel["tau2"][last - 1] != 0.0
    assert tel["state"][last] == FAULT and tel["fault"][last] > 0


def test_with_ss1_a_fault_stops_the_arm_under_feedback_then_disables(tmp_path):
    summary, tel = run(tmp_path, "loop.duration=2", "robot.links.1.q_max=0.3", "safe_stop.on_fault=ss1")
    k0, last = summary["faults"][0]["tick"], len(tel["t"]) - 1
    assert summary["fault"]["reason"] == "joint_limit" and summary["safe_stop"]["action"] == "ss1"
    assert np.all(tel["state"][k0:last] == STOPPING) and tel["state"][last] == FAULT
    assert np.all(tel["tau2"][k0:last] != 0.0)              # the controller kept the arm under control
    assert abs(tel["dq1_meas"][last]) < 0.01 and abs(tel["dq2_meas"][last]) < 0.01     # at rest, then off
    assert tel["tau1"][last] == 0.0 and tel["tau2"][last] == 0.0


def test_a_stop_request_stops_the_arm_under_feedback_and_is_not_a_fault(tmp_path):
    stop = runner.StopSignals()
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", "loop.duration=2"]))
    at_ticks(parts, [100], stop.requests)
    summary = runner.execute(parts, log=lambda message: None, stop=stop)
    columns, rows = read_telemetry(tel)
    t = {name: rows[:, i] for i, name in enumerate(columns)}
    assert summary["faults"] == [] and summary["safe_stop"]["action"] == "ss1"
    assert summary["stop"]["reason"] == "stop_requested" and summary["stop"]["tick"] == 100
    last = len(t["t"]) - 1
    assert t["state"][99] == RUN and t["state"][100] == STOPPING and t["state"][last] == STOPPED
    assert t["tau1"][last] == 0.0 and abs(t["dq2_meas"][last]) < 0.01


def test_a_frozen_measurement_faults_as_stale(tmp_path):
    def freeze_after_tick_50(parts):
        plant, original = parts.driver, parts.driver._read

        def read(out):
            old = out.stamp.copy(), out.q.copy(), out.dq.copy()
            original(out)
            if plant._tick > 51:                             # the drive keeps reporting the old sample
                out.stamp[:], out.q[:], out.dq[:] = old
        plant._read = read

    summary, tel = run(tmp_path, "loop.duration=1", "watchdogs.stale_ticks=3", before=freeze_after_tick_50)
    fault = summary["faults"][0]
    assert fault["reason"] == "stale_measurement" and fault["tick"] == 53 and fault["joint"] == 1
    assert tel["tau1"][-1] == 0.0 and len(tel["t"]) == 54


def test_deliberately_slow_ticks_overrun_and_stop_the_arm(tmp_path):
    def slow_from_tick_20(parts):
        original = parts.controller.step
        calls = {"n": 0}

        def step(q, dq, ref, tau):
            calls["n"] += 1
            original(q, dq, ref, tau)
            if calls["n"] > 21:                             # warm-up's call, then ticks 0..20 on time
                time.sleep(0.004)                           # longer than the 2.5 ms period
        parts.controller.step = step

    summary, tel = run(tmp_path, "loop.duration=2", "loop.clock=realtime", "realtime.sched_fifo=false",
                       "realtime.mlockall=false", "watchdogs.max_consecutive_overruns=4",
                       before=slow_from_tick_20)
    fault = summary["faults"][0]
    assert fault["reason"] == "overrun"
    assert summary["overruns"] >= 4
    assert tel["tau1"][-1] == 0.0 and tel["state"][-1] == FAULT
    assert summary["timing"]["compute_us"]["max"] >= 4000.0


def at_ticks(parts, ticks, action):
    """Calls ``action()`` once for each of ``ticks``, in the first tick at or past it (a realtime loop
    may skip one), right after the simulated driver's reading: a stop request made then is that
    tick's."""
    driver, pending = parts.driver, sorted(ticks)
    original = driver.read

    def read(out):
        original(out)
        while pending and driver._tick - 1 >= pending[0]:
            pending.pop(0)
            action()
    driver.read = read


def run_with_the_telemetry_reader_gone(tmp_path, *overrides: str):
    """The default run on the analytic plant with its telemetry into a pipe whose reader leaves at
    tick 1: the next write fails for real (EPIPE).  Returns (summary, parts)."""
    fifo = tmp_path / "tel.csv"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={fifo}", *overrides]))
    at_ticks(parts, [1], lambda: os.close(reader))
    return runner.execute(parts, log=lambda message: None), parts


def test_a_failed_telemetry_write_is_a_fault_that_cuts_the_torque(tmp_path):
    # A pipe whose reader leaves after the header: the writer thread's next write fails (EPIPE), a real
    # write error; the loop sees the writer's flag in a later tick and stops the arm (STO by default).
    summary, parts = run_with_the_telemetry_reader_gone(tmp_path, "telemetry.chunk_rows=1", "loop.duration=60")
    fault = summary["faults"][0]
    assert fault["reason"] == "telemetry_failed" and "Broken pipe" in fault["detail"]
    assert summary["stop"]["reason"] == "telemetry_failed"
    assert summary["ticks"] == fault["tick"] + 1 < 24000       # stopped in the tick that saw it
    assert summary["safe_stop"] == {"action": "sto", "stop_ticks": 0}
    assert parts.driver.state == "closed" and not parts.driver.applied.any()


def test_a_second_stop_request_while_stopping_cuts_the_torque_at_once(tmp_path):
    stop = runner.StopSignals()

    def two_requests(parts):
        at_ticks(parts, [100, 105], stop.requests)
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", "loop.duration=2"]))
    two_requests(parts)
    summary = runner.execute(parts, log=lambda message: None, stop=stop)
    columns, rows = read_telemetry(tel)
    t = {name: rows[:, i] for i, name in enumerate(columns)}
    assert summary["faults"] == [] and summary["stop"]["tick"] == 100
    assert summary["safe_stop"] == {"action": "ss1_cut", "stop_ticks": 5}    # ticks 100..104 stopping
    assert len(t["t"]) == 106 and t["state"][104] == STOPPING and t["state"][105] == STOPPED
    assert t["tau1"][104] != 0.0 and t["tau1"][105] == 0.0 and t["tau2"][105] == 0.0


def test_a_stop_requested_before_the_first_tick_enables_no_drive(tmp_path):
    stop = runner.StopSignals()
    stop.requests()                               # as the signal handler does, e.g. during the warm-up
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", "loop.duration=2"]))
    enabled = []
    original = parts.driver.enable
    parts.driver.enable = lambda: (enabled.append(True), original())
    summary = runner.execute(parts, log=lambda message: None, stop=stop)
    assert enabled == []
    assert summary["ticks"] == 0 and summary["faults"] == [] and summary["stop"]["reason"] == "stop_requested"
    assert summary["safe_stop"] == {"action": None, "stop_ticks": 0}
    assert read_telemetry(tel)[1].shape[0] == 0


def test_a_stop_requested_once_the_drives_are_enabled_cuts_the_torque_in_tick_0(tmp_path):
    stop = runner.StopSignals()
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", "loop.duration=2"]))
    original = parts.driver.enable

    def enable_then_request():
        original()
        stop.requests()                           # lands between the drives' enable and tick 0
    parts.driver.enable = enable_then_request
    summary = runner.execute(parts, log=lambda message: None, stop=stop)
    columns, rows = read_telemetry(tel)
    last = dict(zip(columns, rows[-1]))
    assert summary["ticks"] == 1 and summary["stop"]["tick"] == 0
    assert summary["safe_stop"] == {"action": "sto", "stop_ticks": 0}   # nothing commanded: nothing to stop
    assert last["state"] == STOPPED and last["tau1"] == 0.0 and last["tau2"] == 0.0


def test_a_stop_not_at_rest_within_stop_timeout_disables_the_drives_then(tmp_path):
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", "loop.duration=10",
                                            "safe_stop.stop_timeout=0.01"]))
    stop = runner.StopSignals()
    at_ticks(parts, [2000], stop.requests)          # at 5 s, the elbow near its fastest
    summary = runner.execute(parts, log=lambda message: None, stop=stop)
    assert summary["safe_stop"] == {"action": "ss1_timeout", "stop_ticks": 4}    # 0.01 s is 4 ticks
    assert summary["ticks"] == 2004 and summary["faults"] == []


def test_the_stop_timeout_follows_the_realtime_clock_so_missed_periods_count(tmp_path):
    def slow_writes_while_stopping(parts):
        driver, original = parts.driver, parts.driver.write

        def write(tau):
            original(tau)
            if stop.requests.count:
                time.sleep(3 * T)                    # each tick of the stop misses at least two periods
        driver.write = write
        at_ticks(parts, [2000], stop.requests)

    stop = runner.StopSignals()
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", "loop.duration=20",
                                            "loop.clock=realtime", "realtime.sched_fifo=false",
                                            "realtime.mlockall=false", "safe_stop.stop_timeout=0.1",
                                            "watchdogs.max_command_gap=.inf",
                                            "watchdogs.overrun_threshold=100000"]))
    slow_writes_while_stopping(parts)
    summary = runner.execute(parts, log=lambda message: None, stop=stop)
    assert summary["faults"] == [] and summary["safe_stop"]["action"] == "ss1_timeout"
    assert 1 <= summary["safe_stop"]["stop_ticks"] < 40            # 0.1 s is 40 periods of the clock
    columns, rows = read_telemetry(tel)
    k = np.rint(rows[:, columns.index("t")] / T).astype(int)
    assert k[-1] >= summary["stop"]["tick"] + 39 and rows[-1, columns.index("tau1")] == 0.0


def test_after_a_fault_a_failed_save_of_the_weights_is_a_warning_and_the_fault_stays(tmp_path):
    folder = tmp_path / "weights"
    folder.mkdir()
    logged = []
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", "loop.duration=2", "robot.links.1.q_max=0.3"]))
    at_ticks(parts, [1], lambda: folder.rmdir())     # writable at the start, gone when the run ends
    summary = runner.execute(parts, save_weights=str(folder / "dnbs.npz"), log=logged.append)
    assert summary["faults"][0]["reason"] == "joint_limit"
    assert logged[-1] == f"warning: {folder / 'dnbs.npz'}: weights not saved: No such file or directory"


def test_a_telemetry_write_that_fails_at_the_end_of_the_run_is_the_fault_telemetry_failed(tmp_path):
    # One block holds the whole run: nothing is written until close, whose write finds the reader gone.
    summary, _ = run_with_the_telemetry_reader_gone(tmp_path, "telemetry.chunk_rows=1000", "loop.duration=2")
    assert summary["ticks"] == 800 and summary["stop"] is None            # the run itself completed
    fault = summary["faults"][0]
    assert fault["reason"] == "telemetry_failed" and fault["tick"] == 799 and "Broken pipe" in fault["detail"]
