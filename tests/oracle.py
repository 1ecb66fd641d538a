"""The exact two-link arm, as a yardstick for the simulated plants.

Written out from the textbook formulas (docs/plant.md) and
independent of :mod:`rtctl.model.dynamics`:

    M(q) ddq + C(q, dq) dq + g(q) + fv dq + fc sign(dq) = tau,

integrated by scipy's DOP853 at rtol = atol = 1e-11.  Coulomb friction
sticks: a joint whose velocity reaches zero stays at rest while the torque
needed to hold it is within fc, and breaks away, in the direction of that
torque, when it exceeds fc.  Both switches are located by solve_ivp's
events and the integration is restarted in the new mode.  Torque is held
constant over each control period (sample and hold), as a drive holds it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from rtctl.model.robot import Robot

STUCK = 0
RTOL = ATOL = 1e-11
MAX_SEGMENTS = 50  # friction mode switches within one period before giving up


@dataclass(frozen=True)
class TwoLinkArm:
    """Parameters of the two-link arm of docs/plant.md (SI units)."""

    l1: float
    lc1: float
    lc2: float
    m1: float
    m2: float
    I1: float
    I2: float
    g: float
    fv: tuple[float, float]
    fc: tuple[float, float]
    torque_limit: tuple[float, float]

    @classmethod
    def from_robot(cls, robot: Robot) -> TwoLinkArm:
        (l1, lc1, m1, I1), (_, lc2, m2, I2) = robot.rigid_bodies()
        return cls(l1, lc1, lc2, m1, m2, I1, I2, robot.gravity, tuple(robot.viscous()),
                   tuple(robot.coulomb()), tuple(robot.torque_limits()))

    def mass_matrix(self, q2: float) -> tuple[float, float, float]:
        """M11, M12 (= M21), M22 in kg m^2."""
        c2 = math.cos(q2)
        m11 = (self.m1 * self.lc1 ** 2 + self.m2 * (self.l1 ** 2 + self.lc2 ** 2 + 2 * self.l1 * self.lc2 * c2)
               + self.I1 + self.I2)
        m12 = self.m2 * (self.lc2 ** 2 + self.l1 * self.lc2 * c2) + self.I2
        m22 = self.m2 * self.lc2 ** 2 + self.I2
        return m11, m12, m22

    def bias(self, q1: float, q2: float, dq1: float, dq2: float) -> tuple[float, float]:
        """C(q, dq) dq + g(q) in Nm."""
        k = self.m2 * self.l1 * self.lc2 * math.sin(q2)
        c_dq1 = -k * dq2 * dq1 - k * (dq1 + dq2) * dq2
        c_dq2 = k * dq1 * dq1
        s12 = math.sin(q1 + q2)
        g1 = (self.m1 * self.lc1 + self.m2 * self.l1) * self.g * math.sin(q1) + self.m2 * self.lc2 * self.g * s12
        g2 = self.m2 * self.lc2 * self.g * s12
        return c_dq1 + g1, c_dq2 + g2

    def energy(self, y) -> float:
        """Kinetic plus potential energy (J), potential zero at the base."""
        q1, q2, dq1, dq2 = y
        m11, m12, m22 = self.mass_matrix(q2)
        kinetic = 0.5 * (m11 * dq1 ** 2 + 2 * m12 * dq1 * dq2 + m22 * dq2 ** 2)
        y1 = -self.lc1 * math.cos(q1)
        y2 = -self.l1 * math.cos(q1) - self.lc2 * math.cos(q1 + q2)
        return kinetic + self.g * (self.m1 * y1 + self.m2 * y2)

    def accelerations(self, y, tau, mode) -> tuple[float, float, float, float]:
        """ddq1, ddq2 (rad/s^2) and the holding torques lam1, lam2 (Nm) of
        the stuck joints (0 for sliding ones) in the friction ``mode``."""
        q1, q2, dq1, dq2 = y
        m11, m12, m22 = self.mass_matrix(q2)
        h1, h2 = self.bias(q1, q2, dq1, dq2)
        b1 = tau[0] - h1 - self.fv[0] * dq1
        b2 = tau[1] - h2 - self.fv[1] * dq2
        r1 = b1 - self.fc[0] * mode[0]
        r2 = b2 - self.fc[1] * mode[1]
        if mode[0] != STUCK and mode[1] != STUCK:
            det = m11 * m22 - m12 * m12
            return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det, 0.0, 0.0
        if mode[1] != STUCK:  # joint 1 held
            ddq2 = r2 / m22
            return 0.0, ddq2, b1 - m12 * ddq2, 0.0
        if mode[0] != STUCK:  # joint 2 held
            ddq1 = r1 / m11
            return ddq1, 0.0, 0.0, b2 - m12 * ddq1
        return 0.0, 0.0, b1, b2


class Oracle:
    """The arm's exact state, advanced one control period at a time."""

    def __init__(self, arm: TwoLinkArm, q0, dq0):
        self.arm = arm
        self.t = 0.0
        self.y = np.array([q0[0], q0[1], dq0[0], dq0[1]], dtype=float)
        # a joint with friction starts held if at rest, else sliding its way
        self.mode = [STUCK if v == 0.0 and fc > 0.0 else (-1 if v < 0 else 1) for v, fc in zip(dq0, arm.fc)]
        self._settle((0.0, 0.0))

    def advance(self, tau, dt: float) -> None:
        """Integrate dt seconds with joint torques tau (Nm) held, clamped to the limits."""
        lim = self.arm.torque_limit
        tau = (min(max(tau[0], -lim[0]), lim[0]), min(max(tau[1], -lim[1]), lim[1]))
        t_end = self.t + dt
        self._settle(tau)
        for _ in range(MAX_SEGMENTS):
            if t_end - self.t <= 1e-15:
                break
            joints, events = self._events()
            sol = solve_ivp(self._rhs, (self.t, t_end), self.y, method="DOP853", rtol=RTOL, atol=ATOL,
                            args=(tau,), events=events)
            if sol.status < 0:
                raise RuntimeError(sol.message)
            self.t = float(sol.t[-1])
            self.y = sol.y[:, -1].copy()
            if sol.status == 1:  # a mode ended
                fired = [j for j, times in zip(joints, sol.t_events) if len(times)]
                self._switch(fired, tau)
        else:
            raise RuntimeError(f"oracle: more than {MAX_SEGMENTS} friction mode switches in one period at t = {self.t}")
        self.t = t_end

    def _rhs(self, t, y, tau):
        ddq1, ddq2, _, _ = self.arm.accelerations(y, tau, self.mode)
        return [y[2], y[3], ddq1, ddq2]

    def _events(self):
        """The joints with friction and one terminal event for each: a
        sliding joint reaching zero velocity, or a stuck one needing more
        than fc to stay."""
        joints, events = [], []
        for j in range(2):
            fc = self.arm.fc[j]
            if fc == 0.0:
                continue
            if self.mode[j] == STUCK:
                def breakaway(t, y, tau, j=j, fc=fc):
                    return fc - abs(self.arm.accelerations(y, tau, self.mode)[2 + j])
                breakaway.direction = -1
                event = breakaway
            else:
                def stops(t, y, tau, j=j):
                    return y[2 + j]
                stops.direction = -self.mode[j]
                event = stops
            event.terminal = True
            joints.append(j)
            events.append(event)
        return joints, events

    def _switch(self, fired, tau) -> None:
        """At the end of a mode: a joint that stopped is held, one that broke
        away slides in the direction of its holding torque; then settle.
        (Forced here: at the located root the event value is zero only to
        rounding, so a sign test could miss the switch and find it again.)"""
        for j in fired:
            if self.mode[j] == STUCK:
                lam = self.arm.accelerations(self.y, tau, self.mode)[2 + j]
                self.mode[j] = 1 if lam > 0 else -1
            else:
                self.mode[j] = STUCK
                self.y[2 + j] = 0.0
        self._settle(tau)

    def _settle(self, tau) -> None:
        """Release, one at a time, the held joint whose holding torque most
        exceeds its fc, until every held joint holds (after a switch, and
        when the torque changes at a tick)."""
        for _ in range(2):
            lam = self.arm.accelerations(self.y, tau, self.mode)[2:]
            excess = [abs(lam[j]) - self.arm.fc[j] if self.mode[j] == STUCK else 0.0 for j in range(2)]
            worst = int(np.argmax(excess))
            if excess[worst] <= 0.0:
                return
            self.mode[worst] = 1 if lam[worst] > 0 else -1


def closed_loop(arm: TwoLinkArm, q0, dq0, period: float, n_ticks: int, control) -> np.ndarray:
    """Angles (n_ticks + 1, 2) at t_k = k period under sample-and-hold
    torques ``control(k, q, dq)`` computed from the exact state at t_k."""
    oracle = Oracle(arm, q0, dq0)
    out = np.empty((n_ticks + 1, 2))
    for k in range(n_ticks + 1):
        out[k] = oracle.y[:2]
        if k < n_ticks:
            oracle.advance(control(k, oracle.y[:2], oracle.y[2:]), period)
    return out
