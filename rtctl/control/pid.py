"""Decentralized PID: one independent loop per joint, no model.

Per joint i, with e = q_d - q and T the period:

    tau = Kp e + Ki I + Kd (dq_d - dq),     I = sum of e T

D acts on the reference velocity minus the measured one, so a step in the
reference does not kick the torque through a differentiated error.

Anti-windup, two layers: (1) conditional integration -- while the output is
saturated at the joint's torque limit, the integrator only moves in the
direction that leaves saturation; (2) the integral term itself is clamped
to |Ki I| <= integral_limit, so a long stall cannot store more torque than
that.  The output is clamped to the robot's torque limit, like the driver
does, so the integrator sees the torque that is really applied.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.control.base import Controller, all_finite
from rtctl.model.errors import ConfigError
from rtctl.model.robot import MAX_TORQUE
from rtctl.model.schema import param
from rtctl.model.trajectory import REF_DQ, REF_Q

# Any controller gain is at most this, far above a useful one (the largest tuned is ki 1e7,
# config/tuning/pid.yaml; rtctl tune may try 3e20): times the bounded errors (<= 2e4 rad, rad/s)
# and mass matrix (<= 1e10 kg m^2) every term stays below 1e45, so no term overflows to inf and
# no sum of terms is inf - inf (a NaN torque); the output is then clamped to the torque limit.
MAX_GAIN = 1e30


@dataclass(frozen=True)
class Params:
    kp: tuple[float, ...] = param(doc="proportional gain per joint", unit="Nm/rad", ge=0, le=MAX_GAIN)
    ki: tuple[float, ...] = param(doc="integral gain per joint", unit="Nm/(rad s)", ge=0, le=MAX_GAIN)
    kd: tuple[float, ...] = param(doc="derivative gain per joint, on dq_d - dq", unit="Nm s/rad", ge=0,
                                  le=MAX_GAIN)
    integral_limit: tuple[float, ...] | None = param(
        None, doc="bound on |Ki I| per joint; none: the joint's torque limit", unit="Nm", gt=0, le=MAX_TORQUE)


@njit(cache=True)
def pid_joint_step(q, dq, q_d, dq_d, integral, kp, ki, kd, limit, i_limit, period):
    """Joint i's torque and new integral from joint i's data only.

    Returns (tau, integral); tau is clamped to [-limit, limit].
    """
    e = q_d - q
    tau = kp * e + ki * integral + kd * (dq_d - dq)
    saturated = abs(tau) >= limit
    if not saturated or e * tau < 0.0:          # conditional integration
        integral += e * period
    if ki > 0.0:                                 # |Ki I| <= i_limit
        bound = i_limit / ki
        integral = min(max(integral, -bound), bound)
    return min(max(tau, -limit), limit), integral


@njit(cache=True)
def pid_step(q, dq, ref, tau, integral, kp, ki, kd, limit, i_limit, period):
    for i in range(q.shape[0]):
        tau[i], integral[i] = pid_joint_step(q[i], dq[i], ref[i, REF_Q], ref[i, REF_DQ], integral[i],
                                             kp[i], ki[i], kd[i], limit[i], i_limit[i], period)


def per_joint(values, key: str, n_joints: int) -> np.ndarray:
    """A per-joint tuple as an array; ConfigError naming ``key`` if its length is wrong."""
    if len(values) != n_joints:
        raise ConfigError(f"{key}: {len(values)} values given, the robot has {n_joints} joints")
    return np.array(values, dtype=float)


class PID(Controller):
    """Decentralized (joint i uses only its own q, dq, reference) and model-free."""

    name = "pid"
    decentralized = True
    model_based = False
    Params = Params

    def __init__(self, robot, params: Params, period: float):
        super().__init__(robot, params, period)
        n = self.n_joints
        self.kp = per_joint(params.kp, "controller.kp", n)
        self.ki = per_joint(params.ki, "controller.ki", n)
        self.kd = per_joint(params.kd, "controller.kd", n)
        self.limit = robot.torque_limits().astype(float)
        self.i_limit = (self.limit.copy() if params.integral_limit is None
                        else per_joint(params.integral_limit, "controller.integral_limit", n))
        self.integral = np.zeros(n)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def step(self, q, dq, ref, tau) -> None:
        pid_step(q, dq, ref, tau, self.integral, self.kp, self.ki, self.kd,
                 self.limit, self.i_limit, self.period)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"integral": self.integral.copy()}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self.integral[:] = state["integral"]

    def is_finite(self) -> bool:
        return all_finite(self.integral)
