"""The profiles the loop moves along besides the trajectory (rtctl.model.profiles), and the reference
generator that strings them together with the trajectory (rtctl.runtime.motion).

A profile is checked against its limits on a fine grid of its own time, far finer than the planner's
PEAK_SAMPLES; the reference of the generator is checked tick by tick, as the controller sees it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.model import profiles
from rtctl.model.trajectory import (
    LOOKAHEAD_TICKS,
    REF_AHEAD,
    REF_DDQ,
    REF_DQ,
    REF_Q,
    REF_WIDTH,
    PaperTrajectory,
    Trajectory,
    build_trajectory,
)
from rtctl.runtime.motion import TRAJECTORY, Motion

T = 0.0025
FINE = 20001                 # points of the grid a profile is checked on


def plan_move(q0, q1, v1, a1, vmax, amax):
    """(duration, coefficients) of the move, arrays made from the lists given."""
    args = [np.array(x, dtype=float) for x in (q0, q1, v1, a1, vmax, amax)]
    c = np.zeros((len(q0), profiles.N_COEFFS))
    return profiles.plan_move(*args, c), c


def plan_stop(q0, v0, a0, amax):
    args = [np.array(x, dtype=float) for x in (q0, v0, a0, amax)]
    c = np.zeros((len(q0), profiles.N_COEFFS))
    return profiles.plan_stop(*args, np.full(len(q0), np.inf), c), c


def peaks(c: np.ndarray, duration: float) -> tuple[float, float]:
    """Largest |velocity| and |acceleration| of one joint's polynomial over [0, duration], finely sampled."""
    t = np.linspace(0.0, duration, FINE)
    v = c[1] + t * (2 * c[2] + t * (3 * c[3] + t * (4 * c[4] + t * 5 * c[5])))
    a = 2 * c[2] + t * (6 * c[3] + t * (12 * c[4] + t * 20 * c[5]))
    return float(np.abs(v).max()), float(np.abs(a).max())


# q0, q1, v1, a1, vmax, amax per joint
MOVES = {
    "rest to rest, speed-limited": ([0.0, 0.0], [0.5, -1.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [2.0, 2.0]),
    "rest to rest, acceleration-limited": ([0.3], [0.0], [0.0], [0.0], [10.0], [2.0]),
    "to a moving start": ([0.0, 0.0], [0.5, -0.2], [0.3, 0.0], [0.0, 0.1], [1.0, 1.0], [2.0, 2.0]),
    "to a start near the speed limit": ([0.0], [1.0], [0.9], [0.0], [1.0], [2.0]),
}
# q0, v0, a0, amax per joint
STOPS = {
    "from cruising": ([0.0, 0.0], [1.0, -3.6], [0.0, 0.0], [20.0, 20.0]),
    "from accelerating": ([0.0, 0.0], [1.0, -3.6], [5.0, -19.0], [20.0, 20.0]),
    "from decelerating": ([0.2], [2.0], [-15.0], [20.0]),
}


# ---------------------------------------------------------------------- profiles: moves
@pytest.mark.parametrize("case", MOVES.values(), ids=MOVES.keys())
def test_a_move_ends_exactly_at_its_target_with_its_velocity_and_acceleration(case):
    q0, q1, v1, a1 = case[:4]
    duration, c = plan_move(*case)
    assert duration > 0
    for i in range(len(q0)):
        q, dq, ddq = profiles.evaluate(c[i], duration)
        assert q == pytest.approx(q1[i], abs=1e-12)
        assert dq == pytest.approx(v1[i], abs=1e-12)
        assert ddq == pytest.approx(a1[i], abs=1e-12)


@pytest.mark.parametrize("case", MOVES.values(), ids=MOVES.keys())
def test_a_move_starts_at_rest_where_it_was_planned_from(case):
    q0 = case[0]
    _, c = plan_move(*case)
    for i in range(len(q0)):
        assert profiles.evaluate(c[i], 0.0) == (q0[i], 0.0, 0.0)


@pytest.mark.parametrize("case", MOVES.values(), ids=MOVES.keys())
def test_a_move_stays_within_its_speed_and_acceleration_limits(case):
    _, _, _, _, vmax, amax = case
    duration, c = plan_move(*case)
    for i in range(len(vmax)):
        v, a = peaks(c[i], duration)
        assert v <= vmax[i]
        assert a <= amax[i]


def test_a_move_never_passes_its_acceleration_limit_between_the_planner_samples():
    case = MOVES["rest to rest, acceleration-limited"]
    duration, c = plan_move(*case)
    assert peaks(c[0], duration)[1] <= case[5][0]


@pytest.mark.parametrize("distances, vmax, amax", [
    ([0.5, -1.0], [1.0, 1.0], [2.0, 2.0]),       # joint 2 speed-limited, and the longer
    ([0.3, 0.1], [10.0, 10.0], [2.0, 2.0]),      # acceleration-limited
    ([0.5, 0.5], [1.0, 0.4], [2.0, 0.5]),        # joint 2 the slower
    ([2.5], [0.5], [20.0]),
], ids=["speed", "acceleration", "slow joint", "one joint"])
def test_a_rest_to_rest_move_takes_its_closed_form_duration_for_the_slowest_joint(distances, vmax, amax):
    n = len(distances)
    duration, _ = plan_move([0.0] * n, distances, [0.0] * n, [0.0] * n, vmax, amax)
    expected = max(profiles.rest_to_rest_duration(d, v, a) for d, v, a in zip(distances, vmax, amax))
    assert duration == pytest.approx(expected, rel=0.01)


def test_every_joint_of_a_move_arrives_at_the_same_instant():
    duration, c = plan_move([0.0, 0.0], [0.1, -1.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [2.0, 2.0])
    for i in range(2):
        t = np.linspace(0.0, duration, 101)[1:-1]
        assert all(abs(profiles.evaluate(c[i], x)[1]) > 0 for x in t)      # still moving until the end


def test_plan_move_refuses_a_target_velocity_beyond_the_speed_limit():
    duration, _ = plan_move([0.0, 0.0], [0.5, 0.5], [0.5, 1.5], [0.0, 0.0], [1.0, 1.0], [2.0, 2.0])
    assert duration == -1.0


def test_a_move_to_where_the_arm_rests_takes_no_time():
    duration, c = plan_move([0.2, -0.3], [0.2, -0.3], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [2.0, 2.0])
    assert duration == 0.0
    assert profiles.evaluate(c[1], 0.0) == (-0.3, 0.0, 0.0)


# ---------------------------------------------------------------------- profiles: stops
@pytest.mark.parametrize("case", STOPS.values(), ids=STOPS.keys())
def test_a_stop_ends_at_rest(case):
    q0, v0, a0, _ = case
    duration, c = plan_stop(*case)
    assert duration > 0
    for i in range(len(q0)):
        assert profiles.evaluate(c[i], 0.0) == pytest.approx((q0[i], v0[i], a0[i]), abs=1e-12)
        _, dq, ddq = profiles.evaluate(c[i], duration)
        assert dq == pytest.approx(0.0, abs=1e-12)
        assert ddq == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("case", STOPS.values(), ids=STOPS.keys())
def test_a_stop_stays_within_its_deceleration_limit(case):
    amax = case[3]
    duration, c = plan_stop(*case)
    for i in range(len(amax)):
        assert peaks(c[i], duration)[1] <= amax[i]


def test_a_stop_from_cruising_decelerates_exactly_within_its_limit():
    """From a0 = 0 the stop's hardest deceleration is at half its time, on one of the planner's samples."""
    case = STOPS["from cruising"]
    duration, c = plan_stop(*case)
    for i in range(2):
        assert peaks(c[i], duration)[1] <= case[3][i]


def test_a_stop_of_an_arm_at_rest_takes_no_time():
    duration, _ = plan_stop([0.1, 0.2], [0.0, 0.0], [0.0, 0.0], [20.0, 20.0])
    assert duration == 0.0


# ---------------------------------------------------------------------- motion: the reference
class MovingStart(Trajectory):
    """q = offset + amplitude sin(omega t + phase) per joint: a trajectory whose start moves and accelerates,
    so that an approach must match a velocity and an acceleration (every shipped trajectory starts at rest)."""

    def __init__(self, offset, amplitude, omega, phase):
        super().__init__(None, len(offset), T)
        self.offset, self.amplitude = np.array(offset), np.array(amplitude)
        self.omega, self.phase = np.array(omega), np.array(phase)

    def evaluate(self, k: int, out: np.ndarray) -> None:
        t, t_ahead = self._times(k)
        a, w, p = self.amplitude, self.omega, self.phase
        out[:, REF_Q] = self.offset + a * np.sin(w * t + p)
        out[:, REF_DQ] = a * w * np.cos(w * t + p)
        out[:, REF_DDQ] = -a * w * w * np.sin(w * t + p)
        out[:, REF_AHEAD] = self.offset + a * np.sin(w * t_ahead + p)


def paper() -> Trajectory:
    return build_trajectory(PaperTrajectory(), 2, T)


def moving_start() -> Trajectory:
    return MovingStart([0.3, -0.2], [0.2, 0.1], [2.0, 3.0], [0.5, 1.0])


SPEED, ACCELERATION, DECELERATION = 1.0, 2.0, 20.0       # the limits of the profiles below, every joint


def motion_for(trajectory: Trajectory) -> Motion:
    n = trajectory.n_joints
    return Motion(trajectory, T, np.full(n, SPEED), np.full(n, ACCELERATION), np.full(n, DECELERATION))


def references(motion: Motion, first: int, last: int) -> np.ndarray:
    """The references of ticks first .. last - 1, (ticks, n, REF_WIDTH)."""
    out = np.zeros((last - first, motion.trajectory.n_joints, REF_WIDTH))
    for k in range(first, last):
        motion.evaluate(k, out[k - first])
    return out


def approach_from(pose, trajectory: Trajectory) -> tuple[Motion, int, np.ndarray]:
    """A Motion holding ``pose`` that approaches ``trajectory`` from tick 0 (as the loop's tick 0 does:
    the profile starts at tick -1, the hold); (motion, the trajectory's first tick, refs of ticks -1 ..)."""
    motion = motion_for(trajectory)
    held = np.zeros((trajectory.n_joints, REF_WIDTH))
    motion.hold(np.array(pose))
    motion.evaluate(-1, held)
    assert motion.approach(-1, held) > 0
    start = motion.trajectory_start
    refs = np.concatenate([held[None], references(motion, 0, start + 40)])
    return motion, start, refs


def assert_continuous(refs: np.ndarray, acceleration) -> None:
    """No step in position or velocity: from each tick to the next, dq changes by no more than
    ``acceleration`` (rad/s^2 per joint, the bound of the profiles' limits) allows in one period, and q
    by no more than dq and that acceleration make it.  (So it holds across a profile shorter than a
    tick, too.)  A tick skipped or repeated at speed v is a step of v T, beyond the A T^2 / 2 allowed
    above v = A T / 2: 0.025 rad/s at 20 rad/s^2."""
    q, dq, ddq = refs[..., REF_Q], refs[..., REF_DQ], refs[..., REF_DDQ]
    bound = np.maximum(np.asarray(acceleration, dtype=float), np.abs(ddq).max(axis=0))
    position = np.abs(q[1:] - q[:-1] - T * dq[:-1]).max(axis=0)
    velocity = np.abs(dq[1:] - dq[:-1]).max(axis=0)
    assert np.all(position <= 0.5 * bound * T * T), (position, 0.5 * bound * T * T)
    assert np.all(velocity <= bound * T), (velocity, bound * T)


@pytest.mark.parametrize("trajectory", [paper, moving_start], ids=["paper", "moving start"])
def test_the_reference_is_continuous_from_the_held_pose_through_the_approach_into_the_trajectory(trajectory):
    _, _, refs = approach_from([0.5, 0.4], trajectory())
    assert_continuous(refs, ACCELERATION)


@pytest.mark.parametrize("trajectory", [paper, moving_start], ids=["paper", "moving start"])
def test_the_trajectory_starts_at_its_own_time_zero_on_the_tick_the_approach_ends(trajectory):
    traj = trajectory()
    motion, start, refs = approach_from([0.5, 0.4], traj)
    expected = np.zeros((2, REF_WIDTH))
    for k in (start, start + 1, start + 37):
        traj.evaluate(k - start, expected)
        np.testing.assert_array_equal(refs[k + 1], expected)     # refs[0] is tick -1
    assert motion.mode == TRAJECTORY


@pytest.mark.parametrize("trajectory", [paper, moving_start], ids=["paper", "moving start"])
def test_the_look_ahead_column_is_the_reference_two_ticks_on_across_the_approach(trajectory):
    _, _, refs = approach_from([0.5, 0.4], trajectory())
    refs = refs[1:]                           # from tick 0: the hold before it did not know the approach
    np.testing.assert_allclose(refs[:-LOOKAHEAD_TICKS, :, REF_AHEAD], refs[LOOKAHEAD_TICKS:, :, REF_Q],
                               rtol=0, atol=1e-12)


def test_an_approach_stays_within_the_speed_limit_tick_by_tick():
    _, start, refs = approach_from([1.5, -1.2], paper())
    assert np.abs(refs[:start + 1, :, REF_DQ]).max() <= SPEED


def test_an_approach_refuses_a_trajectory_that_starts_faster_than_the_speed_limit():
    motion = motion_for(MovingStart([0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 0.0]))   # 2 rad/s at t = 0
    held = np.zeros((2, REF_WIDTH))
    motion.hold(np.array([0.5, 0.5]))
    motion.evaluate(-1, held)
    assert motion.approach(-1, held) == -1.0
    assert motion.at_rest()                                       # nothing changed: the hold goes on


def stop_during(trajectory: Trajectory, stop_tick: int, after: int = 300) -> np.ndarray:
    """The references of ticks 0 .. stop_tick + after of a trajectory played from tick 0 and stopped at
    stop_tick, as the loop does it: from the reference of the tick before (motion.stop(k - 1, ref))."""
    motion = motion_for(trajectory)
    motion.play(0)
    before = references(motion, 0, stop_tick)
    motion.stop(stop_tick - 1, before[-1])
    return np.concatenate([before, references(motion, stop_tick, stop_tick + after)])


@pytest.mark.parametrize("trajectory", [paper, moving_start], ids=["paper", "moving start"])
def test_the_reference_is_continuous_from_the_trajectory_into_a_stop(trajectory):
    refs = stop_during(trajectory(), 400)            # 1 s: paper joint 2 at 3.6 rad/s
    assert_continuous(refs[300:], DECELERATION)


def test_a_stop_brings_the_reference_to_rest_within_the_deceleration_limit_and_holds_it():
    refs = stop_during(paper(), 400)
    stopping = refs[399:]
    assert np.abs(np.diff(stopping[..., REF_DQ], axis=0)).max() <= DECELERATION * T
    rest = stopping[-50:]
    assert np.all(rest[..., REF_DQ] == 0.0) and np.all(rest[..., REF_DDQ] == 0.0)
    assert np.all(rest[..., REF_Q] == rest[0, :, REF_Q])


def test_the_look_ahead_column_is_the_reference_two_ticks_on_from_the_stop_into_the_hold():
    refs = stop_during(paper(), 400)[400:]
    np.testing.assert_allclose(refs[:-LOOKAHEAD_TICKS, :, REF_AHEAD], refs[LOOKAHEAD_TICKS:, :, REF_Q],
                               rtol=0, atol=1e-12)


def test_a_stop_of_a_reference_that_accelerates_beyond_the_deceleration_limit_still_plans():
    """The stop must start with the acceleration it is given: its limit is raised to it (motion.stop)."""
    traj = moving_start()
    motion = Motion(traj, T, np.full(2, 1.0), np.full(2, 2.0), np.full(2, 0.01))
    motion.play(0)
    ref = references(motion, 0, 3)[-1]
    duration = motion.stop(2, ref)
    assert math.isfinite(duration) and duration > 0
    end = references(motion, 3, 3 + motion.ticks + 2)[-1]
    assert np.all(end[:, REF_DQ] == 0.0)
