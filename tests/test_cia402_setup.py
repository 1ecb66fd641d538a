"""can_servo's set-up against drives it was not written with: gears, the drive's own torque limits,
the cycle objects and the quick stop option (issue 12, items 1, 2 and 7); stale SDO replies."""
from __future__ import annotations

import threading

import can
import numpy as np
import pytest

from rtctl.drivers.base import Measurement
from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.master import CanServo
from rtctl.model.errors import ConfigError, DriverError
from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.tools.emulate import build_emulator

from test_can_servo import CAN_GEARED, CAN_VIRTUAL, QUANTIZATION_RTOL, can_run, channel, direct_run, enabled_drives, rms


def one_cycle(driver, tau) -> Measurement:
    """Command ``tau``, then read: the drives report what they applied since."""
    meas = Measurement(driver.n_joints)
    driver.read(meas)
    driver.write(np.asarray(tau, dtype=float))
    driver.read(meas)
    return meas


# ====================================================================== gears
def test_a_10_to_1_geared_shoulder_tracks_as_the_direct_backend():
    """config/can_geared.yaml: a 5 Nm motor behind 10:1 at 90 %, its 3500 per mille peak; per mille
    steps of 0.045 Nm at the joint, finer than can_virtual's 0.15."""
    geared, driver, _ = can_run(config=CAN_GEARED, duration=2.0)
    assert geared["faults"] == []
    np.testing.assert_allclose(driver.rated, [5.0, 15.0])
    assert driver.max_permille == [3334, 1000]                  # 0x6072 lowered to 150 Nm / 45 Nm per 1000
    np.testing.assert_allclose(rms(geared), rms(direct_run(duration=2.0)), rtol=QUANTIZATION_RTOL)


def test_the_torque_through_a_gear_is_ratio_times_efficiency_times_the_motors():
    with enabled_drives(config=CAN_GEARED) as (driver, emulator):
        one_cycle(driver, [-60.0, 5.0])
        shoulder = emulator.drives[0]
        assert shoulder.torque_permille == round(-60.0 / (5.0 * 10 * 0.9) * 1000)     # the motor's per mille
        assert shoulder.joint_torque() == pytest.approx(-60.0, abs=0.045)
        np.testing.assert_allclose(driver.applied, [-60.0, 5.0], atol=0.045)
        np.testing.assert_allclose(driver.torque_actual, driver.applied)            # 0x6077 through the gear


def test_gear_lists_of_the_wrong_length_are_config_errors():
    with pytest.raises(ConfigError, match=r"driver.gear_ratio: 1 values for 2 joints"):
        runner.build(load_run(CAN_VIRTUAL, ["driver.gear_ratio=[10]"]))
    with pytest.raises(ConfigError, match=r"emulator.gear_efficiency: 3 values for 2 joints"):
        build_emulator(CAN_VIRTUAL, ["emulator.gear_efficiency=[0.9, 0.9, 0.9]"])


@pytest.mark.parametrize("key, value", [("gear_ratio", "[0, 1]"), ("gear_efficiency", "[1.2, 1]"),
                                        ("gear_efficiency", "[0, 1]")])
def test_a_gear_ratio_or_efficiency_out_of_range_is_refused(key, value):
    with pytest.raises(ConfigError, match=f"driver.{key}"):
        load_run(CAN_VIRTUAL, [f"driver.{key}={value}"])


# ====================================================================== the drive's own limits
SHORT_OF_THE_LIMIT = [
    # a 1 Nm rated motor on the direct-drive shoulder: int16 per mille reaches 32.767 Nm
    (("emulator.rated_torque=[1.0, 15.0]", "emulator.max_torque_permille=65535"),
     "can_servo: node 1 (joint 1): the target torque 0x6071 (INTEGER16, per mille) reaches 32.767 Nm at the "
     "joint (rated torque 0x6076 1 Nm x gear 1 x efficiency 1), below its torque limit 150 Nm; raise the "
     "drive's limit, lower the robot's, or set driver.allow_lower_torque_limit: true"),
    # the drive's own 0x6072 at 30 % of 150 Nm: 45 Nm
    (("emulator.max_torque_permille=300",),
     "can_servo: node 1 (joint 1): max torque 0x6072 reads 300 per mille: 45 Nm at the joint (rated torque "
     "0x6076 150 Nm x gear 1 x efficiency 1), below its torque limit 150 Nm; raise the drive's limit, lower "
     "the robot's, or set driver.allow_lower_torque_limit: true"),
]


@pytest.mark.parametrize("overrides, says", SHORT_OF_THE_LIMIT, ids=("int16 range", "0x6072"))
def test_a_drive_that_cannot_reach_the_joints_limit_is_a_set_up_error_naming_both(overrides, says):
    with pytest.raises(DriverError) as err:
        can_run(*overrides, duration=0.05)
    assert str(err.value) == says


def test_allowed_a_lower_limit_is_noted_and_every_command_is_clamped_to_it():
    with enabled_drives("emulator.max_torque_permille=300", "driver.allow_lower_torque_limit=true") as (driver,
                                                                                                      emulator):
        assert any("the joint's limit is lowered to 45 Nm (driver.allow_lower_torque_limit)" in e
                   for e in driver.events)
        np.testing.assert_allclose(driver.torque_limit, [45.0, 4.5])        # 300 per mille of 150 and 15 Nm
        one_cycle(driver, [100.0, -100.0])
        np.testing.assert_allclose(driver.command, [45.0, -4.5])            # the command the loop sees
        np.testing.assert_allclose(driver.applied, [45.0, -4.5])            # what the drives apply
        assert [d.joint_torque() for d in emulator.drives] == pytest.approx([45.0, -4.5])


def test_the_applied_torque_is_what_the_drive_applies_never_more_than_its_0x6072():
    """The issue's case: the telemetry said 50.7 Nm while the drive applied 45.  Now a drive's own limit
    below the robot's is a set-up error, or, allowed, the clamp: applied is never beyond 0x6072."""
    with enabled_drives("emulator.max_torque_permille=300", "driver.allow_lower_torque_limit=true") as (driver,
                                                                                                      emulator):
        one_cycle(driver, [50.7, 0.0])
        assert driver.applied[0] == pytest.approx(emulator.drives[0].joint_torque()) == pytest.approx(45.0)


def test_a_drive_without_0x6072_is_noted_and_limited_by_the_int16_range_of_0x6071():
    """A maxon EPOS4 has no 0x6072 (it limits its current in an object of its own): the set-up says so
    and goes on; the joint's limit is the robot's, which the int16 range reaches."""
    summary, driver, _ = can_run("driver.eds=[]", "emulator.missing_objects=[0x6072]", duration=0.05)
    assert summary["faults"] == []
    assert ("can_servo: node 1: no 0x6072:00 (max torque: the drive's own torque limit is not known to the "
            "master): Code 0x06020000, Object does not exist") in driver.events
    np.testing.assert_array_equal(driver.torque_limit, [150.0, 15.0])


# ====================================================================== cycle objects, quick stop option
def test_a_drive_without_the_cycle_objects_is_noted_and_runs():
    summary, driver, _ = can_run("emulator.missing_objects=[0x1006, 0x60C2]", duration=0.05)
    assert summary["faults"] == []
    for node in (1, 2):
        assert (f"can_servo: node {node}: no 0x1006:00 (communication cycle period): Code 0x06020000, Object "
                "does not exist; not set") in driver.events
        assert (f"can_servo: node {node}: no 0x60C2:01 (interpolation time period): Code 0x06020000, Object "
                "does not exist; not set") in driver.events


def test_a_drive_that_reads_back_another_interpolation_period_is_a_set_up_error():
    """A drive whose 0x60C2:2 stays at -3 (milliseconds) cannot hold 2.5 ms."""
    with pytest.raises(DriverError) as err:
        can_run("emulator.interpolation_index=-3", duration=0.05)
    assert str(err.value) == ("can_servo: node 1: 0x60C2 (interpolation time period) reads 25 x 10^-3 s after "
                              "25 x 10^-4 s (the loop's period, 2.5 ms) was written")


def keeps(index: int, value: int):
    """``before`` for can_run: node 1 acknowledges writes of ``index`` and keeps ``value`` there."""
    def before(emulator):
        drive = emulator.drives[0]
        after_write = drive._after_write

        def keeping(i, sub):
            out = after_write(i, sub)
            if i == index:
                drive.od[(i, sub)][0] = value
            return out
        drive._after_write = keeping
    return before


@pytest.mark.parametrize("overrides, index, value, says", [
    ((), co.CYCLE_PERIOD, 2000,
     "can_servo: node 1: 0x1006 (communication cycle period) reads 2000 us after 2500 us was written"),
    (("driver.quick_stop_option=5",), co.QUICK_STOP_OPTION, 2,
     "can_servo: node 1: 0x605A (quick stop option code) reads 2 after 5 was written"),
], ids=("0x1006", "0x605A"))
def test_a_drive_that_reads_back_another_cycle_period_or_quick_stop_option_is_a_set_up_error(overrides, index,
                                                                                                value, says):
    with pytest.raises(DriverError) as err:
        can_run(*overrides, duration=0.05, before=keeps(index, value))
    assert str(err.value) == says


def test_the_same_drive_takes_a_period_of_whole_milliseconds():
    summary, _, emulator = can_run("emulator.interpolation_index=-3", "loop.period=0.002", duration=0.05)
    assert summary["faults"] == []
    assert [(d.get(co.INTERPOLATION_PERIOD, 1), d.get(co.INTERPOLATION_PERIOD, 2)) for d in emulator.drives] == \
        [(2, -3), (2, -3)]
    assert [d.get(co.CYCLE_PERIOD) for d in emulator.drives] == [2000, 2000]


def test_the_quick_stop_option_is_written_when_the_config_sets_it():
    _, _, emulator = can_run("driver.quick_stop_option=5", duration=0.05)
    assert [d.get(co.QUICK_STOP_OPTION) for d in emulator.drives] == [5, 5]


def test_a_quick_stop_option_the_drive_lacks_is_a_set_up_error():
    with pytest.raises(DriverError, match=r"node 1: SDO write 0x605A 'Quick stop option code' = 5: Code 0x06020000"):
        can_run("driver.quick_stop_option=5", "emulator.missing_objects=[0x605A]", duration=0.05)


# ====================================================================== stale SDO replies
def send(bus: can.BusABC, frame) -> None:
    cob_id, data = frame
    bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))


def next_request(spy: can.BusABC, node: int, timeout: float = 30.0) -> bytes:
    """The master's next SDO request to ``node``, as the bus carried it."""
    while True:
        msg = spy.recv(timeout)
        assert msg is not None, "the master sent no SDO request"
        if msg.arbitration_id == co.SDO_RX_BASE + node:
            return bytes(msg.data)


# while the master waits for its 0x6040 write, besides the drive's late answer to 0x1000: nothing, or an abort
# of another object (canopen took the first for the write's reply: "Unexpected response 0x43"; the second for
# the write's abort)
ALSO_STALE = {"nothing else": [], "an abort of 0x6060": [co.sdo_abort(1, co.MODES_OF_OPERATION, 0, co.ABORT_STATE)]}


@pytest.mark.parametrize("also", ALSO_STALE.values(), ids=ALSO_STALE.keys())
def test_a_late_sdo_reply_is_not_taken_for_the_answer_to_the_next_request(also):
    """The soak's "Unexpected response 0x43": a drive answers late (its thread held here), so replies to
    earlier requests come while the next one waits.  A stale reply is sent on node 1's SDO tx id before
    the drive answers: an upload reply of 0x1000, the late answer of an earlier session.  The master's
    first request (0x1000) takes it, as it answers that request; the drive's own answer to 0x1000 (and
    ``also``) then come while the master waits for its 0x6040 write: they are dropped, the write takes
    its own reply, and the set-up and enable succeed."""
    sets = [f"driver.bus.channel={channel()}", "driver.sdo_timeout=30"]      # no time-out in a VM stall
    cfg = load_run(CAN_VIRTUAL, sets)
    emulator = build_emulator(CAN_VIRTUAL, sets).start()
    spy = can.Bus(interface="virtual", channel=cfg.driver.params.bus["channel"])
    driver = CanServo(cfg.robot, cfg.loop.period, cfg.driver.params)
    failed = []

    def open_and_enable():
        try:
            driver.open()
            driver.enable()
        except Exception as exc:      # noqa: BLE001 -- reported by the test thread
            failed.append(exc)
    master = threading.Thread(target=open_and_enable)
    try:
        with emulator._lock:                                         # the drives hear nothing meanwhile
            master.start()
            assert next_request(spy, 1)[:4] == co.sdo_upload(1, co.DEVICE_TYPE, 0)[1][:4]
            device = emulator.drives[0].get(co.DEVICE_TYPE).to_bytes(4, "little")
            send(spy, co.sdo_upload_reply(1, co.DEVICE_TYPE, 0, device))
            assert next_request(spy, 1)[:4] == co.sdo_download(1, co.CONTROLWORD, 0, 0, 2)[1][:4]
            for frame in also:
                send(spy, frame)
        master.join(60.0)
        assert failed == [] and driver.state == "enabled"
        stale = f"{1 + len(also)} stale SDO repl{'y' if not also else 'ies'} dropped"
        assert f"can_servo: node 1: SDO set-up: {stale} (the last 0x43 for 0x1000:00)" in driver.events
        assert emulator.drives[0].get(co.MODES_OF_OPERATION_DISPLAY) == co.CYCLIC_SYNC_TORQUE
    finally:
        master.join(60.0)
        driver.close()
        spy.shutdown()
        emulator.stop()
