"""Watchdogs turn trouble into Fault data: overruns, saturation, non-finite values, driver faults."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl.drivers.base import Measurement
from rtctl.model.errors import ConfigError
from rtctl.model.trajectory import REF_WIDTH
from rtctl.runtime import runner
from rtctl.runtime.config import WatchdogConfig, load_run
from rtctl.runtime.watchdogs import Watchdogs

T = 0.0025
LIMIT = np.array([150.0, 15.0])
DEFAULT = Path(__file__).resolve().parents[1] / "config" / "default.yaml"


@pytest.fixture
def parts():
    """A real DNBS controller and analytic plant of the default run."""
    return runner.build(load_run(DEFAULT, ["driver.backend=analytic"]))


def watchdogs(**cfg):
    return Watchdogs(WatchdogConfig(**cfg), LIMIT, T)


def check(wd, k, tau, parts, q=(0.0, 0.0), dq=(0.0, 0.0), q_ref=None, stamp=None):
    """One tick's check_tick with a real measurement and reference of the given values."""
    meas = Measurement(2)
    meas.q[:], meas.dq[:] = q, dq
    meas.stamp[0] = k * T if stamp is None else stamp
    ref = np.zeros((2, REF_WIDTH))
    ref[:, 0] = q if q_ref is None else q_ref
    return wd.check_tick(k, k * T, meas, ref, np.asarray(tau, float), parts.controller, parts.driver)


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
    fault = check(watchdogs(), 7, [1.0, np.nan], parts)
    assert fault.reason == "nonfinite_torque" and fault.joint == 2 and fault.tick == 7


def test_saturation_held_for_the_configured_time_warns_once(parts):
    wd = watchdogs(saturation_time=10 * T, saturation_action="warn")
    for k in range(30):
        assert check(wd, k, np.array([0.0, -20.0]), parts) is None
    assert [(w.reason, w.joint, w.tick) for w in wd.warnings] == [("saturation", 2, 9)]


def test_saturation_that_ends_resets_its_timer(parts):
    wd = watchdogs(saturation_time=10 * T, saturation_action="fault")
    for k in range(30):
        tau = np.array([150.0 if k % 9 else 0.0, 0.0])   # drops below the limit every 9th tick
        assert check(wd, k, tau, parts) is None


def test_nonfinite_controller_state_faults(parts):
    parts.controller.alpha.P[1, 0, 0] = np.inf     # joint 2's covariance blew up
    fault = check(watchdogs(), 0, [0.0, 0.0], parts)
    assert fault.reason == "nonfinite_state"


def test_driver_fault_faults_with_its_reason(parts):
    parts.driver._latch_fault("drive 2 reports overcurrent")
    fault = check(watchdogs(), 0, [0.0, 0.0], parts)
    assert fault.reason == "driver_fault" and "overcurrent" in fault.detail


def test_a_joint_beyond_its_angle_limit_faults(parts):
    wd = Watchdogs(WatchdogConfig(), LIMIT, T, np.array([[-1.0, 1.0, np.inf], [-2.0, 2.0, np.inf]]))
    fault = check(wd, 3, [0.0, 0.0], parts, q=(0.5, 2.1))
    assert fault.reason == "joint_limit" and fault.joint == 2 and "above q_max 2" in fault.detail


def test_a_joint_faster_than_its_speed_limit_faults(parts):
    wd = Watchdogs(WatchdogConfig(), LIMIT, T, np.array([[-np.inf, np.inf, 3.0], [-np.inf, np.inf, 3.0]]))
    fault = check(wd, 3, [0.0, 0.0], parts, dq=(-3.5, 0.0))
    assert fault.reason == "speed_limit" and fault.joint == 1


def test_a_tracking_error_beyond_its_bound_faults(parts):
    wd = watchdogs(max_tracking_error=(0.1, 0.1))
    assert check(wd, 0, [0.0, 0.0], parts, q=(0.0, 0.0), q_ref=(0.05, -0.05)) is None
    fault = check(wd, 1, [0.0, 0.0], parts, q=(0.0, 0.0), q_ref=(0.0, -0.2))
    assert fault.reason == "tracking_error" and fault.joint == 2


def test_a_measurement_whose_timestamp_stops_advancing_faults(parts):
    wd = watchdogs(stale_ticks=3)
    results = [check(wd, k, [0.0, 0.0], parts, stamp=0.5) for k in range(4)]
    assert results[:3] == [None, None, None]
    assert results[3].reason == "stale_measurement"


def test_a_tracking_error_bound_of_the_wrong_length_is_refused():
    with pytest.raises(ConfigError, match="watchdogs.max_tracking_error: 3 values given, the robot has 2 joints"):
        watchdogs(max_tracking_error=(0.1, 0.1, 0.1))


def test_periods_skipped_before_an_on_time_tick_count_without_the_tick():
    wd = watchdogs(max_consecutive_overruns=100, overrun_threshold=100)
    assert wd.check_deadline(5, 5 * T, False, 2) is None
    assert wd.overruns == 2


def test_warnings_kept_are_bounded_but_all_are_counted(parts):
    wd = watchdogs(saturation_time=T, saturation_action="warn")
    for k in range(300):                                # saturating every other tick: 150 episodes
        check(wd, k, [0.0, -20.0 if k % 2 else 0.0], parts)
    assert wd.warning_count == 150 and len(wd.warnings) == 100
