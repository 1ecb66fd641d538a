"""The DNBS controller: two banks of networks, the kernel, and the memory a weights file keeps."""
from __future__ import annotations

import numpy as np

from rtctl.control.base import Controller
from rtctl.control.dnbs.bank import Bank
from rtctl.control.dnbs.kernel import banks_finite, dnbs_probe, dnbs_step
from rtctl.control.dnbs.layout import ALPHA_INPUTS, HYPER_LAST, U_INPUTS
from rtctl.control.dnbs.params import E2_SIGNS, JointNetworks, Params
from rtctl.model.errors import ConfigError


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


# u's nodes named for what they estimate (PROBES after the weight norms), by their exponents of [x1, x2, alpha]:
# the constant node, and the smooth sign of the commanded velocity tanh(c alpha)^3.
NAMED_U_NODES = ((0, 0, 0), (0, 0, 3))


def _named_nodes(bank: Bank) -> np.ndarray:
    """Per joint, the index of each of NAMED_U_NODES in its term set, or -1."""
    out = np.full((len(bank.nets), len(NAMED_U_NODES)), -1, dtype=np.int64)
    for i in range(len(bank.nets)):
        for k, exps in enumerate(NAMED_U_NODES):
            hits = np.flatnonzero((bank.E[i, :bank.L[i]] == exps).all(axis=1))
            if hits.size:
                out[i, k] = hits[0]
    return out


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
    # u_bias: u's constant node (the integrator); friction: the weight of tanh(c alpha)^3, Nm (docs/dnbs.md)
    PROBES = ("dnbs{}_alpha", "dnbs{}_e1", "dnbs{}_e2", "dnbs{}_w1_norm", "dnbs{}_w2_norm", "dnbs{}_u_bias",
              "dnbs{}_friction")

    def __init__(self, robot, params: Params, period: float):
        super().__init__(robot, params, period)
        if len(params.joints) != self.n_joints:
            raise ConfigError(f"controller.joints: {len(params.joints)} values given, "
                              f"the robot has {self.n_joints} joints")
        keys = [f"controller.joints[{i}]" for i in range(self.n_joints)]
        for key, joint in zip(keys, params.joints):
            _check_joint(key, joint, params.e1_rate, period)
        self.alpha = Bank([j.alpha for j in params.joints], ALPHA_INPUTS, [k + ".alpha" for k in keys], period)
        self.u = Bank([j.u for j in params.joints], U_INPUTS, [k + ".u" for k in keys], period)
        self._e2_sign = E2_SIGNS[params.e2_sign]
        self._draw_initial_weights(params.seed)
        self._args = ((self._e2_sign, params.train_first, params.e1_rate == "ahead")
                      + self.alpha.args() + self.u.args())
        self._probe_args = (self._e2_sign, self.alpha.L, self.alpha.W, self.alpha.hyper, self.alpha.N,
                            self.u.L, self.u.W, self.u.N, _named_nodes(self.u))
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

    def probe(self, q, dq, ref, out) -> None:
        dnbs_probe(q, dq, ref, out, *self._probe_args)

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
        r and saturation, zero if absent); ConfigError on a missing key, a value that
        is not a finite number, a wrong shape, or weights of another term set (E1, E2,
        if saved).  Nothing is changed unless every key passes."""
        current = self.state_dict()
        defaults = {key: np.zeros(2) if ".m" in key else current[key] for key in self.optional_state()}
        state = defaults | dict(state)
        for key, here in current.items():
            if key not in state:
                raise ConfigError(f"dnbs state: {key} missing")
            value = np.asarray(state[key])
            if value.dtype.kind not in "fiu":
                raise ConfigError(f"dnbs state: {key} holds {value.dtype} values, expected numbers")
            value = value.astype(float)
            if not np.isfinite(value).all():
                raise ConfigError(f"dnbs state: {key} holds NaN or infinite values")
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

    def optional_state(self) -> frozenset[str]:
        """m1, m2 (zero if absent) and E1, E2 (then taken to be this profile's terms): older files lack them."""
        return frozenset(key for key in self.state_dict() if ".m" in key or ".E" in key)

    def start_warm(self) -> None:
        """With ``warm_start: terms``, restart the constant nodes of the restored memory."""
        if self.params.warm_start == "terms":
            self.alpha.restart_integrators()
            self.u.restart_integrators()

    def is_finite(self) -> bool:
        return banks_finite(self.alpha.W, self.alpha.P, self.u.W, self.u.P)

    def velocity_limits(self) -> np.ndarray | None:
        """alpha's output_limit per joint: alpha is the velocity command (eq. 24), clipped there."""
        limits = np.array([np.inf if j.alpha.output_limit is None else j.alpha.output_limit
                           for j in self.params.joints])
        return limits if np.isfinite(limits).any() else None

    def limit_counts(self) -> dict[str, list[int]]:
        """alpha's and u's output limits, each if some joint sets it: the steps at it, per joint."""
        return {f"{name}.output_limit": bank.clips() for name, bank in (("alpha", self.alpha), ("u", self.u))
                if any(net.output_limit is not None for net in bank.nets)}
