"""Faults and stop requests end in a defined safe stop: STO in the same tick, or the SS1 ramp."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.loop import RAMPING, RUNNING, STOPPED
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
