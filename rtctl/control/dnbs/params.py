"""The DNBS profile's config keys: per joint, the two networks and their EKFs (``controller.*``).

Where a key departs from the paper, its doc says what the paper does; the
reasons are in docs/dnbs.md.
"""
from __future__ import annotations

from dataclasses import dataclass

from rtctl.control.dnbs.honn import TERM_SETS
from rtctl.control.pid import MAX_GAIN
from rtctl.model.robot import MAX_ANGLE, MAX_SPEED
from rtctl.model.schema import param

# Bounds of the networks' numbers.  Why: the EKF forms products of two covariances over R
# (P H H' P / (R + H' P H)) every tick; with P(0) and Q up to 1e12 (the paper's largest number is
# R = 1e12) and R up to 1e18 those stay far from float overflow.  Outputs, weights and errors are
# bounded like torques (MAX_OUTPUT, in the output's unit: Nm, or rad/s for alpha).
MAX_COVARIANCE = 1e12
MAX_OUTPUT = 1e6
MAX_EXPONENT = 8      # each is a loop per tick (1e12 made a run that never ends); degree3 uses 3
MAX_NODES = 64        # rows of exponents: P is nodes x nodes and the EKF update O(nodes^2) per tick

E2_SIGNS = {"consistent": 1.0, "paper": -1.0}
"""e2 = sign * (alpha - x2): "consistent" trains u to raise x2 towards alpha;
"paper" is eq. 26 as printed, x2 - alpha, which trains it the other way."""


@dataclass(frozen=True)
class Network:
    """One HONN and its EKF (eqs. 3-4, 14-16)."""

    p0: float = param(doc="P(0): diagonal of the initial covariance (paper: 100)", gt=0, le=MAX_COVARIANCE)
    q: float = param(doc="Q: diagonal process noise added to P every tick (paper: 1000)", ge=0,
                     le=MAX_COVARIANCE)
    r: float = param(doc="R: measurement noise; the Kalman gain is about P/R when R dominates "
                         "(paper: 1e12)", gt=0, le=1e18)
    eta: float = param(doc="eta: learning rate of eq. 14", ge=0, le=1)
    init_scale: float = param(doc="initial weights uniform in [-init_scale, init_scale] "
                                  "(paper: 'random', no scale given)", unit="output unit", ge=0, le=MAX_OUTPUT)
    error_gain: float = param(1.0, doc="multiplies the training error before the EKF, expressing it in "
                                       "the output's units (alpha: 1/s, u: Nm s/rad); the paper's is 1", gt=0,
                              le=MAX_GAIN)
    terms: str = param("degree2", doc="named term set: every product of tanh's of total degree <= d",
                       choices=TERM_SETS)
    exponents: tuple[tuple[int, ...], ...] | None = param(
        None, doc="explicit term set, one row of exponents per node (one per input), each 0..8; overrides "
                  "terms", ge=0, le=MAX_EXPONENT, min_len=1, max_len=MAX_NODES)
    # scale <= 1e6: tanh is +-1 beyond a few units, so a larger scale only makes the node a sign
    scale: tuple[float, ...] | None = param(
        None, doc="per-input scale c_j in tanh(c_j (z_j - o_j)); none: 1 for every input, as in the paper",
        unit="1/input unit", gt=0, le=1e6)
    # offsets within the inputs' own bounds (angles, speeds)
    offset: tuple[float, ...] | None = param(
        None, doc="per-input offset o_j in tanh(c_j (z_j - o_j)), the centre of the input's range; "
                  "none: 0 for every input, as in the paper", unit="input unit", ge=-MAX_SPEED, le=MAX_SPEED)
    p0_terms: float | None = param(None, doc="P(0) for the nodes other than the constant one: how much of the "
                                             "first corrections they take (a small value leaves the integral "
                                             "action to the constant node until the data tell the terms "
                                             "apart); none: p0 for every node, as in the paper", gt=0,
                                 le=MAX_COVARIANCE)
    leak_terms: float = param(0.0, doc="sigma: the nodes other than the constant one lose sigma T of their "
                                       "weight every tick (sigma-modification, Ioannou & Kokotovic): "
                                       "bounds the slow drift a closed loop's correlated errors give "
                                       "their estimate; 0 = no leak, as in the paper", unit="1/s", ge=0,
                             le=100.0)   # sigma T <= 1 up to 10 ms periods: a weight leaks, never flips sign
    bound_terms: float | None = param(None, doc="|w| of each node other than the constant one is kept "
                                                "within this bound (parameter projection): the most a "
                                                "learned correction may add, in output units; none: "
                                                "unbounded, as in the paper", unit="output unit", gt=0,
                                    le=MAX_OUTPUT)
    q_terms: float | None = param(None, doc="Q for the nodes other than the constant one: how fast the "
                                            "high-order terms' weights may drift (the constant node's, q, "
                                            "carries the integral action); none: q for every node, as in "
                                            "the paper", ge=0, le=MAX_COVARIANCE)
    error_rate: float = param(0.0, doc="tau: the EKF is trained on e(k) + tau (r(k) - r(k-1)) / T instead of "
                                       "e(k), r = e (alpha with e1_rate ahead: see feedforward) (a filtered "
                                       "error, which gives the loop its damping; 0 = the paper's e(k)); "
                                       "typically 0.01-0.2 s", unit="s", ge=0, le=1.0)
    feedforward: float | None = param(
        None, doc="alpha only, with e1_rate ahead: the fraction rho of the reference's velocity that the "
                  "rate term hands alpha, whatever its position gain g tau / T: the rate term differences "
                  "r = e1 + kappa (x1d(k+2) - x1d(k)), kappa = rho / (2 g tau); none: kappa = 1, "
                  "r = x1d(k+2) - x1(k) and rho = 2 g tau", ge=0,
        le=10.0)   # a fraction of the reference's velocity: 10 is ten times all of it
    hold_band: float | None = param(
        None, doc="alpha only: while the reference stands still (x1d(k+2) = x1d(k)) and |e1| <= hold_band, "
                  "neither of the joint's networks trains, so the joint holds its torque instead of hunting "
                  "against stiction (a dead zone; about an encoder count); none: always trains, as in the "
                  "paper", unit="rad", gt=0, le=MAX_ANGLE)
    error_limit: float | None = param(
        None, doc="clip the training error e to +-limit (alpha: rad, u: rad/s), bounding the updates after a "
                  "set-point step; alpha's look-ahead step is not clipped (it carries the reference "
                  "velocity); none: unclipped, as in the paper",
        unit="error unit", gt=0, le=MAX_OUTPUT)
    output_limit: float | None = param(
        None, doc="clip the output to +-limit (u: the joint's torque limit, Nm; alpha: a speed, rad/s) and "
                  "do not train it further outwards while it is there (anti-windup: for u, alpha's training "
                  "also stops in the direction that would push u further); none: unbounded, as in the paper",
        unit="output unit", gt=0, le=MAX_OUTPUT)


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
    seed: int = param(0, doc="seed of the random initial weights", ge=0, le=2 ** 32 - 1)   # as driver.seed
    warm_start: str = param("terms", choices=("terms", "all"),
                            doc="what a warm start (--load-weights) keeps: 'terms' the learned terms' "
                                "weights and covariances, the constant nodes (the integrators, which hold "
                                "the last run's state of motion) starting afresh; 'all' every weight as saved")
    e1_rate: str = param("now", choices=("now", "ahead"),
                         doc="what alpha's error_rate term differences: 'now' e1 = x1d(k) - x1(k) itself, "
                             "'ahead' e1 plus kappa times the reference's look-ahead step x1d(k+2) - x1d(k) "
                             "(with kappa 1, the look-ahead error x1d(k+2) - x1(k) alpha is built on, eq. 25), "
                             "whose sum carries the reference's velocity")

