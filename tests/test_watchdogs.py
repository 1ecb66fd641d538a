"""Watchdogs turn trouble into Fault data: overruns, saturation, non-finite values, driver faults."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl import runner
from rtctl.config import WatchdogConfig, load_run
from rtctl.watchdogs import Watchdogs

T = 0.0025
LIMIT = np.array([150.0, 15.0])
DEFAULT = Path(__file__).resolve().parents[1] / "config" / "default.yaml"


@pytest.fixture
def parts():
    """A real DNBS controller and analytic plant of the default run."""
    return runner.build(load_run(DEFAULT, ["driver.backend=analytic"]))


def watchdogs(**cfg):
    return Watchdogs(WatchdogConfig(**cfg), LIMIT, T)


def test_consecutive_overruns_fault_at_the_limit():
    wd = watchdogs(max_consecutive_overruns=3, overrun_threshold=100)
    assert wd.check_deadline(0, 0.0, True, 0) is None
    assert wd.check_deadline(1, T, True, 0) is None
    fault = wd.check_deadline(2, 2 * T, True, 0)
    assert fault.reason == "overrun" and fault.tick == 2
    assert wd.overruns == 3


def test_leaky_counter_forgives_isolated_overruns():
    wd = watchdogs(max_consecutive_overruns=100, overrun_threshold=3)
    for k in range(100):                   # one overrun every other tick: +1, -1, ...
        assert wd.check_deadline(k, k * T, k % 2 == 0, 0) is None
    assert wd.overruns == 50


def test_leaky_counter_faults_when_overruns_outpace_good_ticks():
    wd = watchdogs(max_consecutive_overruns=100, overrun_threshold=3)
    late = [True, True, False, True, True]  # level 1, 2, 1, 2, 3
    faults = [wd.check_deadline(k, k * T, x, 0) for k, x in enumerate(late)]
    assert faults[:4] == [None] * 4 and faults[4].reason == "overrun"


def test_skipped_periods_count_as_overruns():
    wd = watchdogs(max_consecutive_overruns=3, overrun_threshold=100)
    fault = wd.check_deadline(5, 5 * T, True, 2)   # late, and 2 periods were skipped before it
    assert fault is not None and wd.overruns == 3


def test_nonfinite_torque_faults_naming_the_joint(parts):
    fault = watchdogs().check_tick(7, 7 * T, np.array([1.0, np.nan]), parts.controller, parts.driver)
    assert fault.reason == "nonfinite_torque" and fault.joint == 2 and fault.tick == 7


def test_saturation_held_for_the_configured_time_warns_once(parts):
    wd = watchdogs(saturation_time=10 * T, saturation_action="warn")
    for k in range(30):
        assert wd.check_tick(k, k * T, np.array([0.0, -20.0]), parts.controller, parts.driver) is None
    assert [(w.reason, w.joint, w.tick) for w in wd.warnings] == [("saturation", 2, 9)]


def test_saturation_that_ends_resets_its_timer(parts):
    wd = watchdogs(saturation_time=10 * T, saturation_action="fault")
    for k in range(30):
        tau = np.array([150.0 if k % 9 else 0.0, 0.0])   # drops below the limit every 9th tick
        assert wd.check_tick(k, k * T, tau, parts.controller, parts.driver) is None


def test_nonfinite_controller_state_faults(parts):
    parts.controller.alpha.P[1, 0, 0] = np.inf     # joint 2's covariance blew up
    fault = watchdogs().check_tick(0, 0.0, np.zeros(2), parts.controller, parts.driver)
    assert fault.reason == "nonfinite_state"


def test_driver_fault_faults_with_its_reason(parts):
    parts.driver._latch_fault("drive 2 reports overcurrent")
    fault = watchdogs().check_tick(0, 0.0, np.zeros(2), parts.controller, parts.driver)
    assert fault.reason == "driver_fault" and "overcurrent" in fault.detail
