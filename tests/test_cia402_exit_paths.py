"""Every way out of a can_servo session leaves the drives disabled (issue 12, item 5).

The emulated drives here have the abort connection option code 0x6007 = 0
("no action"): NMT stop alone leaves a drive as it was, so a drive's final
CiA 402 state is what the master's controlwords made of it.  Each test checks
every drive's final power state and NMT state, which the emulator records,
and what it received; ``docs/can.md`` (Exit paths) tabulates the same rows,
which each test prints (``pytest -s``).
"""
from __future__ import annotations

import numpy as np
import pytest

from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.master import CanServo
from rtctl.model.errors import DriverError
from rtctl.runtime.config import load_run
from rtctl.tools.emulate import build_emulator

from support import wait_for
from test_can_servo import CAN_VIRTUAL, T, can_run, channel

NO_ACTION = "emulator.abort_connection_option=0"
NMT_NAMES = {co.NMT_START: "NMT start", co.NMT_STOP: "NMT stop", co.NMT_PRE_OPERATIONAL: "NMT pre-op"}


def received(drive) -> str:
    """What a drive received, as the table says it: NMT commands, controlwords by SDO or RPDO."""
    words = []
    for kind, value in drive.received:
        if kind == "nmt":
            words.append(NMT_NAMES.get(value, f"NMT 0x{value:02X}"))
        else:
            words.append(f"{'SDO ' if kind == 'sdo cw' else ''}0x{value:02X}")
    return ", ".join(words)


def table_row(path: str, emulator) -> str:
    drives = "; ".join(f"node {d.node}: {received(d)} -> {d.state}, {co.NMT_STATE_NAMES[d.nmt]}"
                       for d in emulator.drives)
    return f"| {path} | {drives} |"


def open_and_enable(*overrides, before=None):
    """Open and enable can_virtual.yaml's drives (0x6007 = 0) against the emulator; the DriverError it
    ends with (or None), the driver (closed) and the emulator, once every drive has had its NMT stop."""
    sets = [f"driver.bus.channel={channel()}", NO_ACTION, *overrides]
    cfg = load_run(CAN_VIRTUAL, sets)
    emulator = build_emulator(CAN_VIRTUAL, sets).start()
    driver = CanServo(cfg.robot, T, cfg.driver.params)
    error = None
    try:
        if before:
            before(emulator)
        try:
            driver.open()
            driver.enable()
        except DriverError as exc:
            error = exc
        driver.close()
        assert wait_for(lambda: all(d.nmt == co.STOPPED for d in emulator.drives))
    finally:
        driver.close()
        emulator.stop()
    return error, driver, emulator


def lacks_rated_torque(joint: int):
    def before(emulator):
        del emulator.drives[joint - 1].od[(co.RATED_TORQUE, 0)]
    return before


def injected(*kinds: str, joint: int = 2):
    def before(emulator):
        for kind in kinds:
            emulator.inject(kind, joint=joint)
    return before


def assert_powered_down_then_stopped(drive, final: str = co.SWITCH_ON_DISABLED) -> None:
    """Quick stop, then Disable voltage, then NMT stop, last of all it received; and there it is."""
    tail = [entry for entry in drive.received if entry[0] != "sdo cw"][-3:]
    assert tail == [("cw", co.CW_QUICK_STOP), ("cw", co.CW_DISABLE_VOLTAGE), ("nmt", co.NMT_STOP)], drive.received
    assert (drive.state, drive.nmt) == (final, co.STOPPED)


# ====================================================================== open
def test_an_sdo_abort_during_open_after_a_drive_was_configured_stops_every_drive():
    error, driver, emulator = open_and_enable(before=lacks_rated_torque(joint=2))
    print(table_row("open: SDO abort on node 2 after node 1 was configured", emulator))
    assert "node 2: SDO read 0x6076 'Motor rated torque': Code 0x06020000, Object does not exist" in str(error)
    assert "set-up failed: NMT stop to every drive" in driver.events
    for d in emulator.drives:                   # never switched on: Disable voltage by SDO, then NMT stop
        assert d.received[-1] == ("nmt", co.NMT_STOP) and ("sdo cw", co.CW_DISABLE_VOLTAGE) in d.received
        assert (d.state, d.nmt) == (co.SWITCH_ON_DISABLED, co.STOPPED)


def test_a_drive_an_earlier_session_left_enabled_is_disabled_before_its_set_up():
    def left_enabled(emulator):
        d = emulator.drives[0]
        d.nmt, d.state = co.OPERATIONAL, co.OPERATION_ENABLED
    error, driver, emulator = open_and_enable(before=left_enabled)
    print(table_row("open: node 1 found in Operation enabled (an earlier session, 0x6007 = 0)", emulator))
    assert error is None
    first = emulator.drives[0]
    assert first.received[:2] == [("nmt", co.NMT_PRE_OPERATIONAL), ("sdo cw", co.CW_DISABLE_VOLTAGE)]
    assert "operation enabled -> switch on disabled" in first.events   # pre-op alone left it enabled


# ====================================================================== enable
ENABLE_FAILURES = [
    # (path, overrides, before, what the error says, joint 2's final state)
    ("a drive in Fault, no fault_reset", (), injected("fault"), "node 2 (joint 2) is in Fault", co.FAULT),
    ("a drive that never reaches Operation enabled", ("driver.enable_timeout=0.3",), injected("refuse_enable"),
     "not in Operation enabled after 0.3 s: node 1: operation enabled, node 2: switched on", co.SWITCH_ON_DISABLED),
    ("a heartbeat lost during enable", ("driver.enable_timeout=5", "driver.heartbeat_timeout=0.2"),
     injected("refuse_enable", "stop_heartbeat"), "heartbeat of node 2 (joint 2) lost", co.SWITCH_ON_DISABLED),
]


@pytest.mark.parametrize("path, overrides, before, says, final", ENABLE_FAILURES, ids=[c[0] for c in ENABLE_FAILURES])
def test_a_failed_enable_quick_stops_and_disables_every_drive_then_stops_it(path, overrides, before, says, final):
    error, driver, emulator = open_and_enable(*overrides, before=before)
    print(table_row(f"enable: {path}", emulator))
    assert says in str(error)
    assert "enable failed: quick stop, disable voltage, NMT stop" in driver.events
    first, second = emulator.drives
    assert ("cw", co.CW_SHUTDOWN) in first.received                # node 1 was on its way to being enabled
    assert_powered_down_then_stopped(first)
    assert_powered_down_then_stopped(second, final)
    assert not any("did not confirm" in e for e in driver.events)  # both answered with their statusword


def test_a_drive_whose_tpdos_stop_during_enable_is_disabled_and_named_as_unconfirmed():
    """Its TPDOs vanish after two SYNCs: node 1 is Switched on by then.  Node 2 still hears its
    controlwords, but cannot confirm them: the events name it."""
    error, driver, emulator = open_and_enable("emulator.faults=[{kind: drop_tpdo, joint: 2, at: 0.005}]")
    print(table_row("enable: TPDOs of node 2 lost after two SYNCs", emulator))
    assert "TPDO1/2 of node 2 (joint 2) missing or late" in str(error)
    first, second = emulator.drives
    assert ("cw", co.CW_SWITCH_ON) in first.received
    assert_powered_down_then_stopped(first)
    assert_powered_down_then_stopped(second)
    assert "node 2 (joint 2) did not confirm Switch on disabled within 1 s: no TPDO1 from it" in driver.events
    assert not any("node 1 (joint 1) did not confirm" in e for e in driver.events)


# ====================================================================== the run
def test_the_end_of_a_run_leaves_every_drive_disabled_by_its_controlwords():
    summary, driver, emulator = can_run(NO_ACTION, duration=0.05)
    print(table_row("run: end of the run (safe stop)", emulator))
    assert summary["faults"] == []
    for d in emulator.drives:
        assert d.received[-4:] == [("cw", co.CW_ENABLE_OPERATION), ("cw", co.CW_QUICK_STOP),
                                   ("cw", co.CW_DISABLE_VOLTAGE), ("nmt", co.NMT_STOP)]
        assert (d.state, d.nmt) == (co.SWITCH_ON_DISABLED, co.STOPPED)


def test_a_fault_in_the_run_leaves_every_drive_disabled_by_its_controlwords():
    summary, driver, emulator = can_run(NO_ACTION, "emulator.faults=[{kind: emcy, joint: 1, at: 0.02}]",
                                        duration=0.5)
    print(table_row("run: a fault (EMCY 0x1000 from node 1), STO", emulator))
    assert summary["faults"][0]["reason"] == "driver_fault"
    for d in emulator.drives:
        assert_powered_down_then_stopped(d)
    assert np.all(driver.applied == 0.0)


def test_a_drive_gone_bus_off_in_the_run_is_named_as_unconfirmed_and_the_other_disabled():
    # off the bus for the rest of the test (without a duration it would be back after 0.1 s)
    summary, driver, emulator = can_run(NO_ACTION, "emulator.faults=[{kind: bus_off, joint: 1, at: 0.02, "
                                                   "duration: 60}]", duration=0.5)
    print(table_row("run: node 1 bus-off, STO", emulator))
    assert "CAN bus-off" in summary["faults"][0]["detail"]
    gone, other = emulator.drives
    assert gone.state == co.FAULT                               # it went off the bus in Fault, hears nothing
    assert_powered_down_then_stopped(other)
    assert any(e.startswith("node 1 (joint 1) did not confirm Switch on disabled") for e in driver.events)
