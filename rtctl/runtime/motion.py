"""The reference the loop follows: a held pose, a profile, or the trajectory.

The loop's state machine (rtctl/runtime/loop.py) says which, by calling
:meth:`Motion.hold`, :meth:`Motion.approach`, :meth:`Motion.play` and
:meth:`Motion.stop`; every tick it calls :meth:`Motion.evaluate` for the
reference of that tick.  What is followed is one of:

- **a hold**: a pose at rest;
- **a profile** (rtctl.model.profiles), starting at a tick, then either a hold
  at its end (a move to a pose, a stop) or the trajectory (an approach);
- **the trajectory**, its own time 0 at the tick the approach ended.

A profile starts from the reference being followed (a hold, the running
trajectory, another profile), so the reference never jumps; the hold the loop
starts in is the measured pose.  A profile is stretched to a whole number of
ticks, so the trajectory's time 0 falls on a tick, and the look-ahead column
(``REF_AHEAD``, two ticks on) crosses from an approach into the trajectory
exactly: the backstepping sees one continuous reference.

Everything is preallocated; a transition plans its profile with the kernels
of rtctl.model.profiles and allocates nothing.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rtctl.model import profiles
from rtctl.model.robot import Robot
from rtctl.model.trajectory import (
    LOOKAHEAD_TICKS,
    REF_AHEAD,
    REF_DDQ,
    REF_DQ,
    REF_Q,
    REF_WIDTH,
    Trajectory,
    fill_at_rest,
)
from rtctl.runtime.config import MotionConfig

HOLDING, PROFILE, TRAJECTORY = 0, 1, 2          # what is followed
DEFAULT_SPEED, DEFAULT_ACCELERATION, DEFAULT_DECELERATION = 1.0, 2.0, 20.0


def motion_limits(cfg: MotionConfig, robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per joint (speed, acceleration, deceleration) limits of the profiles: the config's, or the
    defaults (half the robot's dq_max, else DEFAULT_SPEED; DEFAULT_ACCELERATION; DEFAULT_DECELERATION)."""
    n = robot.n_joints
    dq_max = robot.joint_limits()[:, 2]
    defaults = (np.where(np.isfinite(dq_max), 0.5 * dq_max, DEFAULT_SPEED), np.full(n, DEFAULT_ACCELERATION),
                np.full(n, DEFAULT_DECELERATION))
    given = (cfg.max_speed, cfg.max_acceleration, cfg.max_deceleration)
    return tuple(np.array(g, dtype=float) if g else d for g, d in zip(given, defaults))


@njit(cache=True)
def _fill_profile(c, t, t_ahead, out):
    for i in range(c.shape[0]):
        q, dq, ddq = profiles.evaluate(c[i], t)
        out[i, REF_Q] = q
        out[i, REF_DQ] = dq
        out[i, REF_DDQ] = ddq
        out[i, REF_AHEAD] = profiles.evaluate(c[i], t_ahead)[0]


@njit(cache=True)
def _end_pose(c, t, out):
    for i in range(c.shape[0]):
        out[i] = profiles.evaluate(c[i], t)[0]


class Motion:
    """The reference generator of one run (module doc).  ``speed``, ``acceleration``,
    ``deceleration``: per joint limits of its profiles (:func:`motion_limits`)."""

    def __init__(self, trajectory: Trajectory, period: float, speed: np.ndarray, acceleration: np.ndarray,
                 deceleration: np.ndarray):
        n = trajectory.n_joints
        self.trajectory, self.period = trajectory, period
        self.configured = trajectory                 # the run's own (`start`), whatever `play` brought since
        self.speed, self.acceleration, self.deceleration = speed, acceleration, deceleration
        self.mode = HOLDING
        self.pose = np.zeros(n)                      # the pose held (or that a profile ends at)
        self.coeffs = np.zeros((n, profiles.N_COEFFS))
        self.begin = 0                               # tick the profile started
        self.ticks = 0                               # its length in ticks
        self.then_trajectory = False                 # what follows the profile: the trajectory, or a hold
        self.trajectory_start = 0                    # tick of the trajectory's time 0
        self._q0, self._v0, self._a0 = np.zeros(n), np.zeros(n), np.zeros(n)   # contiguous copies of a ref
        self._q1, self._v1, self._a1 = np.zeros(n), np.zeros(n), np.zeros(n)   # a move's target
        self._start = np.zeros((n, REF_WIDTH))       # scratch: the trajectory's tick 0, its look-ahead
        self._unlimited = np.full(n, np.inf)
        self._stop_limit = np.zeros(n)

    def warmup(self) -> None:
        """Compile the kernels on scratch data (the loop's warm-up); changes nothing."""
        c, ref, step = np.zeros_like(self.coeffs), np.zeros_like(self._start), np.full_like(self._q0, 0.1)
        profiles.plan_move(self._q0, step, self._v1, self._a1, self.speed, self.acceleration, c)
        profiles.plan_stop(self._q0, step, self._a0, self.deceleration, self._unlimited, c)
        profiles.stretch(profiles.MOVE, self._q0, self._v0, self._a0, step, self._v1, self._a1, 1.0, c)
        _fill_profile(c, 0.0, 0.0, ref)
        fill_at_rest(self._q0, ref)
        _end_pose(c, 1.0, self._q1)
        self._q1[:] = 0.0
        self.trajectory.evaluate(0, ref)

    # -- transitions (the loop calls these on a change of state) --------------------------
    def hold(self, pose: np.ndarray) -> None:
        """Hold ``pose`` (rad) at rest from now on."""
        self.pose[:] = pose
        self.mode = HOLDING

    def approach(self, k: int, ref: np.ndarray, target: np.ndarray | None = None,
                 trajectory: Trajectory | None = None) -> float:
        """From tick k, move from the reference ``ref`` (at rest: a hold) to the pose ``target``
        and hold it, or, without a target, to the start of ``trajectory`` (default: the run's)
        and play it.  Returns the move's duration (s): 0 if there is nothing to move, -1.0 if the
        limits allow no move (the trajectory starts faster than motion.max_speed), and then
        nothing changes."""
        self._take(ref)
        trajectory = trajectory or self.trajectory
        if target is None:
            trajectory.evaluate(0, self._start)
            self._q1[:], self._v1[:], self._a1[:] = self._start[:, REF_Q], self._start[:, REF_DQ], \
                self._start[:, REF_DDQ]
        else:
            self._q1[:], self._v1[:], self._a1[:] = target, 0.0, 0.0
        duration = profiles.plan_move(self._q0, self._q1, self._v1, self._a1, self.speed, self.acceleration,
                                      self.coeffs)
        if duration < 0.0:
            return -1.0
        self._begin_profile(k, duration, profiles.MOVE)
        self.pose[:] = self._q1
        self.then_trajectory = target is None
        if target is None:
            self.trajectory, self.trajectory_start = trajectory, k + self.ticks
        if self.ticks == 0:
            self.mode = TRAJECTORY if target is None else HOLDING
        return duration

    def play(self, k: int, trajectory: Trajectory | None = None) -> None:
        """Play ``trajectory`` (default: the run's) from tick k as its time 0, wherever the arm
        is (``motion.start: step``)."""
        self.trajectory = trajectory or self.trajectory
        self.trajectory_start = k
        self.mode = TRAJECTORY

    def stop(self, k: int, ref: np.ndarray) -> float:
        """From tick k, bring the reference ``ref`` (what was followed until now) to rest within
        the deceleration limits, then hold where it ends.  Returns the stop's duration (s)."""
        self._take(ref)
        for i in range(self._stop_limit.shape[0]):   # a stop must allow the acceleration it starts with
            self._stop_limit[i] = max(self.deceleration[i], 1.01 * abs(self._a0[i]) / profiles.SAMPLED)
        duration = profiles.plan_stop(self._q0, self._v0, self._a0, self._stop_limit, self._unlimited,
                                      self.coeffs)
        self._begin_profile(k, duration, profiles.STOP)
        self.then_trajectory = False
        if self.ticks == 0:
            self.hold(self._q0)
        else:
            _end_pose(self.coeffs, self.ticks * self.period, self.pose)
        return duration

    # -- every tick ---------------------------------------------------------------------
    def evaluate(self, k: int, out: np.ndarray) -> None:
        """The reference of tick k into ``out`` (n, REF_WIDTH)."""
        if self.mode == PROFILE and k >= self.begin + self.ticks:
            self.mode = TRAJECTORY if self.then_trajectory else HOLDING
        if self.mode == HOLDING:
            fill_at_rest(self.pose, out)
        elif self.mode == TRAJECTORY:
            self.trajectory.evaluate(k - self.trajectory_start, out)
        else:
            self._evaluate_profile(k, out)

    def at_rest(self) -> bool:
        """True while the reference holds a pose (a stop's profile has ended)."""
        return self.mode == HOLDING

    def _evaluate_profile(self, k: int, out: np.ndarray) -> None:
        T = self.period
        t = (k - self.begin) * T
        end = self.ticks * T
        _fill_profile(self.coeffs, t, min(t + LOOKAHEAD_TICKS * T, end), out)
        if self.then_trajectory and k + LOOKAHEAD_TICKS >= self.begin + self.ticks:
            self.trajectory.evaluate(k + LOOKAHEAD_TICKS - self.trajectory_start, self._start)
            out[:, REF_AHEAD] = self._start[:, REF_Q]

    def _take(self, ref: np.ndarray) -> None:
        self._q0[:], self._v0[:], self._a0[:] = ref[:, REF_Q], ref[:, REF_DQ], ref[:, REF_DDQ]

    def _begin_profile(self, k: int, duration: float, kind: int) -> None:
        """Start the planned profile at tick k, stretched to a whole number of ticks."""
        self.ticks = int(math.ceil(duration / self.period - 1e-9))
        if self.ticks > 0:
            profiles.stretch(kind, self._q0, self._v0, self._a0, self._q1, self._v1, self._a1,
                             self.ticks * self.period, self.coeffs)
            self.mode = PROFILE
        self.begin = k
