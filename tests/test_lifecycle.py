"""The loop's lifecycle (rtctl/runtime/loop.py, its module docstring): every edge of its state machine, the
controlled stop (SS1) under feedback on both plants, the approach, the operator's commands through the
mailbox, and the plausibility checks of each joint's measurement.

Each test drives a real loop of the paper's experiment (config/default.yaml, the simulated plant) one tick
at a time on the simulated clock, as Loop.run would (without its telemetry and deadlines), and acts between
ticks: a stop request, a command posted to the mailbox, a drive that starts to misbehave.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl.model.trajectory import REF_AHEAD, REF_DQ, REF_Q, REF_WIDTH, SetpointTrajectory, Trajectory, build_trajectory
from rtctl.runtime import mailbox as mb
from rtctl.runtime import runner
from rtctl.runtime.clock import SimulatedClock
from rtctl.runtime.config import load_run
from rtctl.runtime.loop import Loop, lifecycle
from rtctl.runtime.motion import Motion, motion_limits
from rtctl.runtime.states import APPROACH, FAULT, HOLD, RUN, STATE_NAMES, STOPPED, STOPPING
from rtctl.runtime.stats import TrackingStats

from test_motion_profiles import MovingStart, T, assert_continuous

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "default.yaml"
MID_RUN = 400                 # tick of 1 s into the paper's trajectory: joint 2 at 3.6 rad/s
OFF = "driver.initial_q=[0.5, -0.5]"      # the arm 0.5 rad off the trajectory's start (0, 0), per joint
REST_SPEED = 0.01             # rad/s: at rest (safe_stop.rest_speed's default)
LIMITS = ("robot.links.0.dq_max=8.0", "robot.links.1.dq_max=8.0")   # twice the paper's top speed


class Rig:
    """One loop of config/default.yaml with ``overrides``, its drives enabled, ticked by :meth:`tick`.

    ``wait``: the loop has someone to command it (a command socket), so it waits in STOPPED and FAULT;
    ``plant``: a function of the plant class that returns the class to use instead (a misbehaving drive).
    Every tick appends its state, reference, measurement, the driver's command and whether the drives
    are enabled to the lists of :meth:`record`.
    """

    def __init__(self, *overrides: str, wait: bool = True, plant=None):
        self.cfg = cfg = load_run(DEFAULT, ["loop.duration=60", *overrides])
        parts = runner.build(cfg)
        self.period = period = cfg.loop.period
        self.trajectory = parts.trajectory
        self.driver = parts.driver if plant is None else \
            plant(type(parts.driver))(cfg.robot, period, cfg.driver.params)
        self.motion = Motion(parts.trajectory, period, *motion_limits(cfg.motion, cfg.robot))
        self.stats = TrackingStats(self.driver.torque_limit, period, parts.n_ticks)
        self.loop = Loop(self.driver, parts.controller, self.motion, parts.watchdogs, SimulatedClock(period),
                         self.stats, life=lifecycle(cfg, period, wait=wait))
        self.mailbox = self.loop.mailbox
        parts.controller.warmup()
        self.loop.warmup()
        self.driver.open()
        self.driver.enable()
        self.k = 0
        self.states, self.refs, self.dq, self.dq_true, self.q_true, self.command, self.enabled = ([] for _ in range(7))

    def close(self) -> None:
        self.driver.close()

    # -- ticking -------------------------------------------------------------------------------
    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            assert not self.loop.finished, "the run is over"
            self.loop.tick(self.k)
            self.loop.ticks += 1
            self.k += 1
            self.record()

    def record(self) -> None:
        loop, d = self.loop, self.driver
        self.states.append(loop.state)
        self.refs.append(loop.ref.copy())
        self.dq.append(loop.meas.dq.copy())
        self.dq_true.append(loop.meas.dq_true.copy())
        self.q_true.append(loop.meas.q_true.copy())
        self.command.append(d.command.copy())
        self.enabled.append(d.state == "enabled")

    def until(self, condition, limit: int = 4000) -> int:
        """Tick at least once, until ``condition()``; the ticks it took (at most ``limit``)."""
        for n in range(1, limit + 1):
            self.tick()
            if condition():
                return n
        raise AssertionError(f"not reached within {limit} ticks; state {STATE_NAMES[self.loop.state]}, "
                             f"fault {self.loop.fault}")

    def until_state(self, state: int, limit: int = 4000) -> int:
        return self.until(lambda: self.loop.state == state, limit)

    def until_not(self, state: int, limit: int = 4000) -> int:
        return self.until(lambda: self.loop.state != state, limit)

    # -- acting --------------------------------------------------------------------------------
    def send(self, kind: int, pose=None, trajectory=None) -> int:
        """Post an operator's command, run the tick that takes it; the loop's answer (mailbox.code)."""
        number = self.mailbox.post(kind, pose, trajectory)
        assert number is not None
        self.tick()
        assert self.mailbox.answered(number)
        return self.mailbox.code

    def assert_continuous(self, refs) -> None:
        """No step in the references ``refs`` (test_motion_profiles.assert_continuous) beyond what the
        profiles' acceleration and deceleration limits allow in one tick."""
        assert self.period == T
        assert_continuous(np.array(refs), np.maximum(self.motion.acceleration, self.motion.deceleration))

    def trajectory_at(self, k: int) -> np.ndarray:
        out = np.zeros((self.driver.n_joints, REF_WIDTH))
        self.trajectory.evaluate(k, out)
        return out


@pytest.fixture
def rig():
    """Makes Rigs (the arguments of :class:`Rig`); closes their drivers at the end of the test."""
    made = []

    def make(*overrides, **kwargs) -> Rig:
        made.append(Rig(*overrides, **kwargs))
        return made[-1]
    yield make
    for r in made:
        r.close()


def misbehaving(joint: int, from_tick: int, corrupt):
    """A function of a plant class: its subclass whose reading of ``joint`` (from 1) goes bad from
    ``from_tick`` on, as ``corrupt(driver, out, i)`` makes it; ``driver.broken = False`` heals it."""
    def subclass(plant):
        class MisbehavingDrive(plant):
            """Stands in for a misbehaving drive (a garbage TPDO, a drive that stops updating its sample,
            an encoder that reports NaN or a speed no joint can have): the real simulated plant, whose
            reading of one joint is corrupted after it is made."""
            broken = True

            def _read(self, out):
                super()._read(out)
                i = joint - 1
                if self.broken and self._tick - 1 >= from_tick:
                    corrupt(self, out, i)
                else:
                    self.last = (out.q[i], out.dq[i], out.stamp[i])
        return MisbehavingDrive
    return subclass


def jump(driver, out, i):
    out.q[i] = 6229.0                                   # the TPDO reading of the issue


def frozen(driver, out, i):
    out.q[i], out.dq[i], out.stamp[i] = driver.last     # the drive keeps sending its last sample


def nan(driver, out, i):
    out.q[i] = np.nan


def too_fast(driver, out, i):
    out.dq[i] = 12.0                                    # beyond dq_max 8 rad/s


def setpoint(q) -> Trajectory:
    """A trajectory as the command server hands it to the loop for ``play``: built and warmed up."""
    traj = build_trajectory(SetpointTrajectory(q=tuple(q)), 2, T)
    traj.warmup()
    return traj


# ====================================================================== starting
def test_start_run_off_the_trajectory_begins_with_an_approach(rig):
    r = rig(OFF)
    r.tick()
    assert r.loop.state == APPROACH
    assert r.driver.state == "enabled"


def test_the_approach_ends_in_run_with_the_trajectory_at_its_own_time_zero(rig):
    r = rig(OFF)
    r.until_state(RUN)
    np.testing.assert_array_equal(r.refs[-1], r.trajectory_at(0))
    assert set(r.states[:-1]) == {APPROACH}


def test_the_reference_is_continuous_from_the_measured_pose_through_the_approach_into_run(rig):
    r = rig(OFF)
    r.until_state(RUN)
    r.tick(50)
    refs = np.array(r.refs)
    assert np.abs(refs[0, :, REF_Q] - [0.5, -0.5]).max() < 1e-5        # tick 0: where the arm was
    r.assert_continuous(refs)


def test_the_look_ahead_column_is_the_reference_two_ticks_on_from_the_approach_into_run(rig):
    r = rig(OFF)
    r.until_state(RUN)
    r.tick(50)
    refs = np.array(r.refs)
    np.testing.assert_allclose(refs[:-2, :, REF_AHEAD], refs[2:, :, REF_Q], rtol=0, atol=1e-12)


def test_start_hold_holds_the_measured_pose(rig):
    r = rig(OFF, "motion.start=hold")
    r.tick()
    assert r.loop.state == HOLD
    np.testing.assert_array_equal(r.refs[0][:, REF_Q], r.loop.meas.q)
    assert np.all(r.refs[0][:, REF_DQ] == 0.0)
    r.tick(400)
    assert set(r.states) == {HOLD} and all(r.enabled)
    np.testing.assert_array_equal(r.refs[-1], r.refs[0])


def test_start_step_plays_the_trajectory_from_tick_0_wherever_the_arm_is(rig):
    r = rig(OFF, "motion.start=step")
    r.tick()
    assert r.loop.state == RUN
    np.testing.assert_array_equal(r.refs[0], r.trajectory_at(0))


def test_the_paper_experiment_runs_its_trajectory_from_tick_0_with_no_approach(rig):
    """The arm starts at rest on the trajectory's start: the approach is empty, and the reference of
    every tick is the trajectory's own, as before the lifecycle existed."""
    r = rig()
    r.tick(800)
    assert set(r.states) == {RUN}
    for k in range(800):
        np.testing.assert_array_equal(r.refs[k], r.trajectory_at(k))


# ====================================================================== the controlled stop (SS1)
def in_hold(rig) -> Rig:
    r = rig("motion.start=hold")
    r.tick(10)
    return r


def in_approach(rig) -> Rig:
    r = rig(OFF)
    r.tick(10)
    return r


def in_run(rig) -> Rig:
    r = rig()
    r.tick(MID_RUN)
    return r


@pytest.mark.parametrize("where", [in_hold, in_approach, in_run], ids=["hold", "approach", "run"])
def test_a_stop_request_begins_the_controlled_stop(rig, where):
    r = where(rig)
    r.loop.request_stop()
    r.tick()
    assert r.loop.state == STOPPING
    assert r.driver.state == "enabled"
    assert r.loop.stop.reason == "stop_requested" and r.loop.fault is None


def test_the_controlled_stop_ends_stopped_once_every_joint_is_at_rest(rig):
    r = in_run(rig)
    r.loop.request_stop()
    r.until_not(STOPPING)
    assert r.loop.state == STOPPED and r.loop.action == "ss1"
    rest = np.array(r.dq[-r.loop.life.rest_ticks:])
    assert np.abs(rest).max() < REST_SPEED
    assert r.driver.state == "opened"
    assert r.loop.finished                     # a stop asked for by a signal ends the run


def test_the_controlled_stop_ends_on_its_time_out_even_if_the_arm_still_moves(rig):
    r = rig("safe_stop.stop_timeout=0.01")      # 4 ticks
    r.tick(MID_RUN)
    r.loop.request_stop()
    r.tick(4)
    assert r.states[-2] == STOPPING
    assert r.loop.state == STOPPED and r.loop.action == "ss1_timeout"
    assert r.loop.stop_ticks == 4
    assert np.abs(r.dq_true[-1]).max() > REST_SPEED
    assert r.driver.state == "opened"


def test_a_second_stop_request_cuts_the_controlled_stop(rig):
    r = in_run(rig)
    r.loop.request_stop()
    r.tick(5)
    assert r.loop.state == STOPPING
    r.loop.request_stop()
    r.tick()
    assert r.loop.state == STOPPED and r.loop.action == "ss1_cut"
    assert r.driver.state == "opened" and np.all(r.driver.applied == 0.0)


def test_two_stop_requests_at_once_cut_the_torque_at_once(rig):
    r = in_run(rig)
    r.loop.request_stop()
    r.loop.request_stop()
    r.tick()
    assert r.loop.state == STOPPED and r.loop.action == "sto"
    assert r.driver.state == "opened"


def test_a_stop_request_before_the_first_command_cuts_the_torque_in_tick_0(rig):
    r = rig()
    r.loop.request_stop()
    r.tick()
    assert r.loop.state == STOPPED and r.loop.action == "sto"
    assert r.driver.state == "opened"


def test_a_stop_command_waits_in_stopped_for_the_next_command(rig):
    r = in_run(rig)
    assert r.send(mb.STOP) == mb.ACCEPTED
    r.until_not(STOPPING)
    assert r.loop.state == STOPPED and r.loop.action == "ss1"
    r.tick(100)
    assert not r.loop.finished and r.loop.state == STOPPED


def test_a_stop_signal_during_an_operator_s_stop_lets_it_come_to_rest_then_ends_the_run(rig):
    r = in_run(rig)
    assert r.send(mb.STOP) == mb.ACCEPTED
    r.tick(5)
    r.loop.request_stop()                      # systemctl stop, while the arm is being stopped
    r.until_not(STOPPING)
    assert r.loop.state == STOPPED and r.loop.action == "ss1" and r.loop.finished


def test_the_reference_is_continuous_from_run_into_a_requested_stop(rig):
    r = in_run(rig)
    r.loop.request_stop()
    r.until_not(STOPPING)
    r.assert_continuous(r.refs[MID_RUN - 100:])


def test_the_reference_is_continuous_from_run_into_a_stop_on_a_fault_found_after_the_controller(rig):
    """A saturated command is found on the controller's answer (check_command), after the tick's reference:
    joint 2's torque limit just below its peak in the paper's run, at 2.1 rad/s."""
    r = rig("driver.backend=analytic", "safe_stop.on_fault=ss1", "robot.links.1.torque_limit=5.0",
            "watchdogs.saturation_action=fault", "watchdogs.saturation_time=0.0025")
    r.until_state(STOPPING)
    assert r.loop.fault.reason == "saturation"
    r.until_not(STOPPING)
    r.assert_continuous(r.refs[-200:])


# ====================================================================== faults
JOINT_2_LIMIT = "robot.links.1.q_max=0.3"     # the paper's joint 2 passes 0.3 rad in its first second


def test_a_fault_with_on_fault_sto_cuts_the_torque_in_its_tick(rig):
    r = rig(JOINT_2_LIMIT)
    r.until_not(RUN)
    fault = r.loop.fault
    assert fault.reason == "joint_limit" and fault.joint == 2 and fault.tick == r.k - 1
    assert r.loop.state == FAULT and r.loop.action == "sto"
    assert r.driver.state == "opened" and r.enabled[-2]


def test_a_fault_with_on_fault_ss1_stops_under_feedback_then_ends_in_fault(rig):
    r = rig(JOINT_2_LIMIT, "safe_stop.on_fault=ss1")
    r.until_not(RUN)
    assert r.loop.state == STOPPING and r.driver.state == "enabled"
    fault_tick = r.k - 1
    r.until_not(STOPPING)
    assert r.loop.state == FAULT and r.loop.action == "ss1"
    assert r.loop.fault.reason == "joint_limit" and r.loop.fault.tick == fault_tick   # the first one stays
    assert np.abs(r.dq[-1]).max() < REST_SPEED
    assert r.driver.state == "opened"


def test_a_fault_that_makes_control_meaningless_cuts_a_controlled_stop(rig):
    r = rig(plant=misbehaving(2, MID_RUN + 3, nan))
    r.tick(MID_RUN)
    r.loop.request_stop()
    r.tick(3)
    assert r.loop.state == STOPPING
    r.tick()
    assert r.loop.state == FAULT and r.loop.action == "ss1_cut"
    assert r.loop.fault.reason == "implausible_measurement" and r.loop.fault.tick == MID_RUN + 3
    assert r.driver.state == "opened" and np.all(r.driver.applied == 0.0)


@pytest.mark.parametrize("wait", [True, False], ids=["with a command socket", "without"])
def test_a_fault_ends_the_run_only_when_nobody_can_command_the_loop(rig, wait):
    r = rig(JOINT_2_LIMIT, wait=wait)
    r.until_state(FAULT)
    assert r.loop.finished is not wait


# ====================================================================== commands
@pytest.mark.parametrize("where", [in_approach, in_run], ids=["approach", "run"])
def test_hold_brings_the_arm_to_rest_and_keeps_the_drives_enabled(rig, where):
    r = where(rig)
    k = r.k
    assert r.send(mb.HOLD) == mb.ACCEPTED
    assert r.loop.state == HOLD
    r.tick(600)
    assert set(r.states[k:]) == {HOLD} and all(r.enabled)
    assert r.motion.at_rest()
    assert np.abs(r.dq_true[-1]).max() < REST_SPEED
    r.assert_continuous(r.refs)


def test_start_from_hold_is_refused_while_the_hold_still_comes_to_rest(rig):
    r = in_run(rig)
    r.send(mb.HOLD)
    assert r.send(mb.START) == mb.WRONG_STATE
    assert r.loop.state == HOLD


def from_hold(rig) -> Rig:
    r = rig("motion.start=hold", "driver.initial_q=[0.2, -0.2]")
    r.tick(10)
    return r


def from_stopped(rig) -> Rig:
    r = rig()
    r.tick(200)
    r.send(mb.STOP)
    r.until_state(STOPPED)
    assert r.driver.state == "opened"
    r.tick(20)
    return r


POSE = [0.4, -0.3]
PLAYED = [0.3, 0.5]


@pytest.mark.parametrize("where", [from_hold, from_stopped], ids=["hold", "stopped"])
def test_start_approaches_the_trajectory_then_runs_it(rig, where):
    r = where(rig)
    assert r.send(mb.START) == mb.ACCEPTED
    assert r.loop.state == APPROACH and r.driver.state == "enabled"
    r.until_state(RUN)
    np.testing.assert_array_equal(r.refs[-1], r.trajectory_at(0))


@pytest.mark.parametrize("where", [from_hold, from_stopped], ids=["hold", "stopped"])
def test_move_approaches_the_pose_then_holds_it(rig, where):
    r = where(rig)
    assert r.send(mb.MOVE, pose=POSE) == mb.ACCEPTED
    assert r.loop.state == APPROACH and r.driver.state == "enabled"
    r.until_state(HOLD)
    np.testing.assert_allclose(r.refs[-1][:, REF_Q], POSE, rtol=0, atol=1e-12)
    r.tick(400)
    assert r.loop.state == HOLD
    assert np.abs(r.q_true[-1] - POSE).max() < 1e-3


@pytest.mark.parametrize("where", [from_hold, from_stopped], ids=["hold", "stopped"])
def test_play_approaches_the_new_trajectory_then_runs_it(rig, where):
    r = where(rig)
    played = setpoint(PLAYED)
    assert r.send(mb.PLAY, trajectory=played) == mb.ACCEPTED
    assert r.loop.state == APPROACH and r.driver.state == "enabled"
    r.until_state(RUN)
    assert r.motion.trajectory is played
    np.testing.assert_allclose(r.refs[-1][:, REF_Q], PLAYED, rtol=0, atol=1e-12)


@pytest.mark.parametrize("where, state, drives", [
    (from_hold, HOLD, "enabled"),
    pytest.param(from_stopped, STOPPED, "opened"),
], ids=["hold", "stopped"])
def test_play_of_a_trajectory_that_starts_faster_than_the_speed_limit_is_refused_and_changes_nothing(
        rig, where, state, drives):
    """No approach can reach a start moving at 2 rad/s within motion.max_speed (1 rad/s here).  Every shipped
    trajectory type starts at rest; this one (test_motion_profiles.MovingStart) does not."""
    r = where(rig)
    fast = MovingStart([0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 0.0])
    assert r.send(mb.PLAY, trajectory=fast) == mb.WRONG_STATE
    assert r.loop.state == state and r.driver.state == drives


def in_fault(rig) -> Rig:
    r = rig(JOINT_2_LIMIT)
    r.until_state(FAULT)
    r.tick(5)
    return r


@pytest.mark.parametrize("kind", [mb.START, mb.MOVE, mb.PLAY, mb.HOLD], ids=["start", "move", "play", "hold"])
def test_a_command_that_would_move_the_arm_is_refused_in_fault(rig, kind):
    r = in_fault(rig)
    code = r.send(kind, pose=POSE if kind == mb.MOVE else None,
                      trajectory=setpoint(PLAYED) if kind == mb.PLAY else None)
    assert code == mb.WRONG_STATE
    assert r.loop.state == FAULT and r.driver.state == "opened"


def broken_joint_2(rig) -> Rig:
    """In FAULT on joint 2's NaN reading, which goes on (``r.driver.broken``) until healed."""
    r = rig(plant=misbehaving(2, 100, nan))
    r.until_state(FAULT)
    r.tick(5)
    return r


def test_reset_is_refused_while_the_fault_s_cause_is_present(rig):
    r = broken_joint_2(rig)
    assert r.send(mb.RESET) == mb.CAUSE_PRESENT
    assert r.loop.state == FAULT and r.loop.fault.reason == "implausible_measurement"


def test_reset_is_accepted_once_the_cause_is_gone_and_the_fault_stays_in_the_record(rig):
    r = broken_joint_2(rig)
    fault = r.loop.fault
    r.driver.broken = False
    r.tick()
    assert r.send(mb.RESET) == mb.ACCEPTED
    assert r.loop.state == STOPPED and r.loop.fault is None
    assert r.loop.faults[0] is fault


def test_after_a_reset_the_arm_can_be_started_again(rig):
    r = broken_joint_2(rig)
    r.driver.broken = False
    r.tick()
    r.send(mb.RESET)
    assert r.send(mb.START) == mb.ACCEPTED
    r.until_state(RUN)
    assert r.driver.state == "enabled"


def test_reset_is_refused_when_nothing_is_faulted(rig):
    r = in_run(rig)
    assert r.send(mb.RESET) == mb.WRONG_STATE
    assert r.loop.state == RUN


def in_stopping(rig) -> Rig:
    r = in_run(rig)
    r.loop.request_stop()
    r.tick()
    return r


def in_stopped(rig) -> Rig:
    r = in_run(rig)
    r.send(mb.STOP)
    r.until_state(STOPPED)
    return r


@pytest.mark.parametrize("where, after", [
    (in_hold, STOPPING), (in_approach, STOPPING), (in_run, STOPPING),
    (in_stopping, STOPPING), (in_stopped, STOPPED), (in_fault, FAULT),
], ids=["hold", "approach", "run", "stopping", "stopped", "fault"])
def test_stop_is_accepted_in_every_state(rig, where, after):
    r = where(rig)
    assert r.send(mb.STOP) == mb.ACCEPTED
    assert r.loop.state == after
    assert r.loop.action in (None, "ss1", "sto")          # a stop command never cuts a controlled stop


# ====================================================================== SS1 on both plants, the approach
@pytest.mark.parametrize("backend", ["pymunk", "analytic"])
def test_a_controlled_stop_mid_trajectory_has_every_joint_at_rest_before_the_drives_are_disabled(rig, backend):
    r = rig(f"driver.backend={backend}")
    r.tick(MID_RUN)
    assert np.abs(r.dq_true[-1]).max() > 3.0
    r.loop.request_stop()
    r.until_not(STOPPING)
    assert r.loop.state == STOPPED and r.loop.action == "ss1"
    assert all(r.enabled[:-1]) and not r.enabled[-1]         # the drives went off in the last tick
    assert np.abs(r.dq_true[-1]).max() < REST_SPEED          # the arm's state as they went off
    assert np.abs(r.dq_true[-2]).max() < REST_SPEED          # and in the tick before


@pytest.mark.parametrize("pose", ["[0.5, 0.5]", "[0.5, -0.5]", "[0.92, -0.86]"],
                         ids=["0.5 off", "0.5 off, opposite", "after a restart"])
def test_an_approach_from_off_the_trajectory_never_saturates_a_drive_and_reaches_run(rig, pose):
    r = rig(f"driver.initial_q={pose}")
    r.until_state(RUN)
    r.tick(400)
    commands = np.abs(np.array(r.command))
    assert np.all(commands < r.driver.torque_limit)
    assert r.loop.fault is None and r.loop.state == RUN


# ====================================================================== plausibility, per joint
KINDS = {
    "position jump": (jump, "implausible_measurement"),
    "frozen stamp": (frozen, "stale_measurement"),
    "NaN": (nan, "implausible_measurement"),
    "speed beyond dq_max": (too_fast, "speed_limit"),
}
BAD_FROM = 200


@pytest.mark.parametrize("joint", [1, 2])
@pytest.mark.parametrize("kind", KINDS.values(), ids=KINDS.keys())
def test_an_implausible_reading_is_a_fault_of_its_joint_that_cuts_the_torque_in_its_tick(rig, joint, kind):
    """Even with safe_stop.on_fault=ss1: control on a reading that cannot be trusted means nothing."""
    corrupt, reason = kind
    r = rig(*LIMITS, "safe_stop.on_fault=ss1", plant=misbehaving(joint, BAD_FROM, corrupt))
    r.until_not(RUN, limit=BAD_FROM + 10)
    fault = r.loop.fault
    assert fault.reason == reason and fault.joint == joint
    assert fault.tick == r.k - 1 and BAD_FROM <= fault.tick < BAD_FROM + r.cfg.watchdogs.stale_ticks
    assert r.loop.state == FAULT and r.loop.action == "sto"
    assert r.enabled[-2] and r.driver.state == "opened" and np.all(r.driver.applied == 0.0)


@pytest.mark.parametrize("joint", [1, 2])
@pytest.mark.parametrize("kind", KINDS.values(), ids=KINDS.keys())
def test_the_faulting_tick_is_left_out_of_the_run_statistics(rig, joint, kind):
    r = rig(*LIMITS, plant=misbehaving(joint, BAD_FROM, kind[0]))
    while r.loop.fault is None:
        before = (r.stats.ticks, r.stats.acc.copy(), r.stats.joints())
        r.tick()
    ticks, acc, joints = before
    assert r.stats.ticks == ticks == r.loop.fault.tick
    np.testing.assert_array_equal(r.stats.acc, acc)
    assert [j["rms"] for j in r.stats.joints()] == [j["rms"] for j in joints]


@pytest.mark.parametrize("joint", [1, 2])
def test_a_stale_joint_keeps_its_last_command_while_the_other_is_controlled_on_fresh_data(rig, joint):
    r = rig(*LIMITS, "watchdogs.stale_ticks=3", plant=misbehaving(joint, BAD_FROM, frozen))
    r.tick(BAD_FROM)                            # ticks 0 .. BAD_FROM - 1 fresh
    r.tick(2)                                   # two stale readings of `joint`, within stale_ticks
    i, other = joint - 1, 2 - joint
    commands = np.array(r.command)
    assert commands[-1, i] == commands[-2, i] == commands[-3, i]     # held at the last fresh tick's
    assert commands[-1, other] != commands[-2, other]                # recomputed every tick
    assert r.loop.fault is None
    r.tick()
    assert r.loop.fault.reason == "stale_measurement" and r.loop.fault.joint == joint
