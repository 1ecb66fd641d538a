"""The DNBS law as Numba kernels (eqs. 14-16, 24-26): one joint's step, and every joint's.

:func:`dnbs_joint_step` is one joint's whole law and sees nothing of the
other joints; :func:`dnbs_step` only hands each joint its own slices of the
banks (their layout: :mod:`rtctl.control.dnbs.layout`).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from rtctl.control.dnbs.ekf import ekf_update
from rtctl.control.dnbs.honn import honn_features, honn_output
from rtctl.control.dnbs.layout import (
    HYPER_CLIPS,
    HYPER_ETA,
    HYPER_GAIN,
    HYPER_HOLD,
    HYPER_KAPPA,
    HYPER_LAST,
    HYPER_LIMIT,
    HYPER_OUT,
    HYPER_R,
    HYPER_RATE,
    HYPER_SAT,
    IN_OFFSET,
    IN_SCALE,
    IN_TANH,
    IN_Z,
    NODE_BOUND,
    NODE_K,
    NODE_LEAK,
    NODE_Q,
    NODE_S,
)
from rtctl.model.trajectory import REF_AHEAD, REF_Q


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
    Y1[HYPER_CLIPS] += abs(_saturation(alpha, Y1[HYPER_OUT]))   # at its limit: counted (the run's summary)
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
    Y2[HYPER_CLIPS] += abs(Y2[HYPER_SAT])
    return u


@njit(cache=True)
def dnbs_step(q, dq, ref, tau, e2_sign, train_first, rate_ahead,
              L1, W1, P1, E1, X1, Y1, N1, L2, W2, P2, E2, X2, Y2, N2):
    """Every joint's torque: one dnbs_joint_step per joint, on its own slices.

    Network banks are padded to the largest term set: joint i's network 1
    is W1[i, :L1[i]], P1[i, :L1[i], :L1[i]], E1[i, :L1[i]], X1[i] (inputs:
    scale, offset, z, tanh), Y1[i] (hyperparameters [Q, R, eta, error gain,
    error rate / T, error limit, output limit, look-ahead step's kappa, hold
    band], the steps at the output limit, the last r and the output's
    saturation), N1[i, :, :L1[i]] (S, K,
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
def _norm(w):
    """|w| without a temporary array (the tick allocates nothing)."""
    total = 0.0
    for x in w:
        total += x * x
    return np.sqrt(total)


@njit(cache=True)
def dnbs_probe(q, dq, ref, out, e2_sign, L1, W1, Y1, N1, L2, W2, N2, nodes2):
    """PROBES of every joint after a step: alpha = w1 . S1 (eq. 24; the S1 of that step, and the weights
    it used when train_first, the default; otherwise the weights the next tick uses), e1, e2 (eq. 26),
    |w1|, |w2|, and the weights of u's named nodes ``nodes2[i]`` (index, or -1: no such node)."""
    for i in range(q.shape[0]):
        a = L1[i]
        b = L2[i]
        alpha = _clip(honn_output(W1[i, :a], N1[i, NODE_S, :a]), Y1[i, HYPER_OUT])
        out[i, 0] = alpha
        out[i, 1] = ref[i, REF_Q] - q[i]
        out[i, 2] = e2_sign * (alpha - dq[i])
        out[i, 3] = _norm(W1[i, :a])
        out[i, 4] = _norm(W2[i, :b])
        for k in range(nodes2.shape[1]):
            node = nodes2[i, k]
            out[i, 5 + k] = W2[i, node] if node >= 0 else np.nan


@njit(cache=True)
def banks_finite(W1, P1, W2, P2):
    """True if no weight or covariance of any joint is NaN or infinite (one
    kernel call, as the loop asks every tick)."""
    for a in (W1.ravel(), P1.ravel(), W2.ravel(), P2.ravel()):
        for x in a:
            if not np.isfinite(x):
                return False
    return True
