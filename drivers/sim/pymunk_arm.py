"""A planar N-link arm simulated by the pymunk (Chipmunk2D) physics engine (backend ``pymunk``).

Built so that pymunk is a faithful plant (docs/plant.md says why each choice):

- one body per link, placed at the link's centre of mass with its mass and
  its moment about that centre; no shapes, so nothing collides;
- a PivotJoint per joint (joint 1 to the static base) with error_bias = 0
  and collide_bodies = False;
- Chipmunk moves positions with the old velocities before it updates the
  velocities, so positions lag velocities by half a substep h: bodies start
  at q0 - (h/2) dq0 and the angle reported at a tick is q + (h/2) dq; this
  makes the scheme second order (leapfrog) instead of first;
- joint torque tau_i acts on link i and, in reaction, on link i-1; pymunk
  clears body torques after every step, so they are set before each substep;
- viscous friction fv dq is part of that torque, evaluated at the substep's
  mid-point velocity (extrapolated from the last two substeps) to keep the
  second order;
- Coulomb friction is a SimpleMotor of rate 0 between consecutive links with
  max_force fc: a clutch that holds the joint while holding takes less than
  fc, and otherwise slips against a torque of exactly fc.  Alone it is first
  order where a joint reverses: it stops the joint at the end of the substep
  in which the velocity crosses zero, losing the part of the substep after
  the crossing.  So in a substep where the joint's rate is predicted to cross
  zero at a fraction theta, the friction of the part before the crossing,
  -fc sign(rate) theta, is applied as a torque and the clutch gets only the
  rest, fc (1 - theta), to hold or slip with after the crossing.

Gravity acts along -y; angles are measured from the downward vertical, so
link i's body angle is th_i = q_1 + ... + q_i.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from rtctl.drivers.sim.driver import MAX_SUBSTEPS, PlantOptions, SimulatedDriver
from rtctl.model.errors import ConfigError
from rtctl.model.robot import Robot
from rtctl.model.schema import param

# below this joint rate (rad/s) a joint counts as held by its clutch: the
# solver leaves held joints with residual rates many orders smaller
HELD_RATE = 1e-9


@dataclass(frozen=True)
class PymunkPlantOptions(PlantOptions):
    substeps: int = param(10, doc="pymunk steps per control period", ge=1, le=MAX_SUBSTEPS)
    # <= 1000: pymunk runs them all every step; its default is 10
    solver_iterations: int = param(10, doc="pymunk constraint-solver iterations per step", ge=1, le=1000)


class PymunkArm:
    """The arm as pymunk bodies, pivots and friction clutches (see module doc):
    a :class:`rtctl.drivers.sim.physics.Physics` engine.

    Raises :class:`ConfigError` if a link has zero inertia (pymunk needs a
    positive moment).
    """

    def __init__(self, robot: Robot, period: float, options: PymunkPlantOptions):
        self.body = robot.rigid_bodies()
        if np.any(self.body[:, 3] <= 0.0):
            raise ConfigError("robot.links: the pymunk plant needs every link's inertia > 0")
        self.n_joints = robot.n_joints
        self.gravity = float(robot.gravity)
        self.iterations = options.solver_iterations
        self.substep = self.h = period / options.substeps
        self.fc = robot.coulomb()
        self._fv = [float(v) for v in robot.viscous()]
        self._fc = [float(v) for v in self.fc]
        self._space: pymunk.Space | None = None
        self._bodies: list[pymunk.Body] = []
        self._clutches: list[pymunk.SimpleMotor | None] = []
        self._last_rate = [0.0] * self.n_joints   # joint rates at the previous substep, rad/s
        self._joint_torque = [0.0] * self.n_joints

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        """A new space with the arm at the half-substep-lagged angles."""
        space = pymunk.Space()
        space.gravity = (0.0, -self.gravity)
        space.iterations = self.iterations
        lagged = q0 - 0.5 * self.h * dq0
        self._bodies, self._clutches = _build_arm(space, self.body, self.fc, lagged, q0, dq0)
        self._space = space
        self._last_rate = [float(v) for v in dq0]

    def advance(self, tau: np.ndarray, dt: float) -> None:
        for _ in range(max(1, round(dt / self.h))):
            self._set_torques(tau)
            self._space.step(self.h)

    def warmup(self) -> None:
        """Nothing to compile: pymunk is C already."""

    def _set_torques(self, tau: np.ndarray) -> None:
        """Drive, viscous and pre-crossing Coulomb torque on every joint, as
        body torques; the clutches get the rest of the Coulomb friction."""
        n = self.n_joints
        w_prev = 0.0
        for i, b in enumerate(self._bodies):
            w = b.angular_velocity
            rate = w - w_prev
            last = self._last_rate[i]
            self._last_rate[i] = rate
            torque = float(tau[i]) - self._fv[i] * (1.5 * rate - 0.5 * last)  # viscous at t + h/2
            clutch = self._clutches[i]
            if clutch is not None:
                before = _fraction_before_zero(rate, last)
                if before > 0.0:
                    torque -= math.copysign(self._fc[i] * before, rate)
                clutch.max_force = self._fc[i] * (1.0 - before)
            self._joint_torque[i] = torque
            w_prev = w
        for i, b in enumerate(self._bodies):
            reaction = self._joint_torque[i + 1] if i + 1 < n else 0.0
            b.torque = self._joint_torque[i] - reaction

    def state(self, q_out: np.ndarray, dq_out: np.ndarray) -> None:
        """Joint angles undone of the half-substep lag, and joint rates."""
        th_prev = 0.0
        w_prev = 0.0
        for i, b in enumerate(self._bodies):
            w = b.angular_velocity
            th = b.angle + 0.5 * self.h * w
            q_out[i] = th - th_prev
            dq_out[i] = w - w_prev
            th_prev, w_prev = th, w


class PymunkPlant(SimulatedDriver):
    """Backend ``pymunk``: the simulated drives and encoders over :class:`PymunkArm`."""

    Options = PymunkPlantOptions
    Physics = PymunkArm


def _fraction_before_zero(rate: float, last: float) -> float:
    """Fraction of the coming substep before a joint rate of ``rate``
    (rad/s), which was ``last`` a substep ago, crosses zero, extrapolating
    linearly; 0 if it does not cross or the joint is held (|rate| <= HELD_RATE)."""
    if abs(rate) <= HELD_RATE:
        return 0.0
    change = rate - last               # the rate's change over one substep
    if rate * (rate + change) >= 0.0:
        return 0.0
    return -rate / change


def _build_arm(space: pymunk.Space, body: np.ndarray, fc: np.ndarray,
               q_pos: np.ndarray, q_vel: np.ndarray, dq: np.ndarray):
    """Add the links to ``space``: positions from the angles ``q_pos``,
    velocities from the angles ``q_vel`` and rates ``dq``.  Returns the
    bodies and, per joint, its friction clutch (None without friction)."""
    bodies = []
    clutches = []
    parent = space.static_body
    parent_anchor = (0.0, 0.0)          # joint i on the parent body, local frame
    th_pos = np.cumsum(q_pos)
    th_vel = np.cumsum(q_vel)
    w = np.cumsum(dq)
    joint_pos = np.zeros(2)             # world position of joint i
    joint_vel = np.zeros(2)
    for i, (length, com, mass, inertia) in enumerate(body):
        down = np.array([math.sin(th_pos[i]), -math.cos(th_pos[i])])   # along the link
        across = np.array([math.cos(th_vel[i]), math.sin(th_vel[i])])  # d(down)/d(th)
        b = pymunk.Body(mass, inertia)
        b.angle = th_pos[i]
        b.position = tuple(joint_pos + com * down)
        b.velocity = tuple(joint_vel + com * w[i] * across)
        b.angular_velocity = w[i]
        pivot = pymunk.PivotJoint(parent, b, parent_anchor, (0.0, com))
        pivot.error_bias = 0.0
        pivot.collide_bodies = False
        space.add(b, pivot)
        clutch = None
        if fc[i] > 0.0:
            clutch = pymunk.SimpleMotor(parent, b, 0.0)
            clutch.max_force = float(fc[i])
            clutch.collide_bodies = False
            space.add(clutch)
        clutches.append(clutch)
        joint_pos = joint_pos + length * down
        joint_vel = joint_vel + length * w[i] * across
        bodies.append(b)
        parent = b
        parent_anchor = (0.0, com - length)
    return bodies, clutches
