"""Faults and stop requests end in a defined safe stop: STO in the same tick, or the SS1 ramp."""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.loop import MAX_RAMP_TICKS, RAMPING, RUNNING, STOPPED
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
    assert tel["state"][last] == STOPPED and tel["fault"][last] > 0


def test_with_ss1_a_fault_ramps_the_torque_to_zero_then_disables(tmp_path):
    summary, tel = run(tmp_path, "loop.duration=2", "robot.links.1.q_max=0.3", "safe_stop.on_fault=ss1",
                       "safe_stop.ramp_time=0.05")
    fault_tick = summary["faults"][0]["tick"]
    ramp = 20                                               # 0.05 s at 2.5 ms
    assert summary["ticks"] == fault_tick + ramp     # the faulting tick starts the ramp, which lasts 20 ticks
    k0 = fault_tick
    start = tel["tau2"][k0 - 1]                             # the last command written before the fault
    expected = start * (ramp - 1 - np.arange(ramp)) / ramp  # (ramp-1)/ramp ... 0
    np.testing.assert_allclose(tel["tau2"][k0:k0 + ramp], expected, rtol=1e-12, atol=1e-12)
    assert np.all(tel["state"][k0:k0 + ramp - 1] == RAMPING)
    assert tel["state"][k0 + ramp - 1] == STOPPED
    assert len(tel["t"]) == k0 + ramp


def test_a_stop_request_ramps_down_and_is_not_a_fault(tmp_path):
    def request_at_tick_100(parts):
        original = parts.trajectory.evaluate

        def evaluate(k, out):
            original(k, out)
            if k == 100:
                loop_holder["loop"].request_stop()
        parts.trajectory.evaluate = evaluate

    loop_holder = {}
    from rtctl.runtime import loop as loop_module
    original_init = loop_module.Loop.__init__

    def remember(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        loop_holder["loop"] = self
    loop_module.Loop.__init__ = remember
    try:
        summary, tel = run(tmp_path, "loop.duration=2", "safe_stop.ramp_time=0.025", before=request_at_tick_100)
    finally:
        loop_module.Loop.__init__ = original_init
    assert summary["faults"] == []
    assert summary["stop"]["reason"] == "stop_requested" and summary["stop"]["tick"] == 100
    assert len(tel["t"]) == 110                             # ticks 0..99 running, 100..109 ramping
    assert tel["state"][99] == RUNNING and tel["state"][109] == STOPPED
    assert tel["tau1"][109] == 0.0


def test_a_frozen_measurement_faults_as_stale(tmp_path):
    def freeze_after_tick_50(parts):
        plant, original = parts.driver, parts.driver._read

        def read(out):
            stamp = out.stamp[0]
            original(out)
            if plant._tick > 51:
                out.stamp[0] = stamp                         # the drive keeps reporting the old sample
        plant._read = read

    summary, tel = run(tmp_path, "loop.duration=1", "watchdogs.stale_ticks=3", before=freeze_after_tick_50)
    fault = summary["faults"][0]
    assert fault["reason"] == "stale_measurement" and fault["tick"] == 53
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
    assert tel["tau1"][-1] == 0.0 and tel["state"][-1] == STOPPED
    assert summary["timing"]["compute_us"]["max"] >= 4000.0


def at_ticks(parts, ticks, action):
    """Calls ``action()`` once for each of ``ticks`` (>= 1: the warm-up evaluates tick 0), in the first
    tick at or past it (a realtime loop may skip one), when the loop evaluates the trajectory."""
    original, pending = parts.trajectory.evaluate, sorted(ticks)

    def evaluate(k, out):
        original(k, out)
        while pending and k >= pending[0]:
            pending.pop(0)
            action()
    parts.trajectory.evaluate = evaluate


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
    assert summary["safe_stop"] == {"action": "sto", "ramp_ticks": 0}
    assert parts.driver.state == "closed" and not parts.driver.applied.any()


def test_a_second_stop_request_while_ramping_cuts_the_torque_at_once(tmp_path):
    stop = runner.StopSignals()

    def two_requests(parts):
        at_ticks(parts, [100, 105], stop.requests)
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", "loop.duration=2",
                                            "safe_stop.ramp_time=0.2"]))
    two_requests(parts)
    summary = runner.execute(parts, log=lambda message: None, stop=stop)
    columns, rows = read_telemetry(tel)
    t = {name: rows[:, i] for i, name in enumerate(columns)}
    assert summary["faults"] == [] and summary["stop"]["tick"] == 100
    assert summary["safe_stop"] == {"action": "ss1_cut", "ramp_ticks": 5}    # ticks 100..104 ramped
    assert len(t["t"]) == 106 and t["state"][104] == RAMPING and t["state"][105] == STOPPED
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
    assert summary["safe_stop"] == {"action": None, "ramp_ticks": 0}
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
    assert summary["safe_stop"] == {"action": "sto", "ramp_ticks": 0}   # nothing commanded: nothing to ramp
    assert last["state"] == STOPPED and last["tau1"] == 0.0 and last["tau2"] == 0.0


def test_the_ramp_is_at_most_max_ramp_ticks_and_says_so(tmp_path):
    logged = []
    tel = tmp_path / "tel.csv"
    period = 1e-4                                   # the shortest period: 60 s would be 600 000 ticks
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}",
                                            f"loop.period={period!r}", "loop.duration=10",
                                            "safe_stop.ramp_time=60"]))
    stop = runner.StopSignals()
    at_ticks(parts, [100], stop.requests)
    summary = runner.execute(parts, log=logged.append, stop=stop)
    assert summary["safe_stop"] == {"action": "ss1", "ramp_ticks": MAX_RAMP_TICKS}
    assert summary["ticks"] == 100 + MAX_RAMP_TICKS
    assert any(f"the SS1 ramp takes {MAX_RAMP_TICKS} ticks" in line for line in logged)


def test_the_ramp_follows_the_realtime_clock_so_missed_periods_shorten_it_in_ticks(tmp_path):
    def slow_writes_while_ramping(parts):
        driver, original = parts.driver, parts.driver.write

        def write(tau):
            original(tau)
            if stop.requests.count:
                time.sleep(3 * T)                    # each ramp tick misses at least two periods
        driver.write = write
        at_ticks(parts, [40], stop.requests)

    stop = runner.StopSignals()
    tel = tmp_path / "tel.csv"
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", f"telemetry.path={tel}", "loop.duration=20",
                                            "loop.clock=realtime", "realtime.sched_fifo=false",
                                            "realtime.mlockall=false", "safe_stop.ramp_time=0.1",
                                            "watchdogs.max_consecutive_overruns=100000",
                                            "watchdogs.overrun_threshold=100000"]))
    slow_writes_while_ramping(parts)
    summary = runner.execute(parts, log=lambda message: None, stop=stop)
    assert summary["faults"] == [] and summary["safe_stop"]["action"] == "ss1"
    assert 1 <= summary["safe_stop"]["ramp_ticks"] < 40            # 0.1 s is 40 periods of the clock
    columns, rows = read_telemetry(tel)
    tau1, k = rows[:, columns.index("tau1")], np.rint(rows[:, columns.index("t")] / T).astype(int)
    k0 = summary["stop"]["tick"]
    ramp = k >= k0
    start = tau1[~ramp][-1]                        # the last command before the stop
    np.testing.assert_allclose(tau1[ramp], start * np.maximum(k0 + 39 - k[ramp], 0) / 40, rtol=1e-12, atol=1e-12)
    assert k[-1] >= k0 + 39 and tau1[-1] == 0.0    # it ended when the clock got there, not 40 ticks later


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
