"""PD plus gravity compensation: tau = Kp e + Kv (dq_d - dq) + g(q).

Centralized and model-based: g(q) couples every joint's angle and needs the
arm's rigid-body parameters (rtctl.model.dynamics with Robot.rigid_bodies()).
At zero error it outputs exactly g(q), the torque that holds the arm still.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.control.base import Controller
from rtctl.control.pid import MAX_GAIN, per_joint
from rtctl.model.dynamics import gravity_torque
from rtctl.model.schema import param
from rtctl.model.trajectory import REF_DQ, REF_Q


@dataclass(frozen=True)
class Params:
    kp: tuple[float, ...] = param(doc="proportional gain per joint", unit="Nm/rad", ge=0, le=MAX_GAIN)
    kv: tuple[float, ...] = param(doc="velocity gain per joint, on dq_d - dq", unit="Nm s/rad", ge=0, le=MAX_GAIN)


@njit(cache=True)
def pd_gravity_step(q, dq, ref, tau, kp, kv, body, g, grav):
    gravity_torque(q, body, g, grav)
    for i in range(q.shape[0]):
        tau[i] = kp[i] * (ref[i, REF_Q] - q[i]) + kv[i] * (ref[i, REF_DQ] - dq[i]) + grav[i]


class PDGravity(Controller):
    """Centralized, model-based: PD per joint plus the model's g(q)."""

    name = "pd_gravity"
    decentralized = False
    model_based = True
    Params = Params

    def __init__(self, robot, params: Params, period: float):
        super().__init__(robot, params, period)
        self.kp = per_joint(params.kp, "controller.kp", self.n_joints)
        self.kv = per_joint(params.kv, "controller.kv", self.n_joints)
        self.body = robot.rigid_bodies()
        self.grav = np.zeros(self.n_joints)

    def reset(self) -> None:
        """Memoryless: nothing to reset."""

    def step(self, q, dq, ref, tau) -> None:
        pd_gravity_step(q, dq, ref, tau, self.kp, self.kv, self.body, self.robot.gravity, self.grav)
