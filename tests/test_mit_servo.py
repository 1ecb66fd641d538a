"""The mit_servo backend against the MIT-protocol emulator on a `virtual` bus (emulator in a thread).

Runs on the simulated clock: the loop does not wait for real time, the
emulator steps the arm once per command set.  Deadlines are generous (VM
stalls); no test asserts a timing.
"""
from __future__ import annotations

import itertools
import json
import math
import os
import time
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rtctl.drivers import driver_class
from rtctl.drivers.base import Measurement
from rtctl.drivers.can.mit import codec as mit
from rtctl.drivers.can.mit.master import MitServo
from rtctl.emulators.mit import MitEmulator
from rtctl.model.errors import ConfigError, DriverError
from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.tools.emulate import build_emulator

from support import RTCTL, wait_for

REPO = Path(__file__).resolve().parents[1]
MIT_VIRTUAL = REPO / "config" / "mit_virtual.yaml"
DEFAULT = REPO / "config" / "default.yaml"
T = 0.0025
_unique = itertools.count()


def channel() -> str:
    return f"mit_servo_test_{os.getpid()}_{next(_unique)}"


def mit_run(*overrides, duration: float = 1.0, before=None):
    """The paper's run through the MIT protocol on a virtual bus of its own.
    Returns (summary, driver, emulator, parts); the emulator's ``trace`` holds the exact q per step."""
    sets = [f"driver.bus.channel={channel()}", f"loop.duration={duration}", *overrides]
    cfg = load_run(MIT_VIRTUAL, sets)
    parts = runner.build(cfg)
    emulator = build_emulator(MIT_VIRTUAL, sets)
    emulator.trace = []
    emulator.start()
    try:
        if before:
            before(emulator)
        summary = runner.execute(parts, log=lambda message: None)
        wait_for(lambda: not any(m.motor_mode for m in emulator.motors))
    finally:
        emulator.stop()
    return summary, parts.driver, emulator, parts


def direct_run(duration: float) -> dict:
    cfg = runner.with_overrides(load_run(DEFAULT, []), duration)
    return runner.execute(runner.build(cfg), log=lambda message: None)


def true_rms(emulator: MitEmulator, parts, ticks: int) -> np.ndarray:
    """rms of the exact joint angle against the reference over the run's ticks (trace[k] = q at tick k)."""
    ref = np.zeros((parts.driver.n_joints, 8))
    err = []
    for k in range(ticks):
        parts.trajectory.evaluate(k, ref)
        err.append(emulator.trace[k] - ref[:, 0])
    return np.sqrt(np.mean(np.square(err), axis=0))


def rms(summary) -> np.ndarray:
    return np.array([j["rms"] for j in summary["joints"]])


def assert_safe_stop(driver: MitServo, emulator: MitEmulator) -> None:
    """Zero torque, then exit motor mode, as the last two frames each motor received."""
    assert driver.events[-1].startswith("safe stop") and driver.state == "closed"
    assert np.all(driver.applied == 0.0)
    for m in emulator.motors:
        last, exit_ = list(m.received)[-2:]
        assert last[0] == "command" and exit_ == ("exit",), list(m.received)[-3:]
        command = last[1]
        assert command.kp == 0.0 and command.kd == 0.0
        assert abs(command.t) < mit.quantum(2 * m.ranges.t_max, 12)   # 0 Nm, truncated to 12 bits
        assert not m.motor_mode and m.torque == 0.0


# ====================================================================== set-up
def test_the_registry_knows_mit_servo():
    assert driver_class("mit_servo") is MitServo


def test_motor_lists_that_do_not_fit_the_robot_are_config_errors():
    with pytest.raises(ConfigError, match="driver.motors: give 2 distinct motor ids"):
        runner.build(load_run(MIT_VIRTUAL, ["driver.motors=[1, 1]"]))
    with pytest.raises(ConfigError, match="driver.p_max: 3 values for 2 joints"):
        runner.build(load_run(MIT_VIRTUAL, ["driver.p_max=[1, 2, 3]"]))
    with pytest.raises(ConfigError, match="driver.master_id"):
        runner.build(load_run(MIT_VIRTUAL, ["driver.master_id=2"]))


def test_a_bus_python_can_cannot_open_is_a_driver_error_naming_it():
    parts = runner.build(load_run(MIT_VIRTUAL, ["driver.bus.interface=no_such_interface"]))
    with pytest.raises(DriverError, match="cannot open the CAN bus .*no_such_interface"):
        parts.driver.open()


def test_open_fails_with_a_driver_error_when_no_motor_answers():
    cfg = load_run(MIT_VIRTUAL, [f"driver.bus.channel={channel()}", "driver.open_timeout=0.2",
                                 "driver.reply_deadline=0.02"])
    driver = MitServo(cfg.robot, T, cfg.driver.params)
    with pytest.raises(DriverError, match=r"motor\(s\) \[1, 2\] do not answer enter motor mode"):
        driver.open()
    assert driver.state == "closed" and driver.bus is None


def test_open_enters_motor_mode_and_its_replies_are_the_first_measurement():
    sets = [f"driver.bus.channel={channel()}", "emulator.initial_q=[0.5, -1.0]"]
    cfg = load_run(MIT_VIRTUAL, sets)
    with build_emulator(MIT_VIRTUAL, sets) as emulator:
        driver = MitServo(cfg.robot, T, cfg.driver.params)
        with driver:
            assert all(m.motor_mode for m in emulator.motors)
            assert [m.received[-1] for m in emulator.motors] == [("enter",), ("enter",)]
            meas = Measurement(2)
            driver.read(meas)
            np.testing.assert_allclose(meas.q, [0.5, -1.0], atol=mit.quantum(8.0, 16))
            assert emulator.steps == 0                           # reading the first state steps nothing
            driver.enable()
            driver.write(np.array([10.0, -1.0]))
            driver.read(meas)
            assert emulator.steps == 1
            np.testing.assert_allclose(driver.torque_actual, [10.0, -1.0], atol=mit.quantum(300.0, 12))
        assert wait_for(lambda: not any(m.motor_mode for m in emulator.motors))   # close exits motor mode
    assert driver.counters["malformed"] == 0


def test_replies_in_before_the_read_count_though_their_deadline_passed_while_the_loop_waited():
    """On the real-time clock a tick's read comes a period after the last write, past any reply_deadline
    below the period (the default 2 ms among them): the replies already in are that tick's reading."""
    sets = [f"driver.bus.channel={channel()}", "driver.reply_deadline=0.0005", "driver.miss_limit=1"]
    cfg = load_run(MIT_VIRTUAL, sets)
    with build_emulator(MIT_VIRTUAL, sets) as emulator:
        driver = MitServo(cfg.robot, T, cfg.driver.params)
        with driver:
            meas = Measurement(2)
            driver.read(meas)
            driver.enable()
            for k in range(1, 6):
                driver.write(np.array([1.0, -0.5]))
                wait_for(lambda: emulator.steps == k and emulator.counters["sent"] == 2 + 2 * k)   # replies sent
                time.sleep(T)                            # the rest of the period: the deadline has passed
                driver.read(meas)
                assert driver.fault is None
            assert driver.counters["reply_missed"] == 0 and emulator.steps == 5


# ====================================================================== tracking
def test_the_paper_experiment_through_mit_tracks_close_to_the_direct_backend():
    """2 s of the paper's run.  The tolerance is one position quantum per joint: the reply's 16-bit
    position over +-p_max (config: 1.5 and 4.0 rad -> 46 and 122 urad) is the coarsest resolution on
    the path, coarser than arm A's encoders (6 and 10 urad) and of the size of the shoulder's direct
    rms error (22 urad); DNBS then acts on a staircase of that step.  The 12-bit torque (0.073 and
    0.0073 Nm per code) barely matters: ten times coarser changes the rms by under 1 %.  The bus adds
    no tick of delay (the reply to tick k's command is the state at tick k + 1, as on the direct
    backend).  Measured (2 s, ``python -m rtctl.emulators.mit``): rms 28.2 / 437.5 urad against
    21.5 / 435.9 direct; exact-angle rms 44.8 / 481.9 against 23.6 / 439.2."""
    through, driver, emulator, parts = mit_run(duration=2.0)
    direct = direct_run(2.0)
    assert through["faults"] == [] and direct["faults"] == []
    assert driver.counters["malformed"] == driver.counters["reply_missed"] == 0
    quantum = np.array([mit.quantum(2 * r.p_max, 16) for r in driver.ranges])
    exact = true_rms(emulator, parts, through["ticks"])
    direct_exact = np.array([j["rms_true"] for j in direct["joints"]])
    assert np.all(np.abs(rms(through) - rms(direct)) <= quantum), (rms(through), rms(direct))
    assert np.all(np.abs(exact - direct_exact) <= quantum), (exact, direct_exact)
    assert emulator.runs == 1                                    # the safe stop at the end reset the arm


def test_an_ak80_9s_position_range_tracks_the_shoulder_far_worse():
    """The same 1 s with an AK80-9's ranges (p 12.5 rad: 381 urad per code): the shoulder's exact error
    grows several times over; the position resolution is what sets the tracking here."""
    fine, _, emu_fine, parts_fine = mit_run(duration=1.0)
    coarse, _, emu_coarse, parts_coarse = mit_run("driver.p_max=[12.5]", "driver.v_max=[50.0]", duration=1.0)
    assert fine["faults"] == [] and coarse["faults"] == []
    e_fine = true_rms(emu_fine, parts_fine, fine["ticks"])
    e_coarse = true_rms(emu_coarse, parts_coarse, coarse["ticks"])
    assert e_coarse[0] > 3 * e_fine[0], (e_coarse, e_fine)


def test_direction_and_zero_offset_map_motor_positions_to_joint_angles():
    """A shoulder motor mounted the other way round with its zero 0.3 rad off: the same run, within the
    position quantum (the 16-bit grid falls elsewhere on the joint)."""
    plain, _, _, _ = mit_run(duration=0.5)
    mounted, driver, emulator, _ = mit_run("driver.direction=[-1, 1]", "driver.zero_offset=[0.3, 0.0]",
                                           duration=0.5)
    assert mounted["faults"] == []
    quantum = np.array([mit.quantum(2 * r.p_max, 16) for r in driver.ranges])
    assert np.all(np.abs(rms(mounted) - rms(plain)) <= quantum), (rms(mounted), rms(plain))
    # the shoulder's last command, as its motor decoded it, has the opposite sign of the joint torque
    commands = [c for kind, *c in emulator.motors[0].received if kind == "command"]
    assert commands[-3][0].t < 0.0                 # arm A's shoulder needs positive torque against gravity


# ====================================================================== faults
def test_the_motors_received_every_frame_the_master_sent_counted_per_kind():
    """What a soak's invariant frames checks (docs/soak.md): the master's sent_* in the run's summary and the
    emulator's received_* by the same names (a special frame by its payload), equal once motor mode is off."""
    summary, _, emulator, _ = mit_run(duration=0.2)
    sent = {k[5:]: n for k, n in summary["driver_counters"].items() if k.startswith("sent_")}
    assert set(sent) == {"enter", "command", "exit"}       # enter repeated until a motor answers: >= 1 each
    assert {k[9:]: n for k, n in emulator.counters.items() if k.startswith("received_")} == sent


def test_a_silent_motor_faults_and_the_safe_stop_sends_zero_torque_then_exit():
    summary, driver, emulator, _ = mit_run("driver.reply_deadline=0.15", "driver.miss_limit=3",
                                           "emulator.faults=[{kind: stop_replying, joint: 2, at: 0.1}]",
                                           duration=0.5)
    assert len(summary["faults"]) == 1, summary
    f = summary["faults"][0]
    assert f["reason"] == "driver_fault" and f["detail"].startswith("reply of motor 2 (joint 2) missing or late")
    assert summary["ticks"] == f["tick"] + 1                      # STO in the third tick without a reply
    assert 42 <= f["tick"] <= 44                                  # silent from the reply to tick 40's command
    assert driver.counters["reply_missed"] == 3 and "for 3 tick(s)" in driver.fault
    assert_safe_stop(driver, emulator)


def test_garbage_replies_are_counted_not_raised():
    """Two ticks of 3-byte replies from motor 1: malformed, counted; fewer misses than the driver's
    limit and than the stale-measurement watchdog's 3 ticks (a tick without every reply keeps the
    last measurement and its stamp), so the run goes on."""
    summary, driver, emulator, _ = mit_run("driver.reply_deadline=0.15", "driver.miss_limit=5",
                                           "emulator.faults=[{kind: garbage_reply, joint: 1, at: 0.1, "
                                           "duration: 0.005}]", duration=0.3)
    assert summary["faults"] == [], summary["faults"]
    assert summary["ticks"] == round(0.3 / T)
    assert emulator.counters["garbage_sent"] == 2
    assert driver.counters["malformed"] == 2 and driver.counters["reply_missed"] == 2
    assert "payload of 3 bytes, expected 6" in driver.last_malformed
    assert_safe_stop(driver, emulator)


def test_a_reply_from_an_unknown_motor_id_latches_a_fault():
    cfg = load_run(MIT_VIRTUAL, [f"driver.bus.channel={channel()}"])
    driver = MitServo(cfg.robot, T, cfg.driver.params)
    driver.bus = can.Bus(interface="virtual", channel=channel())
    driver._dispatch(can.Message(arbitration_id=0, data=mit.pack_reply(0, 9, 0, 0, 0, mit.AK80_9)[1],
                                 is_extended_id=False), late=False)
    assert driver.fault.startswith("reply from unknown motor id 9") and driver.counters["unknown_motor"] == 1
    driver.bus.shutdown()


_OFFLINE: list = []


def _offline_driver() -> MitServo:
    if not _OFFLINE:
        cfg = load_run(MIT_VIRTUAL, ["driver.bus.channel=unused"])
        _OFFLINE.append(MitServo(cfg.robot, T, cfg.driver.params))
    return _OFFLINE[0]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans(), st.booleans())
def test_any_received_frame_is_counted_or_used_never_raised(can_id, data, extended, late):
    driver = _offline_driver()
    driver.counters.clear()
    driver._fault = None
    driver._got = [False, False]
    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=extended)
    driver._dispatch(msg, late=late)
    counted = sum(driver.counters.values())
    assert counted == 1 or any(driver._got)
    if driver.fault is not None:
        assert driver.fault.startswith("reply from unknown motor id")


# ====================================================================== the emulator alone
def _emulator_and_bus():
    sets = [f"driver.bus.channel={channel()}", "emulator.command_timeout=0.05"]
    cfg = load_run(MIT_VIRTUAL, sets)
    emulator = build_emulator(MIT_VIRTUAL, sets).start()
    bus = can.Bus(interface="virtual", channel=cfg.driver.params.bus["channel"])
    return emulator, bus


def _send(bus, frame):
    bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))


def test_the_emulator_clamps_torque_to_t_max_and_zeroes_it_when_commands_stop():
    emulator, bus = _emulator_and_bus()
    try:
        shoulder = emulator.motors[0]
        for m in emulator.motors:
            _send(bus, mit.special(m.id, "enter"))
        assert wait_for(lambda: all(m.motor_mode for m in emulator.motors))
        # a position command far away with the highest gain asks for far more than t_max
        _send(bus, mit.pack_command(1, mit.Command(1.4, 0.0, 500.0, 0.0, 0.0), shoulder.ranges))
        _send(bus, mit.torque_command(2, 0.0, emulator.motors[1].ranges))
        assert wait_for(lambda: emulator.steps == 1)
        assert shoulder.torque == shoulder.ranges.t_max == 150.0
        assert wait_for(lambda: shoulder.torque == 0.0, timeout=2.0)   # no commands for 50 ms
        assert emulator.counters["command_timeout"] >= 1
        replies = []
        while (msg := bus.recv(0.1)) is not None:
            replies.append(msg)
        assert {m.data[0] for m in replies} == {1, 2} and all(m.arbitration_id == 0 for m in replies)
    finally:
        bus.shutdown()
        emulator.stop()


def test_the_emulator_counts_malformed_commands_and_ignores_motors_not_in_motor_mode():
    emulator, bus = _emulator_and_bus()
    try:
        _send(bus, (1, bytes(5)))
        _send(bus, mit.torque_command(2, 1.0, emulator.motors[1].ranges))
        _send(bus, mit.special(1, "zero"))
        assert wait_for(lambda: emulator.counters["zero"] == 1)
        assert emulator.counters["malformed"] == 1 and emulator.counters["not_in_motor_mode"] == 1
        assert emulator.steps == 0 and math.isclose(emulator.motors[0].p, 0.0)
    finally:
        bus.shutdown()
        emulator.stop()


# ====================================================================== rtctl emulate, two processes
def test_rtctl_emulate_serves_a_mit_run_file_over_udp_multicast():
    import signal
    import subprocess
    port = 53000 + (os.getpid() * 7 + next(_unique)) % 9000
    bus = ["driver.bus.interface=udp_multicast", "driver.bus.channel=ff01::7279:6374:6d", f"driver.bus.port={port}"]
    sets = [arg for o in bus for arg in ("--set", o)]
    proc = subprocess.Popen([*RTCTL, "emulate", str(MIT_VIRTUAL), *sets], cwd=REPO,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        assert "emulating 2 MIT-protocol motors (ids 1, 2) on udp_multicast" in line, line + proc.stderr.read()
        cfg = load_run(MIT_VIRTUAL, [*bus, "loop.duration=0.5"])
        parts = runner.build(cfg)
        summary = runner.execute(parts, log=lambda message: None)
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert summary["faults"] == [], summary["faults"]
    assert parts.driver.counters["own"] > 0                      # udp_multicast echoes our commands: ignored
    assert "emulator stopped after" in err


def test_the_figures_helper_runs_the_same_direct_run_as_the_direct_config(tmp_path):
    """benchmarks/mit_tracking.py, run as a user runs it, against the installed rtctl."""
    import subprocess
    import sys
    out = tmp_path / "figures.json"
    done = subprocess.run([sys.executable, str(REPO / "benchmarks" / "mit_tracking.py"), str(MIT_VIRTUAL), "0.25",
                           "--json", str(out)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    figures = json.loads(out.read_text())
    assert figures["faults"] == []
    np.testing.assert_array_equal(figures["direct_rms"], rms(direct_run(0.25)))
    assert len(figures["mit_rms_exact"]) == 2
