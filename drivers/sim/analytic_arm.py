"""The exact model as a plant (backend ``analytic``): M(q) ddq + C(q, dq) dq + g(q) + f(dq) = tau.

Integrated by classical Runge-Kutta (RK4) over ``substeps`` equal steps per
period, with the rigid-body terms from :mod:`rtctl.model.dynamics`, viscous
friction fv dq and Coulomb friction that sticks.

Stick-slip.  Each joint with fc > 0 is in one of three modes: sliding up
(+1, friction -fc), sliding down (-1, friction +fc) or stuck (0, velocity
held at zero by whatever friction torque lam it takes, |lam| <= fc).  Within
a mode the dynamics are smooth, so RK4 keeps its fourth order; a mode ends
when a sliding joint's velocity reaches zero or a stuck joint's holding
torque exceeds fc.  The step in which that happens is bisected to locate
the instant, the mode is switched there (see :func:`_settle`) and the rest
of the step is integrated in the new mode.  Torques change at tick
boundaries, so modes are re-settled at the start of every period.

Everything runs in Numba kernels on buffers made once in ``__init__``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.drivers.sim.driver import MAX_SUBSTEPS, PlantOptions, SimulatedDriver
from rtctl.model.dynamics import WORK_ROWS as DYN_ROWS
from rtctl.model.dynamics import rigid_body_terms
from rtctl.model.robot import Robot
from rtctl.model.schema import param

STUCK = 0
MAX_EVENTS_PER_STEP = 8   # mode switches located within one substep, then the rest is taken as is
BISECTIONS = 32           # locates a switch to 2^-32 of a substep (well below 1 ns)

# rows of the work array; rows DYN onwards are rigid_body_terms' scratch
QT, DQT, Q1, DQ1, BIAS, DDQ, LAM, SUM_Q, SUM_DQ, DYN = range(10)
WORK_ROWS = DYN + DYN_ROWS


@dataclass(frozen=True)
class AnalyticPlantOptions(PlantOptions):
    substeps: int = param(1, doc="RK4 steps per control period", ge=1, le=MAX_SUBSTEPS)


@njit(cache=True)
def _solve_spd(A, x):
    """Solve A y = x for symmetric positive definite A, in place (A is
    overwritten by its Cholesky factor, x by y)."""
    n = x.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        d = np.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    for i in range(n):
        s = x[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]


@njit(cache=True)
def _accel(q, dq, tau, mode, body, g, fv, fc, w, M, A):
    """Joint accelerations into w[DDQ] and, for stuck joints, the friction
    torque that holds them into w[LAM] (Nm; 0 for sliding joints).

    Stuck joints are removed from the system (ddq = 0); the sliding ones
    solve M_ff ddq_f = tau_f - (C dq + g)_f - fv dq_f - fc_f mode_f.
    """
    n = q.shape[0]
    b = w[BIAS]
    ddq = w[DDQ]
    lam = w[LAM]
    rigid_body_terms(q, dq, body, g, M, b, w[DYN:])
    for i in range(n):
        b[i] = tau[i] - b[i] - fv[i] * dq[i]
    for i in range(n):
        for j in range(n):
            A[i, j] = 0.0 if (mode[i] == STUCK or mode[j] == STUCK) else M[i, j]
        if mode[i] == STUCK:
            A[i, i] = 1.0
            ddq[i] = 0.0
        else:
            ddq[i] = b[i] - fc[i] * mode[i]
    _solve_spd(A, ddq)
    for i in range(n):
        lam[i] = 0.0
        if mode[i] == STUCK:
            s = b[i]
            for j in range(n):
                s -= M[i, j] * ddq[j]
            lam[i] = s


@njit(cache=True)
def _rk4(q, dq, dt, tau, mode, body, g, fv, fc, w, M, A):
    """One RK4 step of dt seconds from (q, dq) into w[Q1], w[DQ1]."""
    n = q.shape[0]
    qt, dqt, ddq, sq, sv = w[QT], w[DQT], w[DDQ], w[SUM_Q], w[SUM_DQ]
    _accel(q, dq, tau, mode, body, g, fv, fc, w, M, A)
    for i in range(n):
        sq[i] = dq[i]
        sv[i] = ddq[i]
        qt[i] = q[i] + 0.5 * dt * dq[i]
        dqt[i] = dq[i] + 0.5 * dt * ddq[i]
    for stage in range(2):  # the two midpoint stages
        _accel(qt, dqt, tau, mode, body, g, fv, fc, w, M, A)
        for i in range(n):
            sq[i] += 2.0 * dqt[i]
            sv[i] += 2.0 * ddq[i]
            frac = 0.5 if stage == 0 else 1.0
            qt[i] = q[i] + frac * dt * dqt[i]
            dqt[i] = dq[i] + frac * dt * ddq[i]
    _accel(qt, dqt, tau, mode, body, g, fv, fc, w, M, A)
    q1, dq1 = w[Q1], w[DQ1]
    for i in range(n):
        q1[i] = q[i] + dt / 6.0 * (sq[i] + dqt[i])
        dq1[i] = dq[i] + dt / 6.0 * (sv[i] + ddq[i])


@njit(cache=True)
def _mode_ends(q, dq, tau, mode, body, g, fv, fc, w, M, A):
    """True if at (q, dq) a sliding joint has passed zero velocity or a
    stuck joint needs more than fc to stay stuck."""
    any_stuck = False
    for i in range(q.shape[0]):
        if mode[i] == STUCK:
            any_stuck = True
        elif fc[i] > 0.0 and mode[i] * dq[i] < 0.0:
            return True
    if not any_stuck:
        return False
    _accel(q, dq, tau, mode, body, g, fv, fc, w, M, A)
    for i in range(q.shape[0]):
        if mode[i] == STUCK and abs(w[LAM, i]) > fc[i]:
            return True
    return False


@njit(cache=True)
def _count_stuck(mode):
    k = 0
    for m in mode:
        if m == STUCK:
            k += 1
    return k


@njit(cache=True)
def _settle(q, dq, tau, mode, body, g, fv, fc, w, M, A):
    """Choose each joint's friction mode at an instant of mode change.

    Every sliding joint with friction whose velocity has just crossed zero
    is first held; then, one at a time, the held joint whose holding torque
    most exceeds its fc breaks away in the direction of that torque, and the
    others are re-checked, until every held joint holds.
    """
    n = q.shape[0]
    for i in range(n):
        if fc[i] > 0.0 and mode[i] * dq[i] < 0.0:
            mode[i] = STUCK
            dq[i] = 0.0
    if _count_stuck(mode) == 0:
        return
    for _ in range(n):
        _accel(q, dq, tau, mode, body, g, fv, fc, w, M, A)
        worst = -1
        worst_excess = 0.0
        for i in range(n):
            excess = abs(w[LAM, i]) - fc[i]
            if mode[i] == STUCK and excess > worst_excess:
                worst = i
                worst_excess = excess
        if worst < 0:
            return
        mode[worst] = 1 if w[LAM, worst] > 0.0 else -1


@njit(cache=True)
def _split_work(work, n):
    """The work rows, M and A, views of one (WORK_ROWS + 2 n, n) array."""
    return work[:WORK_ROWS], work[WORK_ROWS:WORK_ROWS + n], work[WORK_ROWS + n:]


@njit(cache=True)
def _advance_kernel(state, mode, tau, dt, substeps, body, g, friction, work):
    """Integrate state = [q, dq] in place over dt seconds with torques tau
    held.  ``friction`` is [fv, fc]; ``work`` holds the work rows, M and A.
    (Few, packed arguments: each one costs Numba's dispatcher time.)"""
    n = state.shape[1]
    q, dq = state[0], state[1]
    fv, fc = friction[0], friction[1]
    w, M, A = _split_work(work, n)
    _settle(q, dq, tau, mode, body, g, fv, fc, w, M, A)
    if _count_stuck(mode) == n:
        return  # nothing moves, so nothing changes until the torque does
    q1, dq1 = w[Q1], w[DQ1]
    h = dt / substeps
    for _ in range(substeps):
        left = h
        for attempt in range(MAX_EVENTS_PER_STEP):
            _rk4(q, dq, left, tau, mode, body, g, fv, fc, w, M, A)
            last = attempt == MAX_EVENTS_PER_STEP - 1
            if last or not _mode_ends(q1, dq1, tau, mode, body, g, fv, fc, w, M, A):
                q[:] = q1
                dq[:] = dq1
                break
            lo, hi = 0.0, 1.0
            for _ in range(BISECTIONS):
                mid = 0.5 * (lo + hi)
                _rk4(q, dq, mid * left, tau, mode, body, g, fv, fc, w, M, A)
                if _mode_ends(q1, dq1, tau, mode, body, g, fv, fc, w, M, A):
                    hi = mid
                else:
                    lo = mid
            _rk4(q, dq, hi * left, tau, mode, body, g, fv, fc, w, M, A)
            for i in range(n):
                q[i] = q1[i]
                dq[i] = dq1[i]
            _settle(q, dq, tau, mode, body, g, fv, fc, w, M, A)
            left *= 1.0 - hi


@njit(cache=True)
def _copy_state(state, q_out, dq_out):
    """One kernel call instead of two numpy copies (the tick is counted in microseconds)."""
    for i in range(state.shape[1]):
        q_out[i] = state[0, i]
        dq_out[i] = state[1, i]


class AnalyticArm:
    """The exact rigid-body model with stick-slip friction (see module doc):
    a :class:`rtctl.drivers.sim.physics.Physics` engine."""

    def __init__(self, robot: Robot, period: float, options: AnalyticPlantOptions):
        n = self.n_joints = robot.n_joints
        self.period, self.substeps = period, options.substeps
        self.substep = period / options.substeps
        self.body = robot.rigid_bodies()
        self.gravity = float(robot.gravity)
        self.fv, self.fc = robot.viscous(), robot.coulomb()
        self._friction = np.array([self.fv, self.fc])
        self._state = np.zeros((2, n))
        self._q, self._dq = self._state      # views, made once
        self._mode = np.ones(n, dtype=np.int64)
        self._work = np.zeros((WORK_ROWS + 2 * n, n))

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        self._q[:] = q0
        self._dq[:] = dq0
        # a joint with friction starts held if at rest, else sliding its way
        self._mode[:] = np.where(dq0 < 0.0, -1, 1)
        self._mode[(dq0 == 0.0) & (self.fc > 0.0)] = STUCK
        w, M, A = _split_work(self._work, self.n_joints)
        _settle(self._q, self._dq, np.zeros(self.n_joints), self._mode, self.body, self.gravity,
                self.fv, self.fc, w, M, A)

    def advance(self, tau: np.ndarray, dt: float) -> None:
        substeps = max(1, round(dt / self.substep))   # the same step length when periods were skipped
        _advance_kernel(self._state, self._mode, tau, dt, substeps, self.body,
                        self.gravity, self._friction, self._work)

    def state(self, q_out: np.ndarray, dq_out: np.ndarray) -> None:
        _copy_state(self._state, q_out, dq_out)

    def warmup(self) -> None:
        state, mode, work = self._state.copy(), self._mode.copy(), self._work.copy()
        _advance_kernel(state, mode, np.zeros(self.n_joints), self.period, self.substeps,
                        self.body, self.gravity, self._friction, work)
        _copy_state(state, state[0], state[1])


class AnalyticPlant(SimulatedDriver):
    """Backend ``analytic``: the simulated drives and encoders over :class:`AnalyticArm`."""

    Options = AnalyticPlantOptions
    Physics = AnalyticArm
