"""Decentralized neural backstepping (DNBS), Garcia-Hernandez et al. 2011.

Decentralized and model-free: joint i's torque is computed from joint i's
angle x1, velocity x2 and reference alone, by two HONNs (rtctl.honn) trained
online by one EKF each (rtctl.ekf).  Per joint, per tick k (eqs. 24-26):

    alpha = w1^T S1(z1),  z1 = [x1(k), x1d(k+2)]         virtual control
    u     = w2^T S2(z2),  z2 = [x1(k), x2(k), alpha]     torque
    e1 = x1d(k) - x1(k)                                  trains network 1
    e2 = alpha - x2(k)  (or the paper's x2 - alpha)      trains network 2

each error e, clipped to an optional error limit, plus an optional rate term
tau (r(k) - r(k-1)) / T with r = e (for alpha with ``e1_rate: ahead``,
r = e1 + kappa (x1d(k+2) - x1d(k)): the reference's look-ahead step, not
clipped), times an error gain (its network's output units per error unit),
trains the EKF (eqs. 14-16).  The nodes other than the constant one (the
"terms") have their own P(0) and Q, may leak and may be bounded.  Outputs may
be clipped to a limit, with no training outwards while there (anti-windup).
By default a network is trained on the tick's error before its output is
computed; ``train_first: false`` computes the outputs from w(k) and trains
after, the most literal reading of eq. 14.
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

HYPER_Q, HYPER_R, HYPER_ETA, HYPER_GAIN, HYPER_RATE, HYPER_LIMIT, HYPER_OUT, HYPER_KAPPA, HYPER_HOLD = range(9)
HYPER_LAST, HYPER_SAT = 9, 10         # state: last r of the rate term, output saturation last tick (-1, 0, 1)
IN_SCALE, IN_OFFSET, IN_Z, IN_TANH = 0, 1, 2, 3
NODE_S, NODE_K, NODE_Q, NODE_LEAK, NODE_BOUND = 0, 1, 2, 3, 4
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
        None, doc="per-input scale c_j in tanh(c_j (z_j - o_j)); none: 1 for every input, as in the paper",
        unit="1/input unit", gt=0)
    offset: tuple[float, ...] | None = param(
        None, doc="per-input offset o_j in tanh(c_j (z_j - o_j)), the centre of the input's range; "
                  "none: 0 for every input, as in the paper", unit="input unit")
    p0_terms: float | None = param(None, doc="P(0) for the nodes other than the constant one: how much of the "
                                             "first corrections they take (a small value leaves the integral "
                                             "action to the constant node until the data tell the terms "
                                             "apart); none: p0 for every node, as in the paper", gt=0)
    leak_terms: float = param(0.0, doc="sigma: the nodes other than the constant one lose sigma T of their "
                                       "weight every tick (sigma-modification, Ioannou & Kokotovic): "
                                       "bounds the slow drift a closed loop's correlated errors give "
                                       "their estimate; 0 = no leak, as in the paper", unit="1/s", ge=0)
    bound_terms: float | None = param(None, doc="|w| of each node other than the constant one is kept "
                                                "within this bound (parameter projection): the most a "
                                                "learned correction may add, in output units; none: "
                                                "unbounded, as in the paper", unit="output unit", gt=0)
    q_terms: float | None = param(None, doc="Q for the nodes other than the constant one: how fast the "
                                            "high-order terms' weights may drift (the constant node's, q, "
                                            "carries the integral action); none: q for every node, as in "
                                            "the paper", ge=0)
    error_rate: float = param(0.0, doc="tau: the EKF is trained on e(k) + tau (r(k) - r(k-1)) / T instead of "
                                       "e(k), r = e (alpha with e1_rate ahead: see feedforward) (a filtered "
                                       "error, which gives the loop its damping; 0 = the paper's e(k)); "
                                       "typically 0.01-0.2 s", unit="s", ge=0, le=1.0)
    feedforward: float | None = param(
        None, doc="alpha only, with e1_rate ahead: the fraction rho of the reference's velocity that the "
                  "rate term hands alpha, whatever its position gain g tau / T: the rate term differences "
                  "r = e1 + kappa (x1d(k+2) - x1d(k)), kappa = rho / (2 g tau); none: kappa = 1, "
                  "r = x1d(k+2) - x1(k) and rho = 2 g tau", ge=0)
    hold_band: float | None = param(
        None, doc="alpha only: while the reference stands still (x1d(k+2) = x1d(k)) and |e1| <= hold_band, "
                  "neither of the joint's networks trains, so the joint holds its torque instead of hunting "
                  "against stiction (a dead zone; about an encoder count); none: always trains, as in the "
                  "paper", unit="rad", gt=0)
    error_limit: float | None = param(
        None, doc="clip the training error e to +-limit (alpha: rad, u: rad/s), bounding the updates after a "
                  "set-point step; alpha's look-ahead step is not clipped (it carries the reference "
                  "velocity); none: unclipped, as in the paper",
        unit="error unit", gt=0)
    output_limit: float | None = param(
        None, doc="clip the output to +-limit (u: the joint's torque limit, Nm; alpha: a speed, rad/s) and "
                  "do not train it further outwards while it is there (anti-windup: for u, alpha's training "
                  "also stops in the direction that would push u further); none: unbounded, as in the paper",
        unit="output unit", gt=0)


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
    warm_start: str = param("terms", choices=("terms", "all"),
                            doc="what a warm start (--load-weights) keeps: 'terms' the learned terms' "
                                "weights and covariances, the constant nodes (the integrators, which hold "
                                "the last run's state of motion) starting afresh; 'all' every weight as saved")
    e1_rate: str = param("now", choices=("now", "ahead"),
                         doc="what alpha's error_rate term differences: 'now' e1 = x1d(k) - x1(k) itself, "
                             "'ahead' e1 plus kappa times the reference's look-ahead step x1d(k+2) - x1d(k) "
                             "(with kappa 1, the look-ahead error x1d(k+2) - x1(k) alpha is built on, eq. 25), "
                             "whose sum carries the reference's velocity")


@njit(cache=True)
def _train(w, P, S, e, step, hyper, N, blocked, hold):
    """Eqs. 14-16 with H = S on the filtered error e + (tau / T) (r(k) - r(k-1)),
    in the network's output units, e first clipped to +-error_limit.

    r = e + ``step``: for alpha with ``e1_rate: ahead`` the step is kappa
    times the reference's look-ahead step x1d(k+2) - x1d(k) (not clipped: it
    carries the reference velocity), otherwise 0; ``hyper[HYPER_LAST]`` holds
    r(k-1) and is updated here.
    With ``hold`` nothing changes but r(k-1).  No update if ``blocked`` (-1, 0,
    1) has the filtered error's sign: the output is saturated that way
    (anti-windup); the terms' leak acts either way.  After an update the terms'
    weights are projected into +-bound.
    """
    limit = hyper[HYPER_LIMIT]
    e = min(max(e, -limit), limit)
    r = e + step
    filtered = e + hyper[HYPER_RATE] * (r - hyper[HYPER_LAST])
    hyper[HYPER_LAST] = r
    if hold:
        return
    leak = N[NODE_LEAK]
    for l in range(w.shape[0]):
        w[l] -= leak[l] * w[l]
    if blocked * filtered > 0.0:
        return
    ekf_update(w, P, S, hyper[HYPER_GAIN] * filtered, N[NODE_Q], hyper[HYPER_R], hyper[HYPER_ETA], N[NODE_K])
    bound = N[NODE_BOUND]
    for l in range(w.shape[0]):
        w[l] = min(max(w[l], -bound[l]), bound[l])


@njit(cache=True)
def _features(X, E, S):
    """S = S(z) of the raw inputs in X[IN_Z]: centred on X[IN_OFFSET], scaled by X[IN_SCALE]."""
    z = X[IN_Z]
    for j in range(z.shape[0]):
        z[j] -= X[IN_OFFSET, j]
    honn_features(z, X[IN_SCALE], E, X[IN_TANH], S)       # eqs. 3-4


@njit(cache=True)
def _saturation(y, limit):
    """-1, 0 or 1: the side on which y is at or beyond +-limit."""
    if y >= limit:
        return 1.0
    if y <= -limit:
        return -1.0
    return 0.0


@njit(cache=True)
def _clip(y, limit):
    return min(max(y, -limit), limit)


@njit(cache=True)
def dnbs_joint_step(x1, x2, x1d, x1d_ahead, e2_sign, train_first, rate_ahead,
                    w1, P1, E1, X1, Y1, N1, w2, P2, E2, X2, Y2, N2):
    """Joint i's torque from joint i's scalars and its own networks only.

    Per network: w, P are updated in place (eq. 14, 16); X (4, p) holds the
    input scales and offsets and scratch for z and tanh; Y the
    hyperparameters and the last r (updated); N (5, L) per node: rows S
    and K are scratch, on return H = S(z) and the Kalman gain; row Q is Q's
    diagonal, row LEAK the share of the weight lost per tick, row BOUND the
    bound on |w|.  With ``train_first`` the tick's errors train the weights
    before they are used, so alpha and u already respond to e1(k), e2(k);
    otherwise the outputs use w(k) and the update makes w(k+1) for the next
    tick.
    """
    S1, S2 = N1[NODE_S], N2[NODE_S]
    X1[IN_Z, 0] = x1
    X1[IN_Z, 1] = x1d_ahead
    _features(X1, E1, S1)                                # eq. 25
    e1 = x1d - x1                                        # eq. 26
    step1 = Y1[HYPER_KAPPA] * (x1d_ahead - x1d) if rate_ahead else 0.0   # look-ahead in e1's rate term
    # a standstill within the hold band: hold the torque (no training) instead of hunting
    hold = x1d_ahead == x1d and abs(e1) <= Y1[HYPER_HOLD]
    # anti-windup: u saturated last tick (or alpha itself) blocks alpha outwards
    block1 = Y2[HYPER_SAT] if Y2[HYPER_SAT] != 0.0 else _saturation(honn_output(w1, S1), Y1[HYPER_OUT])
    if train_first:
        _train(w1, P1, S1, e1, step1, Y1, N1, block1, hold)
    alpha = _clip(honn_output(w1, S1), Y1[HYPER_OUT])    # eq. 24
    X2[IN_Z, 0] = x1
    X2[IN_Z, 1] = x2
    X2[IN_Z, 2] = alpha
    _features(X2, E2, S2)                                # eq. 25
    e2 = e2_sign * (alpha - x2)                          # eq. 26, sign per E2_SIGNS
    block2 = _saturation(honn_output(w2, S2), Y2[HYPER_OUT])
    if train_first:
        _train(w2, P2, S2, e2, 0.0, Y2, N2, block2, hold)
    u = _clip(honn_output(w2, S2), Y2[HYPER_OUT])        # eq. 24
    if not train_first:
        _train(w1, P1, S1, e1, step1, Y1, N1, block1, hold)
        _train(w2, P2, S2, e2, 0.0, Y2, N2, block2, hold)
    Y2[HYPER_SAT] = _saturation(u, Y2[HYPER_OUT])
    return u


@njit(cache=True)
def dnbs_step(q, dq, ref, tau, e2_sign, train_first, rate_ahead,
              L1, W1, P1, E1, X1, Y1, N1, L2, W2, P2, E2, X2, Y2, N2):
    """Every joint's torque: one dnbs_joint_step per joint, on its own slices.

    Network banks are padded to the largest term set: joint i's network 1
    is W1[i, :L1[i]], P1[i, :L1[i], :L1[i]], E1[i, :L1[i]], X1[i] (inputs:
    scale, offset, z, tanh), Y1[i] (hyperparameters [Q, R, eta, error gain,
    error rate / T, error limit, output limit, look-ahead step's kappa, hold
    band], the last r and the output's saturation), N1[i, :, :L1[i]] (S, K,
    Q's diagonal, leak and bound per node); the same for network 2.
    """
    for i in range(q.shape[0]):
        a = L1[i]
        b = L2[i]
        tau[i] = dnbs_joint_step(
            q[i], dq[i], ref[i, REF_Q], ref[i, REF_AHEAD], e2_sign, train_first, rate_ahead,
            W1[i, :a], P1[i, :a, :a], E1[i, :a], X1[i], Y1[i], N1[i, :, :a],
            W2[i, :b], P2[i, :b, :b], E2[i, :b], X2[i], Y2[i], N2[i, :, :b])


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


def _check_joint(key: str, joint: JointNetworks, e1_rate: str, period: float) -> None:
    """ConfigError, naming the key, for options that cannot act where they are set."""
    for option in ("feedforward", "hold_band"):
        if getattr(joint.u, option) is not None:
            raise ConfigError(f"{key}.u.{option}: an option of alpha's network only; remove it")
    if joint.alpha.feedforward is not None and e1_rate != "ahead":
        raise ConfigError(f"{key}.alpha.feedforward: needs e1_rate: ahead (with 'now' the rate "
                          f"term has no look-ahead step to weight)")
    for net, name in ((joint.alpha, "alpha"), (joint.u, "u")):
        if net.leak_terms * period >= 1.0:
            raise ConfigError(f"{key}.{name}.leak_terms: {net.leak_terms} 1/s takes more than the "
                              f"whole weight every {period * 1e3:g} ms tick; keep it below {1 / period:g}")


class _Bank:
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
        self.X = np.zeros((n, 4, n_inputs))
        self.X[:, IN_SCALE] = [network_scale(net, n_inputs, key) for net, key in zip(nets, keys)]
        self.X[:, IN_OFFSET] = [network_offset(net, n_inputs, key) for net, key in zip(nets, keys)]
        self.C, self.O, self.Z, self.T = (self.X[:, k] for k in (IN_SCALE, IN_OFFSET, IN_Z, IN_TANH))
        self.hyper = np.array([[net.q, net.r, net.eta, net.error_gain, net.error_rate / period,
                                np.inf if net.error_limit is None else net.error_limit,
                                np.inf if net.output_limit is None else net.output_limit,
                                _kappa(net, key), -1.0 if net.hold_band is None else net.hold_band,
                                0.0, 0.0] for net, key in zip(nets, keys)])
        self.last = self.hyper[:, HYPER_LAST:HYPER_LAST + 1]
        self.W = np.zeros((n, lmax))
        self.P = np.zeros((n, lmax, lmax))
        self.W0 = np.zeros((n, lmax))
        self.P0 = np.zeros((n, lmax))
        self.N = np.zeros((n, 5, lmax))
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
        self.P[:] = 0.0
        for i in range(len(self.nets)):
            self.P[i, :self.L[i], :self.L[i]] = np.diag(self.P0[i, :self.L[i]])  # P(0) diagonal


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
        for key, joint in zip(keys, params.joints):
            _check_joint(key, joint, params.e1_rate, period)
        self.alpha = _Bank([j.alpha for j in params.joints], ALPHA_INPUTS, [k + ".alpha" for k in keys], period)
        self.u = _Bank([j.u for j in params.joints], U_INPUTS, [k + ".u" for k in keys], period)
        self._e2_sign = E2_SIGNS[params.e2_sign]
        self._draw_initial_weights(params.seed)
        self._args = ((self._e2_sign, params.train_first, params.e1_rate == "ahead")
                      + self.alpha.args() + self.u.args())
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
                out[f"joint{i}.m{tag}"] = bank.hyper[i, HYPER_LAST:].copy()   # last r, saturation
                out[f"joint{i}.E{tag}"] = bank.E[i, :n].copy()   # the term set the weights belong to
        return out

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore w1, P1, w2, P2 of every joint (and m1, m2, each network's last
        r and saturation, zero if absent); ConfigError on a missing key, a wrong
        shape, or weights of another term set (E1, E2, if saved)."""
        current = self.state_dict()
        defaults = {key: np.zeros(2) if ".m" in key else value for key, value in current.items()
                    if ".m" in key or ".E" in key}
        state = defaults | dict(state)
        for key, here in current.items():
            if key not in state:
                raise ConfigError(f"dnbs state: {key} missing")
            value = np.asarray(state[key], dtype=float)
            if value.shape != here.shape:
                raise ConfigError(f"dnbs state: {key} has shape {value.shape}, expected {here.shape}")
            if ".E" in key and not np.array_equal(value, here):
                raise ConfigError(f"dnbs state: {key}: saved for the terms {value.astype(int).tolist()}, "
                                  f"this profile has {here.tolist()}")
        for i in range(self.n_joints):
            for tag, bank in (("1", self.alpha), ("2", self.u)):
                n = bank.L[i]
                bank.W[i, :n] = state[f"joint{i}.w{tag}"]
                bank.P[i, :n, :n] = state[f"joint{i}.P{tag}"]
                bank.hyper[i, HYPER_LAST:] = state[f"joint{i}.m{tag}"]

    def start_warm(self) -> None:
        """With ``warm_start: terms``, restart the constant nodes of the restored memory."""
        if self.params.warm_start == "terms":
            self.alpha.restart_integrators()
            self.u.restart_integrators()

    def is_finite(self) -> bool:
        return _all_finite(self.alpha.W, self.alpha.P, self.u.W, self.u.P)
