"""Motion profiles: the smooth moves the loop plays besides the trajectory.

Two kinds, both a polynomial in time per joint with continuous position,
velocity and acceleration at both ends (so the reference the controller
follows never jumps, and neither does its torque):

- a **move** from rest at ``q0`` to ``(q1, v1, a1)`` (the start of a trajectory,
  or a pose at rest): the quintic that matches position, velocity and
  acceleration at both ends (the minimum-jerk move when both ends are at rest);
- a **stop** from ``(q0, v0, a0)`` to rest wherever that ends: the quartic with
  ``v(T) = a(T) = 0``.  From ``a0 = 0`` its velocity is ``v0 (1 - 3s^2 + 2s^3)``,
  ``s = t/T``: it decelerates hardest, ``1.5 v0 / T``, at ``s = 1/2``.

Every joint of one profile shares its duration T, the shortest (to within
0.1 %) for which every joint stays within its speed and acceleration limits
(sampled at PEAK_SAMPLES points, 0.5 % inside the limits): the joints arrive together, so the arm's
path is the straight line in joint space that the operator would expect.

A profile's coefficients are a preallocated (n, 6) array, ``q(t) = sum c_j t^j``;
the kernels allocate nothing.
"""
from __future__ import annotations

import math

from numba import njit

N_COEFFS = 6
PEAK_SAMPLES = 64
# A peak between two samples can pass the limit by up to 0.1 % (measured on 300 random moves):
# the samples are held 0.5 % inside it.
SAMPLED = 0.995
MAX_DURATION = 3600.0    # s: a move slower than this is a mistake in its limits
MOVE, STOP = 0, 1        # the kinds


@njit(cache=True)
def _move_coeffs(q0, q1, v1, a1, T, c):
    """c = the quintic from rest at q0 to (q1, v1, a1) in T (s > 0)."""
    d = q1 - q0
    c[0] = q0
    c[1] = 0.0
    c[2] = 0.0
    c[3] = (20.0 * d - 8.0 * v1 * T + a1 * T * T) / (2.0 * T ** 3)
    c[4] = (-30.0 * d + 14.0 * v1 * T - 2.0 * a1 * T * T) / (2.0 * T ** 4)
    c[5] = (12.0 * d - 6.0 * v1 * T + a1 * T * T) / (2.0 * T ** 5)


@njit(cache=True)
def _stop_coeffs(q0, v0, a0, T, c):
    """c = the quartic from (q0, v0, a0) to rest (v = a = 0) in T (s > 0)."""
    c[0] = q0
    c[1] = v0
    c[2] = 0.5 * a0
    c[3] = -(2.0 * a0 / 3.0) / T - v0 / (T * T)
    c[4] = (v0 + 0.5 * a0 * T) / (2.0 * T ** 3)
    c[5] = 0.0


@njit(cache=True)
def _within(c, T, vmax, amax):
    """True if the polynomial c stays within |v| <= vmax and |a| <= amax on [0, T] (sampled)."""
    for s in range(PEAK_SAMPLES + 1):
        t = T * s / PEAK_SAMPLES
        v = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])))
        a = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]))
        if abs(v) > SAMPLED * vmax or abs(a) > SAMPLED * amax:
            return False
    return True


@njit(cache=True)
def _fits(kind, q0, v0, a0, q1, v1, a1, vmax, amax, T, c):
    """Fill c for every joint with duration T; True if every joint is within its limits."""
    ok = True
    for i in range(q0.shape[0]):
        if kind == 0:
            _move_coeffs(q0[i], q1[i], v1[i], a1[i], T, c[i])
        else:
            _stop_coeffs(q0[i], v0[i], a0[i], T, c[i])
        if not _within(c[i], T, vmax[i], amax[i]):
            ok = False
    return ok


@njit(cache=True)
def _plan(kind, q0, v0, a0, q1, v1, a1, vmax, amax, c):
    """The shortest common duration within the limits (module doc), c filled for it; -1.0 if even
    MAX_DURATION is not enough (a target velocity beyond the speed limit, say)."""
    hi = 1e-3
    while not _fits(kind, q0, v0, a0, q1, v1, a1, vmax, amax, hi, c):
        hi *= 2.0
        if hi > MAX_DURATION:
            return -1.0
    lo = hi / 2.0
    while hi - lo > 1e-3 * hi:
        mid = 0.5 * (lo + hi)
        if _fits(kind, q0, v0, a0, q1, v1, a1, vmax, amax, mid, c):
            hi = mid
        else:
            lo = mid
    _fits(kind, q0, v0, a0, q1, v1, a1, vmax, amax, hi, c)
    return hi


@njit(cache=True)
def _standing(q0, c):
    """c = standing still at q0; its duration, 0.0."""
    for i in range(q0.shape[0]):
        c[i, :] = 0.0
        c[i, 0] = q0[i]
    return 0.0


@njit(cache=True)
def plan_move(q0, q1, v1, a1, vmax, amax, c):
    """Duration (s) of the move from rest at q0 to (q1, v1, a1), c its coefficients; 0.0 when
    q0 == q1 and the target is at rest; -1.0 if no duration within MAX_DURATION fits."""
    moving = False
    for i in range(q0.shape[0]):
        if q0[i] != q1[i] or v1[i] != 0.0 or a1[i] != 0.0:
            moving = True
    if not moving:
        return _standing(q0, c)
    return _plan(0, q0, q0, q0, q1, v1, a1, vmax, amax, c)


@njit(cache=True)
def plan_stop(q0, v0, a0, amax, unlimited, c):
    """Duration (s) of the stop from (q0, v0, a0) to rest within |a| <= amax, c its coefficients
    (0.0 if already at rest).  ``unlimited``: an array of inf (a stop only slows down, from
    a0 = 0, and must never be refused for speed)."""
    moving = False
    for i in range(q0.shape[0]):
        if v0[i] != 0.0 or a0[i] != 0.0:
            moving = True
    if not moving:
        return _standing(q0, c)
    return _plan(1, q0, v0, a0, q0, q0, q0, unlimited, amax, c)


@njit(cache=True)
def stretch(kind, q0, v0, a0, q1, v1, a1, T, c):
    """c for every joint with the duration T (s > 0) given: a planned profile stretched to a whole
    number of ticks (kind 0 a move, 1 a stop; longer only lowers a rest-to-rest move's peaks)."""
    for i in range(q0.shape[0]):
        if kind == 0:
            _move_coeffs(q0[i], q1[i], v1[i], a1[i], T, c[i])
        else:
            _stop_coeffs(q0[i], v0[i], a0[i], T, c[i])


@njit(cache=True)
def evaluate(c, t):
    """(q, dq, ddq) of one joint's polynomial c at time t (s)."""
    q = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
    dq = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])))
    ddq = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]))
    return q, dq, ddq


def rest_to_rest_duration(distance: float, vmax: float, amax: float) -> float:
    """The quintic rest-to-rest move's duration in closed form (peak speed 15/8 d/T, peak
    acceleration 10/sqrt(3) d/T^2), for documentation and tests."""
    d = abs(distance)
    return max(15.0 / 8.0 * d / vmax, math.sqrt(10.0 / math.sqrt(3.0) * d / amax))
