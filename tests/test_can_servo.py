"""The can_servo backend against the CiA 402 emulator: set-up, tracking through CAN, faults, bad frames.

Runs on the simulated clock: the loop does not wait for real time, the
emulator answers each SYNC.  Over ``virtual`` the emulator is a thread of
this process; over ``udp_multicast`` it is ``rtctl emulate`` in a process of
its own.  Deadlines are generous (VM stalls); no test asserts a timing.
"""
from __future__ import annotations

import contextlib
import itertools
import os
import signal
import subprocess
import time
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rtctl.drivers.base import Measurement
from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.master import CanServo, bus_kwargs
from rtctl.drivers.can.cia402.setup import DriveLimits
from rtctl.emulators.cia402 import DriveEmulator, inject_over_can
from rtctl.model.errors import ConfigError, DriverError
from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.recording import open_recording
from rtctl.tools.emulate import build_emulator

from support import RTCTL, wait_for

REPO = Path(__file__).resolve().parents[1]
CAN_VIRTUAL = REPO / "config" / "can_virtual.yaml"
CAN_UDP = REPO / "config" / "can_udp.yaml"
CAN_GEARED = REPO / "config" / "can_geared.yaml"
DEFAULT = REPO / "config" / "default.yaml"
T = 0.0025
_unique = itertools.count()


def channel() -> str:
    return f"can_servo_test_{os.getpid()}_{next(_unique)}"


def udp_port() -> int:
    """A port of this test's own: every udp_multicast bus on a port hears every other."""
    return 44000 + (os.getpid() * 7 + next(_unique)) % 9000


# Through CAN the torque is sent in per-mille of the rated torque: the RMS may
# differ from the direct plant's by this much (see the tracking test).
QUANTIZATION_RTOL = 0.06


def can_run(*overrides, duration: float = 1.0, before=None, config: Path = CAN_VIRTUAL):
    """The paper's run through CAN (``config``, a virtual-bus run file) on a virtual bus of its own;
    returns (summary, driver, emulator).  ``before(emulator)`` may inject something before the
    master opens the drives."""
    sets = [f"driver.bus.channel={channel()}", f"loop.duration={duration}", *overrides]
    cfg = load_run(config, sets)
    parts = runner.build(cfg)
    emulator = build_emulator(config, sets).start()
    try:
        if before:
            before(emulator)
        summary = runner.execute(parts, log=lambda message: None)
        wait_for(lambda: all(d.nmt == co.STOPPED for d in emulator.drives if d.node not in emulator._silent))
    finally:
        emulator.stop()
    return summary, parts.driver, emulator


@contextlib.contextmanager
def enabled_drives(*overrides, config: Path = CAN_VIRTUAL, before=None):
    """A CanServo opened and enabled against ``config``'s emulated drives on a virtual bus of its own:
    yields (driver, emulator); closes both."""
    sets = [f"driver.bus.channel={channel()}", *overrides]
    cfg = load_run(config, sets)
    emulator = build_emulator(config, sets).start()
    driver = CanServo(cfg.robot, cfg.loop.period, cfg.driver.params)
    try:
        if before:
            before(emulator)
        driver.open()
        driver.enable()
        yield driver, emulator
    finally:
        driver.close()
        emulator.stop()


def direct_run(*overrides, duration: float = 1.0) -> dict:
    cfg = runner.with_overrides(load_run(DEFAULT, list(overrides)), duration)
    return runner.execute(runner.build(cfg), log=lambda message: None)


def rms(summary) -> np.ndarray:
    return np.array([j["rms"] for j in summary["joints"]])


def assert_safe_stop(driver: CanServo, emulator: DriveEmulator) -> None:
    """Torque off, drives disabled, NMT stop received (bus-off drives cannot hear it, and are in Fault)."""
    assert driver.events[-1].startswith("safe stop")
    assert driver.state == "closed" and np.all(driver.applied == 0.0)
    for d in emulator.drives:
        assert d.joint_torque() == 0.0
        if d.node in emulator._silent:
            assert d.state == co.FAULT
        else:
            assert d.nmt == co.STOPPED and d.state in (co.SWITCH_ON_DISABLED, co.FAULT)


# ====================================================================== set-up
def test_a_node_list_that_does_not_fit_the_robot_is_a_config_error():
    with pytest.raises(ConfigError, match="driver.nodes: give 2 distinct node ids"):
        runner.build(load_run(CAN_VIRTUAL, ["driver.nodes=[1, 1]"]))
    with pytest.raises(ConfigError, match="driver.direction"):
        runner.build(load_run(CAN_VIRTUAL, ["driver.direction=[2, 1]"]))


def test_the_bus_section_passes_its_keys_to_can_bus_unchanged():
    cfg = load_run(CAN_UDP, ["driver.bus.some_vendor_option=7"])
    assert bus_kwargs(cfg.driver.params.bus) == {"interface": "udp_multicast", "channel": "ff01::7279:6374:6c",
                                                 "port": 43115, "some_vendor_option": 7}


def test_a_bus_section_that_is_not_a_mapping_of_values_is_refused():
    with pytest.raises(ConfigError, match=r"driver.bus.interface: expected a plain value or a list"):
        load_run(CAN_UDP, ["driver.bus.interface={a: 1}"])


def test_a_bus_python_can_cannot_open_is_a_driver_error_naming_it():
    parts = runner.build(load_run(CAN_VIRTUAL, ["driver.bus.interface=no_such_interface"]))
    with pytest.raises(DriverError, match="cannot open the CAN bus .*no_such_interface"):
        parts.driver.open()


def test_open_configures_every_drive_over_sdo_and_starts_it():
    summary, driver, emulator = can_run(duration=0.05)
    assert summary["faults"] == []
    np.testing.assert_allclose(driver.rated, [150.0, 15.0])               # read back from 0x6076
    for d in emulator.drives:
        assert d.get(co.MODES_OF_OPERATION) == 10 and d.get(co.MODES_OF_OPERATION_DISPLAY) == 10
        assert [d.get(co.TPDO_MAP, s) for s in range(3)] == [2, 0x60410010, 0x60640020]
        assert [d.get(co.TPDO_MAP + 1, s) for s in range(3)] == [2, 0x606C0020, 0x60770010]
        assert [d.get(co.RPDO_MAP, s) for s in range(3)] == [2, 0x60400010, 0x60710010]
        assert d.get(co.TPDO_COMM, 2) == 1 and d.get(co.RPDO_COMM, 2) == 255     # can_virtual: on_arrival
        assert d.get(co.TPDO_COMM + 2, 1) & co.PDO_COB_INVALID                    # unused PDOs disabled
        assert d.get(co.PRODUCER_HEARTBEAT) == 20
        assert d.get(co.CONSUMER_HEARTBEAT, 1) == (127 << 16) | 1000
        assert d.get(co.MAX_TORQUE) == 1000
        assert d.get(co.CYCLE_PERIOD) == 2500                                    # us: the loop's period
        assert (d.get(co.INTERPOLATION_PERIOD, 1), d.get(co.INTERPOLATION_PERIOD, 2)) == (25, -4)   # 25e-4 s
        assert d.get(co.QUICK_STOP_OPTION) == 2                                  # not configured: left alone
        # pre-operational, then Disable voltage before anything else
        assert d.received[:2] == [("nmt", co.NMT_PRE_OPERATIONAL), ("sdo cw", co.CW_DISABLE_VOLTAGE)]
    assert "operation enabled" in driver.events


def test_open_fails_with_a_driver_error_when_no_drive_answers():
    cfg = load_run(CAN_VIRTUAL, [f"driver.bus.channel={channel()}", "driver.boot_timeout=0.3",
                                 "driver.sdo_timeout=0.1"])
    driver = CanServo(cfg.robot, T, cfg.driver.params)
    with pytest.raises(DriverError, match="node 1 does not answer SDO"):
        driver.open()


def test_a_drive_in_fault_is_not_reset_unless_asked():
    with pytest.raises(DriverError, match="fault_reset"):
        can_run(duration=0.05, before=lambda emulator: emulator.inject("fault", joint=2))


def test_a_drive_in_fault_is_reset_when_asked():
    summary, driver, emulator = can_run("driver.fault_reset=true", duration=0.05,
                                        before=lambda emulator: emulator.inject("fault", joint=2))
    assert summary["faults"] == []
    assert "fault reset" in emulator.drives[1].events


def test_consecutive_runs_against_one_emulator_start_alike():
    """... even after a set-up longer than the drives' heartbeat consumer time (their watch restarts)."""
    sets = [f"driver.bus.channel={channel()}", "loop.duration=0.3",
                                 "driver.drive_heartbeat_timeout_ms=50"]
    cfg = load_run(CAN_VIRTUAL, sets)
    with build_emulator(CAN_VIRTUAL, sets) as emulator:
        first = runner.execute(runner.build(cfg), log=lambda message: None)
        assert wait_for(lambda: emulator.runs == 1)
        time.sleep(0.1)
        second = runner.execute(runner.build(cfg), log=lambda message: None)
    np.testing.assert_array_equal(rms(first), rms(second))


def per_kind(counters, prefix: str) -> dict:
    return {k[len(prefix):]: n for k, n in counters.items() if k.startswith(prefix)}


def test_the_drives_received_every_frame_the_master_sent_counted_per_kind():
    """What a soak's invariant frames checks (docs/soak.md): the master's sent_* in the run's summary and the
    emulator's received_* by the same names, the SDO set-up included, equal once every drive is stopped."""
    summary, _, emulator = can_run(duration=0.2)
    sent = per_kind(summary["driver_counters"], "sent_")
    assert set(sent) == {"nmt", "sdo", "sync", "rpdo1", "heartbeat"}
    assert per_kind(emulator.counters, "received_") == sent


def test_a_frame_that_fails_to_send_counts_as_send_failed_not_as_sent():
    with enabled_drives() as (driver, _):
        sent = per_kind(driver.counters, "sent_")
        driver.bus.shutdown()
        assert not driver.send(*co.sync(), quiet=True)
        assert per_kind(driver.counters, "sent_") == sent and driver.counters["send_failed"] == 1


def test_the_units_follow_direction_and_zero_offset():
    """Drives mounted the other way round, with their encoders' zero elsewhere: the same run."""
    plain, _, _ = can_run(duration=0.3)
    turned, _, emulator = can_run("driver.direction=[-1, -1]", "driver.zero_offset=[5000, -700]", duration=0.3)
    assert turned["faults"] == []
    # a reversed encoder truncates the other way: the measured angle differs by up to one count
    count = 2 * np.pi / 1024000
    np.testing.assert_allclose(rms(turned), rms(plain), rtol=0.05, atol=count)


# ====================================================================== tracking through CAN
def test_the_paper_experiment_through_can_tracks_as_on_the_direct_backend():
    """Commands acting on arrival (can_virtual.yaml): as direct, but for torque quantization (per-mille).

    The per-mille steps (0.15 / 0.015 Nm) cost a few per cent of RMS at the
    default profile's 2e-5 / 5e-5 rad (3.2 % on joint 2 measured): 6 % bounds it."""
    through_can, _, _ = can_run(duration=2.0)
    direct = direct_run(duration=2.0)
    assert through_can["faults"] == [] and direct["faults"] == []
    np.testing.assert_allclose(rms(through_can), rms(direct), rtol=QUANTIZATION_RTOL)


def test_commands_at_the_next_sync_track_as_the_direct_backend_one_tick_late():
    pd = "controller=config/controllers/pd_gravity.yaml"
    through_can, _, _ = can_run("driver.command_timing=next_sync", pd, duration=1.0)
    delayed = direct_run(pd, "driver.actuation_delay_ticks=1", duration=1.0)
    undelayed = direct_run(pd, duration=1.0)
    np.testing.assert_allclose(rms(through_can), rms(delayed), rtol=0.01)
    # nearer the delayed run than the undelayed one by far: the tick of delay is there
    assert np.all(np.abs(rms(through_can) - rms(delayed)) < 0.2 * np.abs(rms(through_can) - rms(undelayed)))


def _emulate(config: Path, port: int, *overrides: str) -> subprocess.Popen:
    """``rtctl emulate`` in a process of its own; returns once it says it is serving."""
    sets = [arg for o in overrides for arg in ("--set", o)]
    proc = subprocess.Popen([*RTCTL, "emulate", str(config), "--set", f"driver.bus.port={port}", *sets],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    assert "emulating 2 CiA 402 drives" in line, line + proc.stderr.read()
    return proc


def _stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    return err


def test_the_paper_experiment_over_udp_multicast_between_two_processes():
    port = udp_port()
    proc = _emulate(CAN_UDP, port)
    try:
        cfg = runner.with_overrides(load_run(CAN_UDP, [f"driver.bus.port={port}"]), 2.0)
        parts = runner.build(cfg)
        summary = runner.execute(parts, log=lambda message: None)
    finally:
        err = _stop(proc)
    assert summary["faults"] == [], summary["faults"]
    assert parts.driver.counters["own"] > 0                       # udp_multicast echoes our frames: ignored
    np.testing.assert_allclose(rms(summary), rms(direct_run(duration=2.0)), rtol=QUANTIZATION_RTOL)
    assert "emulator stopped after" in err


def test_rtctl_run_against_rtctl_emulate_with_no_other_arguments(tmp_path):
    """The ready-made pair, each as the user starts it (here only shortened and on a port of its own)."""
    port = udp_port()
    proc = _emulate(CAN_UDP, port)
    try:
        run = subprocess.run([*RTCTL, "run", str(CAN_UDP), "--duration", "0.5",
                              "--set", f"driver.bus.port={port}"], cwd=REPO, capture_output=True, text=True,
                             timeout=120)
    finally:
        _stop(proc)
    assert run.returncode == 0, run.stderr
    assert "can_servo backend" in run.stdout


# ====================================================================== faults end in the safe stop
FAULTS = [
    # (emulator fault, what the fault says, ticks after the injection at most; None: wall-clock time-outs)
    ("{kind: drop_tpdo, joint: 2, at: 0.25}", "TPDO1/2 of node 2 (joint 2) missing or late", 1),
    ("{kind: delay_tpdo, joint: 1, at: 0.25, delay: 0.3}", "of node 1 (joint 1) missing or late", 1),
    ("{kind: emcy, joint: 1, at: 0.25, code: 0x2310}", "EMCY from node 1 (joint 1): EMCY code 0x2310", 2),
    ("{kind: fault, joint: 2, at: 0.25, code: 0}", "statusword fault: node 2 (joint 2) statusword 0x0218", 1),
    ("{kind: leave_operational, joint: 2, at: 0.25}", "node 2 (joint 2) left Operational", 2),
    ("{kind: bus_off, joint: 1, at: 0.25}", "CAN bus-off", 2),
    ("{kind: stop_heartbeat, joint: 2, at: 0.05}", "heartbeat of node 2 (joint 2) lost", None),
]


@pytest.mark.parametrize("fault, reason, within", FAULTS, ids=[f[0].split(",")[0][7:] for f in FAULTS])
def test_an_injected_fault_ends_in_the_safe_stop(fault, reason, within):
    duration = 20.0 if within is None else 1.0
    heartbeat = ["driver.heartbeat_timeout=0.2"] if within is None else []     # else the config's 1 s
    summary, driver, emulator = can_run(f"emulator.faults=[{fault}]", *heartbeat, duration=duration)
    assert len(summary["faults"]) == 1, summary
    f = summary["faults"][0]
    assert f["reason"] == "driver_fault" and reason in f["detail"], f["detail"]
    assert summary["ticks"] == f["tick"] + 1                                  # STO in the faulting tick
    if within is not None:
        # the emulator's clock counts the few SYNCs of the enable phase too, so the tick comes no later
        assert f["tick"] <= round(0.25 / T) + within
    else:
        assert summary["ticks"] < round(duration / T)
    assert_safe_stop(driver, emulator)


def test_a_fault_commanded_to_the_emulate_process_ends_the_run_over_udp_multicast():
    """The fault goes from this process to ``rtctl emulate`` as SDO downloads (0x2001, 0x2000)."""
    port = udp_port()
    proc = _emulate(CAN_UDP, port)
    try:
        cfg = runner.with_overrides(load_run(CAN_UDP, [f"driver.bus.port={port}"]), 20.0)
        parts = runner.build(cfg)
        original = parts.trajectory.evaluate

        def inject_at_tick_100(k, out):
            if k == 100:
                inject_over_can(parts.driver.bus, 2, "fault")
            original(k, out)
        parts.trajectory.evaluate = inject_at_tick_100
        summary = runner.execute(parts, log=lambda message: None)
    finally:
        _stop(proc)
    f = summary["faults"][0]
    assert "node 2 (joint 2)" in f["detail"] and ("EMCY" in f["detail"] or "statusword fault" in f["detail"])
    assert summary["ticks"] < round(20.0 / T)
    assert parts.driver.events[-1].startswith("safe stop")


def test_a_drive_faults_on_its_own_when_the_master_falls_silent():
    """Its EMCY 0x8130 is a communication warning; the fault is its statusword, which names the EMCY."""
    sets = [f"driver.bus.channel={channel()}", "driver.drive_heartbeat_timeout_ms=50"]
    cfg = load_run(CAN_VIRTUAL, sets)
    emulator = build_emulator(CAN_VIRTUAL, sets).start()
    driver = CanServo(cfg.robot, T, cfg.driver.params)
    try:
        driver.open()
        driver.enable()
        assert wait_for(lambda: all(d.state == co.FAULT for d in emulator.drives))     # no heartbeat: 50 ms
        assert all(d.get(co.ERROR_CODE) == co.EMCY_HEARTBEAT and d.joint_torque() == 0.0 for d in emulator.drives)
        driver.read(Measurement(driver.n_joints))
        assert driver.fault.startswith("statusword fault: node 1 (joint 1)") and "last EMCY 0x8130" in driver.fault
        assert driver.counters["emcy_0x8130"] >= 1
    finally:
        driver.close()
        emulator.stop()


# ====================================================================== bus-off and back
@contextlib.contextmanager
def back_from_bus_off(*overrides):
    """can_virtual.yaml's drives, node 1 gone bus-off under a running master and back (the emulator's
    default time off the bus), the master cycling meanwhile until it has heard the drive's EMCY 0x8140,
    then closed: yields (that master, the emulator still serving, the run's ``--set``s)."""
    sets = [f"driver.bus.channel={channel()}", *overrides]
    cfg = load_run(CAN_VIRTUAL, sets)
    emulator = build_emulator(CAN_VIRTUAL, sets).start()
    first = CanServo(cfg.robot, T, cfg.driver.params)
    try:
        first.open()
        first.enable()
        emulator.inject("bus_off", joint=1)
        meas, deadline = Measurement(first.n_joints), time.monotonic() + 30.0
        while not first.counters["emcy_0x8140"] and time.monotonic() < deadline:
            first.read(meas)
            first.write(np.zeros(first.n_joints))
        first.close()
        yield first, emulator, sets
    finally:
        first.close()
        emulator.stop()


def a_new_master(sets, *overrides) -> CanServo:
    cfg = load_run(CAN_VIRTUAL, [*sets, *overrides])
    return CanServo(cfg.robot, T, cfg.driver.params)


def test_a_master_keeps_the_bus_off_it_latched_first_when_the_drive_comes_back():
    with back_from_bus_off() as (first, emulator, _):
        assert first.fault.startswith("CAN bus-off")
        assert any(e.startswith("EMCY from node 1 (joint 1): EMCY code 0x8140") and e.endswith(": warn")
                   for e in first.events)
        assert emulator.drives[0].state == co.FAULT and emulator.drives[0].node not in emulator._silent


def test_a_drive_back_from_bus_off_is_in_fault_and_not_enabled_without_fault_reset():
    with back_from_bus_off() as (_, emulator, sets):
        driver = a_new_master(sets)
        try:
            driver.open()
            with pytest.raises(DriverError, match=r"node 1 \(joint 1\) is in Fault; set driver.fault_reset: true"):
                driver.enable()
        finally:
            driver.close()


def test_a_new_set_up_with_fault_reset_brings_a_drive_back_from_bus_off_up_again():
    """What a restart of the daemon does (a new process: NMT, SDO set-up, enable), with no new drives."""
    with back_from_bus_off() as (_, emulator, sets):
        driver = a_new_master(sets, "driver.fault_reset=true")
        try:
            driver.open()
            driver.enable()
            meas = Measurement(driver.n_joints)
            driver.read(meas)
            assert driver.fault is None and driver._complete()
            assert [d.state for d in emulator.drives] == [co.OPERATION_ENABLED] * 2
            assert "fault reset" in emulator.drives[0].events
        finally:
            driver.close()


# ====================================================================== frames that do not fit
@pytest.fixture(scope="module")
def idle_driver(arm_a):
    cfg = load_run(CAN_VIRTUAL, [f"driver.bus.channel={channel()}"])
    driver = CanServo(cfg.robot, T, cfg.driver.params)
    for i, limit in enumerate(cfg.robot.torque_limits()):        # as set-up finds emulated drives
        driver._take_limits(i, DriveLimits(rated=float(limit), max_permille=1000, torque_limit=float(limit)))
    return driver


def test_a_tpdo_shorter_than_its_mapping_is_counted_reported_and_not_taken(idle_driver):
    d = idle_driver
    d._got, before = 0, d.counters["tpdo_short"]
    d._dispatch(can.Message(arbitration_id=0x181, data=bytes(4), is_extended_id=False), late=False)
    assert d.counters["tpdo_short"] == before + 1 and d._got == 0
    assert "TPDO1 of node 1 (joint 1): 4 bytes, its mapping needs 6" in d.events


def test_a_tpdo_padded_beyond_its_mapping_is_taken_from_its_mapped_bytes(idle_driver):
    d = idle_driver
    d._got = 0
    d._dispatch(can.Message(arbitration_id=0x282, data=co.tpdo2(2, -4000, 300)[1] + b"\xAA\xBB",
                            is_extended_id=False), late=False)
    assert d._got == 1 << 3 and d.torque_actual[1] == pytest.approx(300 * 15.0 / 1000)


def test_a_frame_from_a_node_we_do_not_drive_is_counted_as_unexpected(idle_driver):
    before = idle_driver.counters["unexpected"]
    idle_driver._dispatch(can.Message(arbitration_id=0x185, data=bytes(6), is_extended_id=False), late=False)
    idle_driver._dispatch(can.Message(arbitration_id=0x123, data=bytes(2), is_extended_id=False), late=False)
    assert idle_driver.counters["unexpected"] == before + 2


def test_a_late_tpdo_is_counted_and_not_taken(idle_driver):
    d = idle_driver
    d._got = 0
    d._dispatch(can.Message(arbitration_id=0x181, data=bytes(6), is_extended_id=False), late=True)
    assert d.counters["tpdo_late"] >= 1 and d._got == 0


@settings(max_examples=300, deadline=None)
@given(can_id=st.integers(0, 0x7FF), data=st.binary(max_size=8), late=st.booleans(),
       error=st.booleans(), remote=st.booleans())
# frames random ids seldom hit: each drive's TPDOs (in time, late, short), heartbeats, EMCYs, error frames
@example(can_id=0x181, data=co.tpdo1(1, 0x0237, -12345)[1], late=False, error=False, remote=False)
@example(can_id=0x282, data=co.tpdo2(2, -4000, -250)[1], late=False, error=False, remote=False)
@example(can_id=0x182, data=co.tpdo1(2, 0x0218, 7)[1], late=True, error=False, remote=False)
@example(can_id=0x281, data=bytes(5), late=False, error=False, remote=False)
@example(can_id=0x181, data=co.tpdo1(1, 0x0237, 5)[1] + bytes(2), late=False, error=False, remote=False)
@example(can_id=0x082, data=co.emcy(2, co.EMCY_ERROR_PASSIVE)[1], late=False, error=False, remote=False)
@example(can_id=0x181, data=bytes(6), late=False, error=False, remote=True)
@example(can_id=0x701, data=bytes((co.OPERATIONAL,)), late=False, error=False, remote=False)
@example(can_id=0x702, data=bytes((0x33,)), late=False, error=False, remote=False)
@example(can_id=0x081, data=co.emcy(1, co.EMCY_OVERCURRENT)[1], late=False, error=False, remote=False)
@example(can_id=0x082, data=co.emcy(2, co.EMCY_NO_ERROR)[1], late=True, error=False, remote=False)
@example(can_id=0x085, data=co.emcy(5, co.EMCY_GENERIC)[1], late=False, error=False, remote=False)
@example(can_id=co.CAN_ERR_BUSOFF, data=bytes(8), late=False, error=True, remote=False)
@example(can_id=0x004, data=bytes(8), late=False, error=True, remote=False)
def test_any_frame_is_counted_used_or_a_fault_never_a_crash(idle_driver, can_id, data, late, error, remote):
    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_error_frame=error,
                      is_remote_frame=remote and not error)
    d = idle_driver
    d._got, d._fault, d._bus_errors = 0, None, 0    # the fixture serves every example: start each one clean
    counted_before, statusword, torque = d.counters.copy(), d.statusword.copy(), d.torque_actual.copy()
    idle_driver._dispatch(msg, late=late)
    counted = d.counters - counted_before
    fn, node = co.function_of(can_id)
    joint = d.nodes.index(node) if node in d.nodes and not (error or remote) else None
    taken = joint is not None and fn in ("tpdo1", "tpdo2") and len(data) >= 6 and not late   # padding is fine
    heartbeat = joint is not None and fn == "heartbeat" and len(data) == 1 and data[0] & 0x7F in co.NMT_STATE_NAMES
    emcy = joint is not None and fn == "emcy" and len(data) == 8
    code = int.from_bytes(data[:2], "little") if emcy else None
    # counted in exactly one counter, once; or used: a TPDO in time, a drive's heartbeat (its time noted);
    # an EMCY of ours in two: all EMCYs and its code's
    if emcy:
        assert counted == {"emcy": 1, f"emcy_0x{code:04X}": 1}, (msg, counted)
    else:
        assert sum(counted.values()) == (0 if taken or heartbeat else 1), (msg, counted)
    assert (d._got != 0) == taken, (msg, d._got)
    if taken and fn == "tpdo1":
        assert d._got == 1 << 2 * joint and d.statusword[joint] == int.from_bytes(data[:2], "little")
        np.testing.assert_array_equal(d.torque_actual, torque)
    elif taken:
        assert d._got == 1 << 2 * joint + 1 and d.statusword.tolist() == statusword.tolist()
        permille = int.from_bytes(data[4:6], "little", signed=True)
        assert d.torque_actual[joint] == pytest.approx(d.scales[joint].sign * permille * d.rated[joint] / 1000.0)
    else:                                            # nothing else touches what the drives reported
        assert d.statusword.tolist() == statusword.tolist()
        np.testing.assert_array_equal(d.torque_actual, torque)
    # a fault: a bus-off error frame, or an EMCY of a drive of ours whose class faults; nothing else
    emcy_error = emcy and co.emcy_action(code) == co.EMCY_FAULT
    bus_off = error and bool(can_id & co.CAN_ERR_BUSOFF)
    one_error_faults = error and d.options.bus_error_limit <= 1
    assert (d.fault is not None) == (emcy_error or bus_off or one_error_faults), (msg, d.fault)


def test_the_drives_own_torque_statusword_and_emcy_are_recorded(tmp_path):
    path = tmp_path / "can.mcap"
    can_run(f"telemetry.path={path}", duration=0.25)
    rec = open_recording(path)
    assert rec.topics["/rtctl/drive"] == ["t", "tau1_drive", "statusword1", "emcy1", "tau2_drive", "statusword2",
                                          "emcy2"]
    for j in (1, 2):
        assert np.all((rec.column(f"statusword{j}").astype(int) & 0x6F) == 0x27)     # operation enabled
        assert np.all(rec.column(f"emcy{j}") == 0.0)                                  # no EMCY came
        # the torque a drive reports by TPDO2 at a SYNC is the one it was commanded a tick before
        np.testing.assert_array_equal(rec.column(f"tau{j}_drive")[1:], rec.column(f"tau{j}")[:-1])
