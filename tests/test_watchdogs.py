"""Watchdogs turn trouble into Fault data: overruns, saturation, non-finite values, driver faults."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from rtctl.drivers.base import Measurement
from rtctl.model.errors import ConfigError
from rtctl.model.trajectory import REF_WIDTH
from rtctl.runtime import runner
from rtctl.runtime.config import WatchdogConfig, load_run
from rtctl.runtime.watchdogs import Watchdogs

from support import CONFIG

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
    """One tick's two checks, as the loop makes them (the measurement's, then the command's, if the
    first passed), with a real measurement and reference of the given values; the first fault."""
    meas = Measurement(2)
    meas.q[:], meas.dq[:] = q, dq
    meas.stamp[:] = k * T if stamp is None else stamp
    ref = np.zeros((2, REF_WIDTH))
    ref[:, 0] = q if q_ref is None else q_ref
    return (wd.check_measurement(k, k * T, meas, parts.driver)
            or wd.check_command(k, k * T, meas, ref, np.asarray(tau, float), parts.controller))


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


# The deadline policy (rtctl/runtime/watchdogs.py): a late tick is a held command; a gap longer than
# max_command_gap, or late ticks outnumbering on-time ones, is a fault.  The defaults: 0.05 s, 20.

def test_one_wake_up_10_ms_late_is_no_fault():
    wd = watchdogs()
    assert wd.check_deadline(4, 4 * T, True, 4) is None     # 4 periods skipped and the tick itself late
    assert wd.overruns == 5                                 # still counted, as before


def test_a_single_skip_as_long_as_the_command_gap_is_no_fault():
    wd = watchdogs(max_command_gap=0.05)
    assert wd.check_deadline(20, 20 * T, True, 19) is None  # 20 periods between two commands: 50 ms


def test_commands_stopping_for_longer_than_the_gap_fault():
    wd = watchdogs(max_command_gap=0.05)
    fault = wd.check_deadline(21, 21 * T, False, 20)        # 21 periods: 52.5 ms without a command
    assert fault.reason == "overrun" and fault.tick == 21
    assert "52.5 ms" in fault.detail and "watchdogs.max_command_gap 0.05 s" in fault.detail


def test_the_command_gap_is_seconds_whatever_the_period():
    wd = Watchdogs(WatchdogConfig(max_command_gap=0.05), LIMIT, 0.001)
    assert wd.check_deadline(50, 0.050, False, 49) is None  # 50 ms
    assert wd.check_deadline(101, 0.101, False, 50).reason == "overrun"   # 51 ms


def test_a_period_longer_than_the_gap_faults_on_any_skipped_period():
    wd = Watchdogs(WatchdogConfig(max_command_gap=0.05), LIMIT, 0.1)
    assert wd.check_deadline(0, 0.0, False, 0) is None      # one period between commands: the loop's rate
    assert wd.check_deadline(2, 0.2, False, 1).reason == "overrun"


def test_an_infinite_command_gap_never_faults():
    wd = watchdogs(max_command_gap=math.inf)
    assert wd.check_deadline(400_000, 1000.0, False, 399_999) is None


def test_long_skips_between_on_time_ticks_never_fault():
    wd = watchdogs()
    k = 0
    for _ in range(1000):                                   # 40 ms away, then one tick on time: for 40 s
        k += 17
        assert wd.check_deadline(k, k * T, True, 16) is None
        k += 1
        assert wd.check_deadline(k, k * T, False, 0) is None


def test_a_late_tick_costs_the_leaky_counter_one_however_many_periods_it_skipped():
    wd = watchdogs(overrun_threshold=3)
    for k in (11, 22):
        assert wd.check_deadline(k, k * T, True, 10) is None
    assert wd.overrun_level == 2


def test_sustained_overload_faults_by_the_leaky_counter():
    wd = watchdogs(overrun_threshold=20)
    faults = [wd.check_deadline(2 * i, 2 * i * T, False, 1) for i in range(1, 21)]   # every other period
    assert faults[:19] == [None] * 19
    assert faults[19].reason == "overrun" and "leaky overrun counter reached 20" in faults[19].detail


def test_a_run_file_that_sets_max_consecutive_overruns_loads_and_keeps_its_old_rule():
    cfg = load_run(DEFAULT, ["watchdogs.max_consecutive_overruns=5"]).watchdogs
    fault = Watchdogs(cfg, LIMIT, T).check_deadline(4, 4 * T, True, 4)   # 10 ms late: 5 in a row
    assert fault.reason == "overrun" and "max_consecutive_overruns, deprecated" in fault.detail


def test_the_daemon_run_file_rides_out_a_100_ms_pause_of_the_machine():
    cfg = load_run(CONFIG / "daemon.yaml").watchdogs
    wd = Watchdogs(cfg, LIMIT, T)
    assert wd.check_deadline(41, 41 * T, True, 40) is None  # 102.5 ms, as a loaded VM pauses every process


def test_nonfinite_torque_faults_naming_the_joint(parts):
    fault = check(watchdogs(), 7, [1.0, np.nan], parts)
    assert fault.reason == "nonfinite_torque" and fault.joint == 2 and fault.tick == 7


def test_saturation_held_for_the_configured_time_warns_once(parts):
    wd = watchdogs(saturation_time=10 * T, saturation_action="warn")
    for k in range(30):
        assert check(wd, k, np.array([0.0, -20.0]), parts) is None
    assert [(w.reason, w.joint, w.tick) for w in wd.warnings] == [("saturation", 2, 9)]


def test_saturation_is_judged_against_the_limit_the_driver_lowered_at_open(parts):
    """A CiA 402 drive that cannot reach the robot's limit lowers the joint's torque_limit in place when the
    bus opens, after the watchdogs were built: a command at the lowered limit is saturated."""
    limit = LIMIT.copy()
    wd = Watchdogs(WatchdogConfig(saturation_time=10 * T, saturation_action="warn"), limit, T)
    limit[1] = 10.0                                 # the drive's 0x6072 allows the elbow 10 Nm, not 15
    for k in range(30):
        assert check(wd, k, np.array([0.0, -10.0]), parts) is None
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
    assert results[3].reason == "stale_measurement" and results[3].joint == 1


def test_a_stale_joint_is_named_while_the_other_joints_advance(parts):
    wd = watchdogs(stale_ticks=2)
    meas = Measurement(2)
    for k in range(3):
        meas.stamp[:] = (0.5, k * T)                  # joint 1's drive keeps sending its old sample
        fault = wd.check_measurement(k, k * T, meas, parts.driver)
    assert fault.reason == "stale_measurement" and fault.joint == 1


def position_steps(wd, parts, steps):
    """check_measurement over readings of joint 2 at the given angles, one period apart; the faults."""
    meas = Measurement(2)
    faults = []
    for k, q2 in enumerate(steps):
        meas.q[1], meas.stamp[:] = q2, k * T
        faults.append(wd.check_measurement(k, k * T, meas, parts.driver))
    return faults


def test_a_position_step_the_speed_limit_cannot_make_is_implausible(parts):
    wd = Watchdogs(WatchdogConfig(), LIMIT, T, np.array([[-200.0, 200.0, 5.0], [-200.0, 200.0, 5.0]]),
                   np.array([1024000, 655300]))
    faults = position_steps(wd, parts, [0.0, 0.01, 0.02, 6229.0])     # 4 rad/s, then one TPDO gone mad
    assert faults[:3] == [None, None, None]
    assert faults[3].reason == "implausible_measurement" and faults[3].joint == 2 and "6229" in faults[3].detail


def test_a_fresh_reading_after_stale_ones_may_have_moved_over_all_their_ticks(parts):
    """Joint 2 moves at 4 rad/s while its drive's reading stands still for 5 ticks (ridden through, below
    stale_ticks): the fresh one is 6 periods of motion from the held one, plausible; 6 periods at 3 times the
    speed limit are not."""
    speed_limits = np.array([[-200.0, 200.0, 5.0], [-200.0, 200.0, 5.0]])
    for speed, implausible in ((4.0, False), (15.0, True)):   # jump_margin 2: up to 10 rad/s
        wd = Watchdogs(WatchdogConfig(stale_ticks=10), LIMIT, T, speed_limits, np.array([1024000, 655300]))
        meas = Measurement(2)
        faults = []
        for k in range(8):
            if k == 0 or k >= 6:                     # ticks 1-5: the same reading, stamp and all
                meas.q[1], meas.stamp[:] = speed * k * T, k * T
            faults.append(wd.check_measurement(k, k * T, meas, parts.driver))
        assert faults[:6] == [None] * 6
        assert (faults[6] is not None and faults[6].reason == "implausible_measurement") == implausible, faults[6]


def test_a_non_finite_reading_is_implausible(parts):
    faults = position_steps(watchdogs(), parts, [0.0, np.nan])
    assert faults[1].reason == "implausible_measurement" and faults[1].joint == 2


def test_without_a_speed_limit_no_step_is_implausible(parts):
    assert position_steps(watchdogs(), parts, [0.0, 50.0]) == [None, None]


def test_a_tracking_error_bound_of_the_wrong_length_is_refused():
    with pytest.raises(ConfigError, match="watchdogs.max_tracking_error: 3 values given, the robot has 2 joints"):
        watchdogs(max_tracking_error=(0.1, 0.1, 0.1))


def test_periods_skipped_before_an_on_time_tick_count_without_the_tick():
    wd = watchdogs(max_consecutive_overruns=100, overrun_threshold=100)
    assert wd.check_deadline(5, 5 * T, False, 2) is None
    assert wd.overruns == 2


def test_warnings_kept_are_bounded_but_all_are_counted(parts):
    wd = watchdogs(saturation_time=T, saturation_fraction=1.0, saturation_action="warn")   # the window rule off
    for k in range(300):                                # saturating every other tick: 150 episodes
        check(wd, k, [0.0, -20.0 if k % 2 else 0.0], parts)
    assert wd.warning_count == 150 and len(wd.warnings) == 100


# ---------------------------------------------------------------------------- saturation: the window rule
# A sliding window (saturation_window) of commands; more than saturation_fraction of them at the limit trips,
# in a row or not.  At T = 2.5 ms, 1 s is 400 commands and 0.2 of it 80: the 81st trips.

def windowed(**cfg):
    return watchdogs(saturation_time=0.5, saturation_window=1.0, saturation_fraction=0.2, **cfg)


def chatter(wd, parts, ticks, first=0, every=2):
    """``ticks`` ticks from tick ``first``: joint 2 commanded at its limit on every ``every``-th tick
    (None: never), joint 1 at rest; the faults returned."""
    faults = []
    for k in range(first, first + ticks):
        at = every is not None and k % every == 0
        faults.append(check(wd, k, [0.0, -15.0 if at else 0.0], parts))
    return [f for f in faults if f is not None]


def test_a_torque_chattering_on_and_off_the_limit_trips_the_window_rule_naming_joint_fraction_and_window(parts):
    wd = windowed(saturation_action="warn")
    assert chatter(wd, parts, 2000) == []                  # warnings are not faults
    (warning,) = wd.warnings                              # however long it goes on
    assert warning.reason == "saturation" and warning.joint == 2 and warning.tick == 160   # the 81st at the limit
    assert "15 Nm limit in 81 of the last 400 commands (20.2% of 1 s)" in warning.detail
    assert "watchdogs.saturation_fraction 0.2" in warning.detail


def test_the_same_chattering_never_trips_the_in_a_row_rule(parts):
    wd = watchdogs(saturation_time=2 * T, saturation_fraction=1.0, saturation_action="fault")   # the window off
    assert chatter(wd, parts, 2000) == [] and wd.warning_count == 0


def test_a_torque_at_the_limit_for_no_more_than_the_fraction_does_not_trip(parts):
    wd = windowed(saturation_action="fault")
    assert chatter(wd, parts, 4000, every=5) == []         # 80 of every 400 commands: not more than 20 %


def test_the_window_rule_faults_when_configured_to(parts):
    faults = chatter(windowed(saturation_action="fault"), parts, 400)
    assert faults[0].reason == "saturation" and faults[0].joint == 2 and faults[0].tick == 160


def test_a_joint_that_stays_saturated_warns_again_only_once_it_fell_to_half_the_fraction(parts):
    wd = windowed(saturation_action="warn")
    chatter(wd, parts, 1000)                               # 50 %: tripped at tick 160
    chatter(wd, parts, 1000, first=1000, every=4)          # 25 %: still past the fraction
    chatter(wd, parts, 1000, first=2000)                   # 50 % again: the same episode
    chatter(wd, parts, 400, first=3000, every=None)        # the window empties: re-armed
    chatter(wd, parts, 400, first=3400)
    assert [w.tick for w in wd.warnings] == [160, 3560]


def test_two_joints_tripping_in_the_same_tick_are_both_reported(parts):
    wd = windowed(saturation_action="warn")
    for k in range(400):
        check(wd, k, [150.0, -15.0] if k % 2 else [0.0, 0.0], parts)
    assert sorted((w.joint, w.tick) for w in wd.warnings) == [(1, 161), (2, 162)]


def test_enabling_the_drives_again_forgets_the_window(parts):
    wd = windowed(saturation_action="warn")
    chatter(wd, parts, 150)                                # 75 commands at the limit: 5 short of a trip
    wd.resume()
    assert chatter(wd, parts, 150, first=150) == [] and wd.warnings == []


def test_a_saturation_fraction_of_1_never_trips(parts):
    wd = watchdogs(saturation_time=10.0, saturation_fraction=1.0)
    for k in range(800):
        check(wd, k, [0.0, 15.0], parts)
    assert wd.warnings == []


# ---------------------------------------------------------------------------- the tracking bound from arrival

def test_a_joint_is_held_to_its_tracking_bound_from_its_first_tick_within_it(parts):
    wd = watchdogs(max_tracking_error=(0.1, 0.1))
    assert check(wd, 0, [0.0, 0.0], parts, q=(0.0, 0.0), q_ref=(0.0, 0.5)) is None   # a step: joint 2 0.5 rad off
    assert check(wd, 1, [0.0, 0.0], parts, q=(0.0, 0.45), q_ref=(0.0, 0.5)) is None  # arrived
    fault = check(wd, 2, [0.0, 0.0], parts, q=(0.0, 0.25), q_ref=(0.0, 0.5))
    assert fault.reason == "tracking_error" and fault.joint == 2 and "beyond 0.1" in fault.detail


def test_a_joint_that_starts_on_its_reference_is_held_to_its_bound_at_once(parts):
    wd = watchdogs(max_tracking_error=(0.1, 0.1))
    assert check(wd, 0, [0.0, 0.0], parts) is None
    assert check(wd, 1, [0.0, 0.0], parts, q=(0.2, 0.0), q_ref=(0.0, 0.0)).joint == 1


# ---------------------------------------------------------------------------- the shipped run files' values
RUN_FILES = [*sorted(CONFIG.glob("*.yaml")), CONFIG / "soak" / "arm_cia402.yaml", CONFIG / "soak" / "arm_mit.yaml"]


@pytest.mark.parametrize("path", RUN_FILES, ids=lambda p: p.name)
def test_every_shipped_run_file_sets_a_tracking_bound_and_the_saturation_window(path):
    assert {"saturation_window", "saturation_fraction", "max_tracking_error"} <= set(
        yaml.safe_load(path.read_text())["watchdogs"])
    cfg = load_run(path)
    bound = cfg.watchdogs.max_tracking_error
    assert len(bound) == cfg.robot.n_joints
    assert max(bound) <= 0.3                               # a joint lost to a too fast reference is 0.48 rad off
    assert cfg.watchdogs.saturation_fraction < 0.46        # one tick of delay chatters at 46 % / 68 %


def test_the_papers_experiment_stays_a_hundred_times_inside_its_bound_and_never_saturates():
    summary = runner.execute(runner.build(load_run(DEFAULT)))
    bound = load_run(DEFAULT).watchdogs.max_tracking_error
    assert summary["faults"] == [] and summary["warning_count"] == 0
    assert all(j["max_abs_err"] * 100 < b for j, b in zip(summary["joints"], bound))


def test_the_default_bound_faults_on_a_joint_lost_to_a_reference_faster_than_its_velocity_command():
    summary = runner.execute(runner.build(load_run(DEFAULT, ["trajectory.joints.1.omega=3.0"])))
    assert [(f["reason"], f["joint"]) for f in summary["faults"]] == [("tracking_error", 2)]
