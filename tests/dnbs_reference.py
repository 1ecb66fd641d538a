"""The DNBS equations in plain numpy, written from the paper, not from the kernels.

The test oracle for rtctl.control.dnbs.honn, rtctl.control.dnbs.ekf and rtctl.control.dnbs:
readable, allocating, slow.  Equation numbers are the paper's.  It takes the
controller's P(0) and kappa = rho / (2 g tau) as given (nets_from_controller);
tests of their own in test_dnbs.py check those two.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def honn_regressor(z, scale, exponents, offset=None):
    """S(z): S_l = prod_j tanh(c_j (z_j - o_j)) ** d_j(l)   (eqs. 3-4)."""
    z = np.asarray(z, dtype=float)
    if offset is not None:
        z = z - np.asarray(offset)
    s = np.tanh(np.asarray(scale) * z)                            # eq. 4
    return np.prod(s[None, :] ** np.asarray(exponents), axis=1)   # eq. 3


def ekf_step(w, P, H, e, q, r, eta):
    """One EKF training step (eqs. 14-16) with scalar output; returns new (w, P, K).

    q: Q's diagonal, one value (every node) or one per node."""
    M = 1.0 / (r + H @ P @ H)                        # eq. 15
    K = P @ H * M                                    # eq. 15
    w = w + eta * K * e                              # eq. 14
    P = P - np.outer(K, H) @ P + np.diag(np.broadcast_to(q, len(w)))  # eq. 16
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
    offset: np.ndarray | None = None
    error_rate_ticks: float = 0.0     # tau / T
    last_error: float = 0.0           # r(k-1) of the rate term, 0 before the first tick
    error_limit: float = np.inf
    q_terms: float | None = None      # Q of the non-constant nodes (None: q)
    leak_ticks: float = 0.0           # sigma T: the share of a term's weight lost per tick
    bound_terms: float = np.inf       # |w| of a term kept within this
    kappa: float = 1.0                # alpha: the look-ahead step's weight in r
    hold_band: float = -1.0           # alpha: no training at a standstill with |e1| <= this
    output_limit: float = np.inf
    saturated: float = 0.0            # -1, 0, 1: the output's side at its limit last tick (network 2)

    def raw_output(self, z):
        return self.w @ honn_regressor(z, self.scale, self.exponents, self.offset)   # eq. 24

    def output(self, z):
        return float(np.clip(self.raw_output(z), -self.output_limit, self.output_limit))

    def side(self, y):
        """-1, 0, 1: where y stands against +-output_limit."""
        return 1.0 if y >= self.output_limit else (-1.0 if y <= -self.output_limit else 0.0)

    def terms(self):
        """True for every node but the constant one."""
        return np.asarray(self.exponents).sum(axis=1) != 0

    def train(self, z, e, step=0.0, blocked=0.0, hold=False):
        """An EKF step on the filtered error g (e(k) + (tau / T)(r(k) - r(k-1))), e clipped to
        +-error_limit and r = e + step, after the terms' leak; with ``hold`` only r(k-1) is
        kept; no step if the filtered error has the sign of ``blocked``; then the terms'
        weights are kept within +-bound_terms."""
        e = np.clip(e, -self.error_limit, self.error_limit)
        r = e + step
        H = honn_regressor(z, self.scale, self.exponents, self.offset)   # H = dS^T w / dw = S
        filtered = e + self.error_rate_ticks * (r - self.last_error)
        self.last_error = r
        if hold:
            return
        self.w = np.where(self.terms(), self.w * (1.0 - self.leak_ticks), self.w)
        if blocked * filtered > 0:
            return
        q = np.where(self.terms(), self.q if self.q_terms is None else self.q_terms, self.q)   # Q's diagonal
        self.w, self.P, _ = ekf_step(self.w, self.P, H, self.error_gain * filtered, q, self.r, self.eta)
        self.w = np.where(self.terms(), np.clip(self.w, -self.bound_terms, self.bound_terms), self.w)


def joint_step(net1: Net, net2: Net, x1, x2, x1d, x1d_ahead, e2_sign=1.0, train_first=True, rate_ahead=False):
    """One joint's torque u(k) (eqs. 24-26); trains both networks in place.

    e2 = e2_sign * (alpha - x2): +1 the consistent sign, -1 the paper's x2 - alpha.
    rate_ahead: alpha's error-rate term differences e1 + kappa (x1d(k+2) - x1d(k)) instead of e1.
    """
    z1 = np.array([x1, x1d_ahead])             # eq. 25
    e1 = x1d - x1                              # eq. 26
    step1 = net1.kappa * (x1d_ahead - x1d) if rate_ahead else 0.0
    hold = x1d_ahead == x1d and abs(e1) <= net1.hold_band   # standstill: hold, do not hunt
    # anti-windup: u at its limit last tick (else alpha at its own) stops alpha's training outwards
    block1 = net2.saturated if net2.saturated != 0 else net1.side(net1.raw_output(z1))
    if train_first:
        net1.train(z1, e1, step1, block1, hold)
    alpha = net1.output(z1)                    # eq. 24
    z2 = np.array([x1, x2, alpha])             # eq. 25
    e2 = e2_sign * (alpha - x2)                # eq. 26
    block2 = net2.side(net2.raw_output(z2))
    if train_first:
        net2.train(z2, e2, 0.0, block2, hold)
    u = net2.output(z2)                        # eq. 24
    if not train_first:
        net1.train(z1, e1, step1, block1, hold)
        net2.train(z2, e2, 0.0, block2, hold)
    net2.saturated = net2.side(u)
    return u


def nets_from_controller(c, i):
    """Joint i's two networks of a rtctl DNBS controller ``c``, copied into this oracle."""
    out = []
    for bank, cfg in ((c.alpha, c.params.joints[i].alpha), (c.u, c.params.joints[i].u)):
        n = bank.L[i]
        out.append(Net(w=bank.W[i, :n].copy(), P=bank.P[i, :n, :n].copy(), exponents=bank.E[i, :n],
                       scale=bank.C[i].copy(), q=cfg.q, r=cfg.r, eta=cfg.eta, error_gain=cfg.error_gain,
                       offset=np.zeros(len(bank.C[i])) if cfg.offset is None else np.array(cfg.offset, dtype=float),
                       error_rate_ticks=cfg.error_rate / c.period, last_error=float(bank.last[i, 0]),
                       error_limit=np.inf if cfg.error_limit is None else cfg.error_limit,
                       output_limit=np.inf if cfg.output_limit is None else cfg.output_limit, q_terms=cfg.q_terms,
                       leak_ticks=cfg.leak_terms * c.period,
                       bound_terms=np.inf if cfg.bound_terms is None else cfg.bound_terms,
                       hold_band=-1.0 if cfg.hold_band is None else cfg.hold_band,
                       kappa=(1.0 if cfg.feedforward is None
                              else cfg.feedforward / (2 * cfg.error_gain * cfg.error_rate)),
                       saturated=float(bank.hyper[i, -1])))
    return out


class ReferenceDNBS:
    """Every joint of a DNBS controller, stepped by this oracle (for comparisons and the benchmark)."""

    def __init__(self, c):
        self.nets = [nets_from_controller(c, i) for i in range(c.n_joints)]
        self.e2_sign = 1.0 if c.params.e2_sign == "consistent" else -1.0
        self.train_first = c.params.train_first
        self.rate_ahead = c.params.e1_rate == "ahead"

    def step(self, q, dq, ref):
        """Torques (N,) for measurements q, dq and reference rows ref (columns of rtctl.model.trajectory)."""
        return np.array([joint_step(n1, n2, q[i], dq[i], ref[i, 0], ref[i, 3], self.e2_sign, self.train_first,
                                    self.rate_ahead)
                         for i, (n1, n2) in enumerate(self.nets)])
