"""A bank of DNBS networks: one per joint, packed into the arrays of :mod:`rtctl.control.dnbs.layout`."""
from __future__ import annotations

import numpy as np

from rtctl.control.dnbs.honn import term_set
from rtctl.control.dnbs.layout import (
    HYPER_CLIPS,
    HYPER_LAST,
    HYPER_SAT,
    IN_OFFSET,
    IN_ROWS,
    IN_SCALE,
    IN_TANH,
    IN_Z,
    NODE_BOUND,
    NODE_K,
    NODE_LEAK,
    NODE_Q,
    NODE_ROWS,
    NODE_S,
)
from rtctl.control.dnbs.params import Network
from rtctl.model.errors import ConfigError


def network_exponents(net: Network, n_inputs: int, key: str) -> np.ndarray:
    """The (L, p) exponent matrix of a network's config; ConfigError names ``key``."""
    if net.exponents is None:
        return term_set(net.terms, n_inputs)
    for row, exps in enumerate(net.exponents):
        if len(exps) != n_inputs:
            raise ConfigError(f"{key}.exponents[{row}]: {len(exps)} exponents given, "
                              f"the network has {n_inputs} inputs")
        if min(exps) < 0:
            raise ConfigError(f"{key}.exponents[{row}]: exponents must be >= 0, got {list(exps)}")
    return np.array(net.exponents, dtype=np.int64)


def network_scale(net: Network, n_inputs: int, key: str) -> np.ndarray:
    """The per-input tanh scales c_j of a network's config."""
    return _per_input(net.scale, 1.0, n_inputs, key + ".scale")


def network_offset(net: Network, n_inputs: int, key: str) -> np.ndarray:
    """The per-input offsets o_j of a network's config."""
    return _per_input(net.offset, 0.0, n_inputs, key + ".offset")


def _per_input(values, default: float, n_inputs: int, key: str) -> np.ndarray:
    if values is None:
        return np.full(n_inputs, default)
    if len(values) != n_inputs:
        raise ConfigError(f"{key}: {len(values)} values given, the network has {n_inputs} inputs")
    return np.array(values, dtype=float)


def _kappa(net: Network, key: str) -> float:
    """kappa of the look-ahead step in alpha's rate term (see Network.feedforward)."""
    if net.feedforward is None:
        return 1.0
    if net.error_rate == 0.0:
        raise ConfigError(f"{key}.feedforward: needs an error_rate > 0 (the rate term carries it)")
    return net.feedforward / (2.0 * net.error_gain * net.error_rate)


class Bank:
    """One network per joint (all the alpha networks, or all the u networks),
    padded to the largest term set so every array is allocated once."""

    def __init__(self, nets: list[Network], n_inputs: int, keys: list[str], period: float):
        exps = [network_exponents(net, n_inputs, key) for net, key in zip(nets, keys)]
        n, lmax = len(nets), max(e.shape[0] for e in exps)
        self.nets = nets
        self.L = np.array([e.shape[0] for e in exps], dtype=np.int64)
        self.E = np.zeros((n, lmax, n_inputs), dtype=np.int64)
        for i, e in enumerate(exps):
            self.E[i, :e.shape[0]] = e
        # packed so that a tick passes few arrays (call overhead); the names are views
        self.X = np.zeros((n, IN_ROWS, n_inputs))
        self.X[:, IN_SCALE] = [network_scale(net, n_inputs, key) for net, key in zip(nets, keys)]
        self.X[:, IN_OFFSET] = [network_offset(net, n_inputs, key) for net, key in zip(nets, keys)]
        self.C, self.O, self.Z, self.T = (self.X[:, k] for k in (IN_SCALE, IN_OFFSET, IN_Z, IN_TANH))
        self.hyper = np.array([[net.q, net.r, net.eta, net.error_gain, net.error_rate / period,
                                np.inf if net.error_limit is None else net.error_limit,
                                np.inf if net.output_limit is None else net.output_limit,
                                _kappa(net, key), -1.0 if net.hold_band is None else net.hold_band,
                                0.0, 0.0, 0.0] for net, key in zip(nets, keys)])
        self.last = self.hyper[:, HYPER_LAST:HYPER_LAST + 1]
        self.W = np.zeros((n, lmax))
        self.P = np.zeros((n, lmax, lmax))
        self.W0 = np.zeros((n, lmax))
        self.P0 = np.zeros((n, lmax))
        self.N = np.zeros((n, NODE_ROWS, lmax))
        self.S, self.K, self.Q, self.leak, self.bound = (
            self.N[:, k] for k in (NODE_S, NODE_K, NODE_Q, NODE_LEAK, NODE_BOUND))
        self.bound[:] = np.inf
        for i, net in enumerate(nets):   # per node: the constant node's value, or the terms'
            n_i = self.L[i]
            constant = self.E[i, :n_i].sum(axis=1) == 0
            self.P0[i, :n_i] = np.where(constant, net.p0, net.p0 if net.p0_terms is None else net.p0_terms)
            self.Q[i, :n_i] = np.where(constant, net.q, net.q if net.q_terms is None else net.q_terms)
            self.leak[i, :n_i] = np.where(constant, 0.0, net.leak_terms * period)
            self.bound[i, :n_i] = np.where(constant, np.inf, np.inf if net.bound_terms is None else net.bound_terms)

    def clips(self) -> list[int]:
        """Per joint, the steps since the last reset whose output was at its output limit."""
        return [int(x) for x in self.hyper[:, HYPER_CLIPS]]

    def args(self):
        return self.L, self.W, self.P, self.E, self.X, self.hyper, self.N

    def restart_integrators(self) -> None:
        """The constant nodes back to their initial weight and variance, uncorrelated with
        the terms, and no error memory: what a start at rest needs of them."""
        for i in range(len(self.nets)):
            n = self.L[i]
            for c in np.flatnonzero(self.E[i, :n].sum(axis=1) == 0):
                self.W[i, c] = self.W0[i, c]
                self.P[i, c, :n] = 0.0
                self.P[i, :n, c] = 0.0
                self.P[i, c, c] = self.P0[i, c]
        self.hyper[:, HYPER_LAST:] = 0.0

    def reset(self) -> None:
        self.W[:] = self.W0
        self.last[:] = 0.0    # at rest on the reference: no error before tick 0
        self.hyper[:, HYPER_SAT] = 0.0
        self.hyper[:, HYPER_CLIPS] = 0.0
        self.P[:] = 0.0
        for i in range(len(self.nets)):
            self.P[i, :self.L[i], :self.L[i]] = np.diag(self.P0[i, :self.L[i]])  # P(0) diagonal
