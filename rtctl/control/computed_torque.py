"""Computed torque (inverse dynamics) control.

    tau = M(q) (ddq_d + Kv (dq_d - dq) + Kp (q_d - q)) + C(q, dq) dq + g(q) [+ f(dq_d)]

Centralized and model-based: it uses the full rigid-body model
(rtctl.model.dynamics with Robot.rigid_bodies()).  With an exact model the error
obeys e'' + Kv e' + Kp e = 0 on every joint.  Friction compensation, when
enabled, adds f = fv dq_d + fc sign(dq_d) from the robot's friction values;
it is evaluated at the reference velocity because sign() of a measured,
quantized velocity chatters around zero.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.control.base import Controller
from rtctl.control.pid import MAX_GAIN, per_joint
from rtctl.model.dynamics import rigid_body_terms, work_array
from rtctl.model.schema import param
from rtctl.model.trajectory import REF_DDQ, REF_DQ, REF_Q


@dataclass(frozen=True)
class Params:
    kp: tuple[float, ...] = param(doc="position gain per joint (natural frequency squared)", unit="1/s^2", ge=0,
                                  le=MAX_GAIN)
    kv: tuple[float, ...] = param(doc="velocity gain per joint (twice damping times frequency)", unit="1/s", ge=0,
                                  le=MAX_GAIN)
    friction_compensation: bool = param(False, doc="add fv dq_d + fc sign(dq_d) from the robot's friction values")


@njit(cache=True)
def computed_torque_step(q, dq, ref, tau, kp, kv, body, g, fv, fc, M, acc, work):
    rigid_body_terms(q, dq, body, g, M, tau, work)   # M(q); tau <- C dq + g
    n = q.shape[0]
    for i in range(n):
        acc[i] = ref[i, REF_DDQ] + kv[i] * (ref[i, REF_DQ] - dq[i]) + kp[i] * (ref[i, REF_Q] - q[i])
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * acc[j]
        tau[i] += s + fv[i] * ref[i, REF_DQ] + fc[i] * np.sign(ref[i, REF_DQ])


class ComputedTorque(Controller):
    """Centralized, model-based: full inverse dynamics plus PD on the error."""

    name = "computed_torque"
    decentralized = False
    model_based = True
    Params = Params

    def __init__(self, robot, params: Params, period: float):
        super().__init__(robot, params, period)
        n = self.n_joints
        self.kp = per_joint(params.kp, "controller.kp", n)
        self.kv = per_joint(params.kv, "controller.kv", n)
        self.body = robot.rigid_bodies()
        on = params.friction_compensation
        self.fv = robot.viscous().astype(float) if on else np.zeros(n)
        self.fc = robot.coulomb().astype(float) if on else np.zeros(n)
        self.M = np.zeros((n, n))
        self.acc = np.zeros(n)
        self.work = work_array(n)

    def reset(self) -> None:
        """Memoryless: nothing to reset."""

    def step(self, q, dq, ref, tau) -> None:
        computed_torque_step(q, dq, ref, tau, self.kp, self.kv, self.body, self.robot.gravity,
                             self.fv, self.fc, self.M, self.acc, self.work)
