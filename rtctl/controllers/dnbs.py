"""Decentralized neural backstepping (DNBS), Garcia-Hernandez et al. 2011.

Decentralized and model-free: joint i's torque is computed from joint i's
angle x1, velocity x2 and reference alone, by two HONNs (rtctl.honn) trained
online by one EKF each (rtctl.ekf).  Per joint, per tick k (eqs. 24-26):

    alpha = w1^T S1(z1),  z1 = [x1(k), x1d(k+2)]         virtual control
    u     = w2^T S2(z2),  z2 = [x1(k), x2(k), alpha]     torque
    e1 = x1d(k) - x1(k)                                  trains network 1
    e2 = alpha - x2(k)  (or the paper's x2 - alpha)      trains network 2

each error times an error gain (its network's output units per error unit)
before the EKF (eqs. 14-16).  By default a network is trained on the tick's
error before its output is computed; ``train_first: false`` computes the
outputs from w(k) and trains after, the most literal reading of eq. 14.
:func:`dnbs_joint_step` is one joint's whole law and sees nothing of the
other joints; :func:`dnbs_step` only hands each joint its own slices.  The
choices the paper leaves open are in docs/dnbs.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.controllers.base import Controller
from rtctl.ekf import ekf_update
from rtctl.errors import ConfigError
from rtctl.honn import TERM_SETS, honn_features, honn_output, term_set
from rtctl.schema import param
from rtctl.trajectory import REF_AHEAD, REF_Q

E2_SIGNS = {"consistent": 1.0, "paper": -1.0}
"""e2 = sign * (alpha - x2): "consistent" trains u to raise x2 towards alpha;
"paper" is eq. 26 as printed, x2 - alpha, which trains it the other way."""

HYPER_Q, HYPER_R, HYPER_ETA, HYPER_GAIN = 0, 1, 2, 3
ALPHA_INPUTS, U_INPUTS = 2, 3


@dataclass(frozen=True)
class Network:
    """One HONN and its EKF (eqs. 3-4, 14-16)."""

    p0: float = param(doc="P(0): diagonal of the initial covariance (paper: 100)", gt=0)
    q: float = param(doc="Q: diagonal process noise added to P every tick (paper: 1000)", ge=0)
    r: float = param(doc="R: measurement noise; the Kalman gain is about P/R when R dominates "
                         "(paper: 1e12)", gt=0)
    eta: float = param(doc="eta: learning rate of eq. 14", ge=0, le=1)
    init_scale: float = param(doc="initial weights uniform in [-init_scale, init_scale] "
                                  "(paper: 'random', no scale given)", ge=0)
    error_gain: float = param(1.0, doc="multiplies the training error before the EKF, expressing it in "
                                       "the output's units (alpha: 1/s, u: Nm s/rad); the paper's is 1", gt=0)
    terms: str = param("degree2", doc="named term set: every product of tanh's of total degree <= d",
                       choices=TERM_SETS)
    exponents: tuple[tuple[int, ...], ...] | None = param(
        None, doc="explicit term set, one row of exponents per node (one per input); overrides terms",
        ge=0, min_len=1)
    scale: tuple[float, ...] | None = param(
        None, doc="per-input scale c_j in tanh(c_j z_j); none: 1 for every input, as in the paper",
        unit="1/input unit", gt=0)


@dataclass(frozen=True)
class JointNetworks:
    """Joint i's two networks."""

    alpha: Network = param(doc="network 1, the virtual control alpha; inputs [x1(k), x1d(k+2)] (rad, rad)")
    u: Network = param(doc="network 2, the torque u; inputs [x1(k), x2(k), alpha] (rad, rad/s, rad/s)")


@dataclass(frozen=True)
class Params:
    joints: tuple[JointNetworks, ...] = param(doc="per joint, from the base outwards", min_len=1)
    e2_sign: str = param("consistent", choices=tuple(E2_SIGNS),
                         doc="network 2's training error: 'consistent' alpha - x2, or 'paper' x2 - alpha "
                             "(eq. 26 as printed)")
    train_first: bool = param(True, doc="train on the tick's errors before computing alpha and u "
                                        "(false: outputs use w(k), as eq. 14 reads most literally)")
    seed: int = param(0, doc="seed of the random initial weights", ge=0)


@njit(cache=True)
def _train(w, P, S, e, hyper, K):
    """Eqs. 14-16 with H = S; the error enters in the network's output units."""
    ekf_update(w, P, S, hyper[HYPER_GAIN] * e, hyper[HYPER_Q], hyper[HYPER_R], hyper[HYPER_ETA], K)


@njit(cache=True)
def dnbs_joint_step(x1, x2, x1d, x1d_ahead, e2_sign, train_first,
                    w1, P1, E1, scale1, hyper1, z1, t1, S1, K1,
                    w2, P2, E2, scale2, hyper2, z2, t2, S2, K2):
    """Joint i's torque from joint i's scalars and its own networks only.

    w, P are updated in place (eq. 14, 16); z, t, S, K are scratch; on return
    S holds H = S(z) and K the Kalman gain of each network.  With
    ``train_first`` the tick's errors train the weights before they are used,
    so alpha and u already respond to e1(k), e2(k); otherwise the outputs use
    w(k) and the update makes w(k+1) for the next tick.
    """
    z1[0] = x1
    z1[1] = x1d_ahead
    honn_features(z1, scale1, E1, t1, S1)                # eq. 25
    e1 = x1d - x1                                        # eq. 26
    if train_first:
        _train(w1, P1, S1, e1, hyper1, K1)
    alpha = honn_output(w1, S1)                          # eq. 24
    z2[0] = x1
    z2[1] = x2
    z2[2] = alpha
    honn_features(z2, scale2, E2, t2, S2)                # eq. 25
    e2 = e2_sign * (alpha - x2)                          # eq. 26, sign per E2_SIGNS
    if train_first:
        _train(w2, P2, S2, e2, hyper2, K2)
    u = honn_output(w2, S2)                              # eq. 24
    if not train_first:
        _train(w1, P1, S1, e1, hyper1, K1)
        _train(w2, P2, S2, e2, hyper2, K2)
    return u


@njit(cache=True)
def dnbs_step(q, dq, ref, tau, e2_sign, train_first, L1, W1, P1, E1, C1, Y1, Z1, T1, S1, K1,
              L2, W2, P2, E2, C2, Y2, Z2, T2, S2, K2):
    """Every joint's torque: one dnbs_joint_step per joint, on its own slices.

    Network banks are padded to the largest term set: joint i's network 1
    is W1[i, :L1[i]], P1[i, :L1[i], :L1[i]], E1[i, :L1[i]] and so on; C holds
    the tanh scales, Y the hyperparameters [Q, R, eta, error gain].
    """
    for i in range(q.shape[0]):
        a = L1[i]
        b = L2[i]
        tau[i] = dnbs_joint_step(
            q[i], dq[i], ref[i, REF_Q], ref[i, REF_AHEAD], e2_sign, train_first,
            W1[i, :a], P1[i, :a, :a], E1[i, :a], C1[i], Y1[i], Z1[i], T1[i], S1[i, :a], K1[i, :a],
            W2[i, :b], P2[i, :b, :b], E2[i, :b], C2[i], Y2[i], Z2[i], T2[i], S2[i, :b], K2[i, :b])


@njit(cache=True)
def _all_finite(W1, P1, W2, P2):
    """True if no weight or covariance of any joint is NaN or infinite (one
    kernel call, as the loop asks every tick)."""
    for a in (W1.ravel(), P1.ravel(), W2.ravel(), P2.ravel()):
        for x in a:
            if not np.isfinite(x):
                return False
    return True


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
    if net.scale is None:
        return np.ones(n_inputs)
    if len(net.scale) != n_inputs:
        raise ConfigError(f"{key}.scale: {len(net.scale)} values given, the network has {n_inputs} inputs")
    return np.array(net.scale, dtype=float)


class _Bank:
    """One network per joint (all the alpha networks, or all the u networks),
    padded to the largest term set so every array is allocated once."""

    def __init__(self, nets: list[Network], n_inputs: int, keys: list[str]):
        exps = [network_exponents(net, n_inputs, key) for net, key in zip(nets, keys)]
        n, lmax = len(nets), max(e.shape[0] for e in exps)
        self.nets = nets
        self.L = np.array([e.shape[0] for e in exps], dtype=np.int64)
        self.E = np.zeros((n, lmax, n_inputs), dtype=np.int64)
        for i, e in enumerate(exps):
            self.E[i, :e.shape[0]] = e
        self.C = np.array([network_scale(net, n_inputs, key) for net, key in zip(nets, keys)])
        self.hyper = np.array([[net.q, net.r, net.eta, net.error_gain] for net in nets])
        self.W = np.zeros((n, lmax))
        self.P = np.zeros((n, lmax, lmax))
        self.W0 = np.zeros((n, lmax))
        self.Z = np.zeros((n, n_inputs))
        self.T = np.zeros((n, n_inputs))
        self.S = np.zeros((n, lmax))
        self.K = np.zeros((n, lmax))

    def args(self):
        return self.L, self.W, self.P, self.E, self.C, self.hyper, self.Z, self.T, self.S, self.K

    def reset(self) -> None:
        self.W[:] = self.W0
        self.P[:] = 0.0
        for i, net in enumerate(self.nets):
            self.P[i, :self.L[i], :self.L[i]] = net.p0 * np.eye(self.L[i])  # P(0) diagonal


class DNBS(Controller):
    """Decentralized neural backstepping: two EKF-trained HONNs per joint.

    Decentralized (joint i sees only its own q, dq and reference) and
    model-free (no rigid-body model, no robot parameter is read).  The
    torque is not clamped here: the driver clamps at the torque limits.
    Raises ConfigError if the configured joints, scales or exponents do not
    fit the robot.
    """

    name = "dnbs"
    decentralized = True
    model_based = False
    Params = Params

    def __init__(self, robot, params: Params, period: float):
        super().__init__(robot, params, period)
        if len(params.joints) != self.n_joints:
            raise ConfigError(f"controller.joints: {len(params.joints)} values given, "
                              f"the robot has {self.n_joints} joints")
        keys = [f"controller.joints[{i}]" for i in range(self.n_joints)]
        self.alpha = _Bank([j.alpha for j in params.joints], ALPHA_INPUTS, [k + ".alpha" for k in keys])
        self.u = _Bank([j.u for j in params.joints], U_INPUTS, [k + ".u" for k in keys])
        self._e2_sign = E2_SIGNS[params.e2_sign]
        self._draw_initial_weights(params.seed)
        self._args = (self._e2_sign, params.train_first) + self.alpha.args() + self.u.args()
        self.reset()

    def _draw_initial_weights(self, seed: int) -> None:
        """Uniform in [-init_scale, init_scale]; joint by joint, alpha before u,
        so a joint's draw does not depend on other joints' term sets."""
        rngs = np.random.default_rng(seed).spawn(self.n_joints)
        for i, rng in enumerate(rngs):
            for bank in (self.alpha, self.u):
                s, n = bank.nets[i].init_scale, bank.L[i]
                bank.W0[i, :n] = rng.uniform(-s, s, n)

    def reset(self) -> None:
        self.alpha.reset()
        self.u.reset()

    def step(self, q, dq, ref, tau) -> None:
        dnbs_step(q, dq, ref, tau, *self._args)

    def state_dict(self) -> dict[str, np.ndarray]:
        out = {}
        for i in range(self.n_joints):
            for tag, bank in (("1", self.alpha), ("2", self.u)):
                n = bank.L[i]
                out[f"joint{i}.w{tag}"] = bank.W[i, :n].copy()
                out[f"joint{i}.P{tag}"] = bank.P[i, :n, :n].copy()
        return out

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore w1, P1, w2, P2 of every joint; ConfigError on a missing key or wrong shape."""
        for key, current in self.state_dict().items():
            if key not in state:
                raise ConfigError(f"dnbs state: {key} missing")
            value = np.asarray(state[key], dtype=float)
            if value.shape != current.shape:
                raise ConfigError(f"dnbs state: {key} has shape {value.shape}, expected {current.shape}")
        for i in range(self.n_joints):
            for tag, bank in (("1", self.alpha), ("2", self.u)):
                n = bank.L[i]
                bank.W[i, :n] = state[f"joint{i}.w{tag}"]
                bank.P[i, :n, :n] = state[f"joint{i}.P{tag}"]

    def is_finite(self) -> bool:
        return _all_finite(self.alpha.W, self.alpha.P, self.u.W, self.u.P)
