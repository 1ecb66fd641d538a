"""The DNBS equations in plain numpy, written from the paper, not from the kernels.

The test oracle for rtctl.honn, rtctl.ekf and rtctl.controllers.dnbs:
readable, allocating, slow.  Equation numbers are the paper's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def honn_regressor(z, scale, exponents):
    """S(z): S_l = prod_j tanh(c_j z_j) ** d_j(l)   (eqs. 3-4)."""
    s = np.tanh(np.asarray(scale) * np.asarray(z))                # eq. 4
    return np.prod(s[None, :] ** np.asarray(exponents), axis=1)   # eq. 3


def ekf_step(w, P, H, e, q, r, eta):
    """One EKF training step (eqs. 14-16) with scalar output; returns new (w, P, K)."""
    M = 1.0 / (r + H @ P @ H)                        # eq. 15
    K = P @ H * M                                    # eq. 15
    w = w + eta * K * e                              # eq. 14
    P = P - np.outer(K, H) @ P + q * np.eye(len(w))  # eq. 16
    return w, P, K


@dataclass
class Net:
    """One network's memory and settings."""
    w: np.ndarray
    P: np.ndarray
    exponents: np.ndarray
    scale: np.ndarray
    q: float
    r: float
    eta: float
    error_gain: float = 1.0

    def output(self, z):
        return self.w @ honn_regressor(z, self.scale, self.exponents)   # eq. 24

    def train(self, z, e):
        H = honn_regressor(z, self.scale, self.exponents)   # H = dS^T w / dw = S
        self.w, self.P, _ = ekf_step(self.w, self.P, H, self.error_gain * e, self.q, self.r, self.eta)


def joint_step(net1: Net, net2: Net, x1, x2, x1d, x1d_ahead, e2_sign=1.0, train_first=True):
    """One joint's torque u(k) (eqs. 24-26); trains both networks in place.

    e2 = e2_sign * (alpha - x2): +1 the consistent sign, -1 the paper's x2 - alpha.
    """
    z1 = np.array([x1, x1d_ahead])             # eq. 25
    e1 = x1d - x1                              # eq. 26
    if train_first:
        net1.train(z1, e1)
    alpha = net1.output(z1)                    # eq. 24
    z2 = np.array([x1, x2, alpha])             # eq. 25
    e2 = e2_sign * (alpha - x2)                # eq. 26
    if train_first:
        net2.train(z2, e2)
    u = net2.output(z2)                        # eq. 24
    if not train_first:
        net1.train(z1, e1)
        net2.train(z2, e2)
    return u


def nets_from_controller(c, i):
    """Joint i's two networks of a rtctl DNBS controller ``c``, copied into this oracle."""
    out = []
    for bank, cfg in ((c.alpha, c.params.joints[i].alpha), (c.u, c.params.joints[i].u)):
        n = bank.L[i]
        out.append(Net(w=bank.W[i, :n].copy(), P=bank.P[i, :n, :n].copy(), exponents=bank.E[i, :n],
                       scale=bank.C[i].copy(), q=cfg.q, r=cfg.r, eta=cfg.eta, error_gain=cfg.error_gain))
    return out


class ReferenceDNBS:
    """Every joint of a DNBS controller, stepped by this oracle (for comparisons and the benchmark)."""

    def __init__(self, c):
        self.nets = [nets_from_controller(c, i) for i in range(c.n_joints)]
        self.e2_sign = 1.0 if c.params.e2_sign == "consistent" else -1.0
        self.train_first = c.params.train_first

    def step(self, q, dq, ref):
        """Torques (N,) for measurements q, dq and reference rows ref (columns of rtctl.trajectory)."""
        return np.array([joint_step(n1, n2, q[i], dq[i], ref[i, 0], ref[i, 3], self.e2_sign, self.train_first)
                         for i, (n1, n2) in enumerate(self.nets)])
