"""Rigid-body model of the planar arm: M(q), C(q, dq) dq and g(q).

Written for any number of links, as Numba kernels that allocate nothing.
``body`` is :meth:`rtctl.robot.Robot.rigid_bodies` (per link: length, com,
mass, inertia) and ``g`` the gravitational acceleration.  Angles are relative
joint angles measured from the downward vertical, so the centre of mass of
link i sits at  sum_{j<i} l_j u(th_j) + lc_i u(th_i),  u(th) = (sin th, -cos th),
th_i = q_0 + ... + q_i.

Kane's form is used: with Jv_i the Jacobian of link i's centre of mass,
M = sum_i m_i Jv_i^T Jv_i + I_i Jw_i^T Jw_i and C dq = sum_i m_i Jv_i^T (dJv_i dq);
in the plane the rotational part adds no velocity term.
These kernels serve the analytic plant and the model-based baselines; the
decentralized controllers never import this module.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

LENGTH, COM, MASS, INERTIA = 0, 1, 2, 3


@njit(cache=True)
def _theta(q, j):
    s = 0.0
    for m in range(j + 1):
        s += q[m]
    return s


@njit(cache=True)
def _jv(q, body, i, k):
    """d(centre of mass of link i)/dq_k as (x, y); zero for k > i."""
    if k > i:
        return 0.0, 0.0
    x = 0.0
    y = 0.0
    for j in range(k, i):
        th = _theta(q, j)
        x += body[j, LENGTH] * math.cos(th)
        y += body[j, LENGTH] * math.sin(th)
    th = _theta(q, i)
    x += body[i, COM] * math.cos(th)
    y += body[i, COM] * math.sin(th)
    return x, y


@njit(cache=True)
def mass_matrix(q, body, M):
    """Fill M (n, n) with the joint-space inertia matrix at q."""
    n = q.shape[0]
    for a in range(n):
        for b in range(a, n):
            s = 0.0
            for i in range(b, n):  # links moved by both joints a and b
                xa, ya = _jv(q, body, i, a)
                xb, yb = _jv(q, body, i, b)
                s += body[i, MASS] * (xa * xb + ya * yb) + body[i, INERTIA]
            M[a, b] = s
            M[b, a] = s


@njit(cache=True)
def _centripetal(q, dq, body, i):
    """Acceleration of link i's centre of mass when ddq = 0, as (x, y)."""
    x = 0.0
    y = 0.0
    w = 0.0
    for j in range(i + 1):
        w += dq[j]
        th = _theta(q, j)
        r = body[j, COM] if j == i else body[j, LENGTH]
        # d2/dt2 of r u(th) with th'' = 0 is -r th'^2 u(th)
        x -= r * w * w * math.sin(th)
        y += r * w * w * math.cos(th)
    return x, y


@njit(cache=True)
def gravity_torque(q, body, g, out):
    """Fill out (n,) with g(q): the torque that holds the arm still at q."""
    n = q.shape[0]
    for k in range(n):
        s = 0.0
        for i in range(k, n):
            _, y = _jv(q, body, i, k)
            s += body[i, MASS] * g * y
        out[k] = s


@njit(cache=True)
def bias_torque(q, dq, body, g, out):
    """Fill out (n,) with C(q, dq) dq + g(q)."""
    n = q.shape[0]
    gravity_torque(q, body, g, out)
    for i in range(n):
        ax, ay = _centripetal(q, dq, body, i)
        for k in range(i + 1):
            x, y = _jv(q, body, i, k)
            out[k] += body[i, MASS] * (x * ax + y * ay)


def kinetic_energy(q, dq, body) -> float:
    """0.5 dq^T M(q) dq, for energy checks in tests and tools."""
    M = np.empty((q.shape[0], q.shape[0]))
    mass_matrix(q, body, M)
    return 0.5 * float(dq @ M @ dq)


def potential_energy(q, body, g) -> float:
    """Sum of m_i g y_i with y measured upwards from the base."""
    pe = 0.0
    th = 0.0
    y = 0.0
    for i in range(q.shape[0]):
        th += q[i]
        pe += body[i, MASS] * g * (y - body[i, COM] * math.cos(th))
        y -= body[i, LENGTH] * math.cos(th)
    return pe
