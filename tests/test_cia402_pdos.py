"""can_servo's cyclic path against drives it was not written with: padded and short TPDOs, one
drive's missing TPDOs, and EMCY codes by class (issue 12, items 3, 4 and 6)."""
from __future__ import annotations

import can
import numpy as np

from rtctl.drivers.base import Measurement
from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.master import MAX_EMCY_EVENTS, CanServo
from rtctl.runtime.config import load_run

from test_can_servo import CAN_VIRTUAL, T, can_run, channel, enabled_drives, rms


# ====================================================================== tolerant PDOs
def test_tpdos_padded_to_8_bytes_are_taken_from_their_mapped_bytes():
    padded, driver, _ = can_run("emulator.pad_tpdos=true", duration=0.3)
    plain, _, _ = can_run(duration=0.3)
    assert padded["faults"] == [] and driver.counters["tpdo_short"] == 0 and driver.counters["malformed"] == 0
    np.testing.assert_array_equal(rms(padded), rms(plain))


def test_tpdos_shorter_than_their_mapping_fault_as_wrong_length_not_as_missing():
    summary, driver, _ = can_run("emulator.faults=[{kind: short_tpdo, joint: 2, at: 0.25}]", duration=1.0)
    detail = summary["faults"][0]["detail"]
    assert detail == ("TPDO1 of node 2 (joint 2): 4 bytes, its mapping needs 6; TPDO2 of node 2 (joint 2): 4 bytes, "
                      "its mapping needs 6 (wrong length: no usable one for 1 cycle(s))")
    assert driver.counters["tpdo_short"] >= 2                     # and more in the safe stop after it
    assert "TPDO1 of node 2 (joint 2): 4 bytes, its mapping needs 6" in driver.events


# ====================================================================== stale data per joint
def test_one_drives_missing_tpdos_leave_its_joint_stale_and_the_other_fresh_until_the_limit():
    """tpdo_miss_limit 3, joint 2's TPDOs dropped: joint 1's reading advances every tick (stamp and
    angle; the arm falls from initial_q), joint 2's stands still; the third miss latches the fault."""
    with enabled_drives("driver.tpdo_miss_limit=3", "emulator.initial_q=[0.5, -1.0]") as (driver, emulator):
        meas, zero = Measurement(2), np.zeros(2)
        driver.read(meas)
        driver.write(zero)
        emulator.inject("drop_tpdo", joint=2)
        for miss in (1, 2, 3):
            before = meas.q.copy(), meas.stamp.copy(), meas.dq.copy()
            driver.read(meas)
            driver.write(zero)
            assert meas.stamp[0] > before[1][0] and meas.q[0] != before[0][0]            # joint 1: fresh
            assert (meas.stamp[1], meas.q[1], meas.dq[1]) == (before[1][1], before[0][1], before[2][1])   # stale
            assert (driver.fault is None) == (miss < 3), (miss, driver.fault)
        assert driver.fault == ("TPDO1/2 of node 2 (joint 2) missing or late: not in within 250 ms of SYNC for "
                                "3 cycle(s)")


def test_a_run_with_a_miss_limit_of_3_ends_in_the_driver_fault_at_the_third_miss():
    summary, driver, _ = can_run("driver.tpdo_miss_limit=3", "emulator.faults=[{kind: drop_tpdo, joint: 2, at: 0.25}]",
                                 duration=1.0)
    f = summary["faults"][0]
    assert f["reason"] == "driver_fault" and "for 3 cycle(s)" in f["detail"]
    assert driver.counters["tpdo_missed"] == 3                  # joint 2's three misses; joint 1 never missed


# ====================================================================== EMCY classes
def test_an_informational_emcy_from_a_drive_that_stays_enabled_does_not_stop_the_run():
    summary, driver, _ = can_run("emulator.faults=[{kind: emcy, joint: 1, at: 0.25, code: 0x8120}]", duration=0.5)
    assert summary["faults"] == [] and summary["ticks"] == round(0.5 / T)
    assert "EMCY from node 1 (joint 1): EMCY code 0x8120, error register 0x01: warn" in driver.events
    assert driver.counters["emcy_0x8120"] == 1
    # and the run's summary carries it, as the operator reads it afterwards (--summary-json)
    assert "EMCY from node 1 (joint 1): EMCY code 0x8120, error register 0x01: warn" in summary["driver_events"]
    assert summary["driver_counters"]["emcy_0x8120"] == 1


def test_the_config_can_make_a_warning_a_fault():
    summary, _, _ = can_run("emulator.faults=[{kind: emcy, joint: 1, at: 0.25, code: 0x8120}]",
                            "driver.emcy_actions=[{code: 0x8120, action: fault}]", duration=0.5)
    assert summary["faults"][0]["detail"] == "EMCY from node 1 (joint 1): EMCY code 0x8120, error register 0x01"


def test_the_config_can_ignore_a_class_and_it_is_still_recorded():
    summary, driver, _ = can_run("emulator.faults=[{kind: emcy, joint: 2, at: 0.25, code: 0x2310}]",
                                 "driver.emcy_actions=[{code: 0x2300, mask: 0xFF00, action: ignore}]", duration=0.5)
    assert summary["faults"] == []
    assert "EMCY from node 2 (joint 2): EMCY code 0x2310, error register 0x01: ignore" in driver.events
    assert driver.counters["emcy_0x2310"] == 1


def test_an_error_reset_emcy_is_ignored_and_recorded():
    summary, driver, _ = can_run("emulator.faults=[{kind: emcy, joint: 2, at: 0.25, code: 0}]", duration=0.5)
    assert summary["faults"] == [] and driver.counters["emcy_0x0000"] == 1


def test_a_chattering_drive_fills_the_events_with_its_first_emcys_only():
    cfg = load_run(CAN_VIRTUAL, [f"driver.bus.channel={channel()}"])
    driver = CanServo(cfg.robot, T, cfg.driver.params)           # not opened: frames are handed to it
    frame = can.Message(arbitration_id=0x081, data=co.emcy(1, co.EMCY_ERROR_PASSIVE)[1], is_extended_id=False)
    for _ in range(3 * MAX_EMCY_EVENTS):
        driver._dispatch(frame, late=False)
    assert driver.counters["emcy_0x8120"] == 3 * MAX_EMCY_EVENTS and driver.fault is None
    noted = [e for e in driver.events if e.startswith("EMCY")]
    assert len(noted) == MAX_EMCY_EVENTS and noted[-1].endswith("; further EMCYs are only counted")
