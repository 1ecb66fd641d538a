"""Rigid-body model of the planar arm: M(q), C(q, dq) dq and g(q).

Written for any number of links, as Numba kernels that allocate nothing.
``body`` is :meth:`rtctl.model.robot.Robot.rigid_bodies` (per link: length, com,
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
COS, SIN, OMEGA, JX, JY, WORK_ROWS = 0, 1, 2, 3, 4, 5


def work_array(n_joints: int) -> np.ndarray:
    """Scratch space for :func:`rigid_body_terms`, made once per user."""
    return np.zeros((WORK_ROWS, n_joints))


@njit(cache=True)
def rigid_body_terms(q, dq, body, g, M, h, work):
    """Fill M (n, n) with M(q) and h (n,) with C(q, dq) dq + g(q).

    Each link's absolute angle th_j, its cos and sin and its absolute rate
    w_j are computed once into ``work`` (see :func:`work_array`); then, link
    by link, Jv_i's columns are accumulated from the centre of mass back to
    the base, so the whole evaluation is O(n^2) trigonometry-free products.
    """
    n = q.shape[0]
    th = 0.0
    w = 0.0
    for j in range(n):
        th += q[j]
        w += dq[j]
        work[COS, j] = math.cos(th)
        work[SIN, j] = math.sin(th)
        work[OMEGA, j] = w
    for a in range(n):
        h[a] = 0.0
        for b in range(n):
            M[a, b] = 0.0
    for i in range(n):
        # acceleration of link i's centre of mass when ddq = 0: -r w^2 u(th) per segment
        ax = 0.0
        ay = 0.0
        for j in range(i + 1):
            r = body[j, COM] if j == i else body[j, LENGTH]
            w2 = work[OMEGA, j] * work[OMEGA, j]
            ax -= r * w2 * work[SIN, j]
            ay += r * w2 * work[COS, j]
        # Jv_i[:, k] = sum_{k <= j < i} l_j u'(th_j) + lc_i u'(th_i), u' = (cos, sin)
        jx = body[i, COM] * work[COS, i]
        jy = body[i, COM] * work[SIN, i]
        for k in range(i, -1, -1):
            if k < i:
                jx += body[k, LENGTH] * work[COS, k]
                jy += body[k, LENGTH] * work[SIN, k]
            work[JX, k] = jx
            work[JY, k] = jy
        m = body[i, MASS]
        for a in range(i + 1):
            for b in range(a, i + 1):
                M[a, b] += m * (work[JX, a] * work[JX, b] + work[JY, a] * work[JY, b]) + body[i, INERTIA]
            # centripetal/Coriolis part m Jv^T a_c, and gravity m g dy/dq
            h[a] += m * (work[JX, a] * ax + work[JY, a] * ay) + m * g * work[JY, a]
    for a in range(n):
        for b in range(a):
            M[a, b] = M[b, a]


@njit(cache=True)
def gravity_torque(q, body, g, out):
    """Fill out (n,) with g(q): the torque that holds the arm still at q."""
    n = q.shape[0]
    for k in range(n):
        out[k] = 0.0
    th = 0.0
    for i in range(n):
        th += q[i]
        # a rise of link i's centre of mass with q_k, for every k <= i
        th_j = 0.0
        for j in range(i + 1):
            th_j += q[j]
            r = body[i, COM] if j == i else body[j, LENGTH]
            dy = body[i, MASS] * g * r * math.sin(th_j)
            for k in range(j + 1):
                out[k] += dy


def kinetic_energy(q, dq, body) -> float:
    """0.5 dq^T M(q) dq, for energy checks in tests and tools."""
    n = q.shape[0]
    M, h = np.empty((n, n)), np.empty(n)
    rigid_body_terms(q, dq, body, 0.0, M, h, work_array(n))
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
