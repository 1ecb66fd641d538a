"""Extended Kalman filter training of one scalar-output network, eqs. 14-16.

The weights are the filter's state.  For a network whose output is linear in
its weights (a HONN), H = d(output)/dw = S(z), and with one output the matrix
inverse of eq. 15 is a scalar division:

    M = 1 / (R + H^T P H)              eq. 15
    K = P H M                          eq. 15
    w <- w + eta K e                   eq. 14
    P <- P - K H^T P + Q               eq. 16

P (L, L) is symmetric; q (L,) is the diagonal of the paper's diagonal Q
(the paper uses one value for every node) and r its (1 x 1) R.  ``e`` is the training error the caller chooses
(eq. 26 for DNBS).
"""
from __future__ import annotations

from numba import njit


@njit(cache=True)
def ekf_update(w, P, H, e, q, r, eta, PH):
    """One EKF step on w (L,) and P (L, L) in place.

    ``q`` (L,) is the diagonal of Q; ``PH`` (L,) is scratch, on return it
    holds K = P H M, the Kalman gain.
    """
    n = w.shape[0]
    hph = 0.0
    for a in range(n):
        s = 0.0
        for b in range(n):
            s += P[a, b] * H[b]
        PH[a] = s
        hph += H[a] * s
    m = 1.0 / (r + hph)                     # eq. 15
    # K H^T P = M (P H)(P H)^T because P is symmetric; build one triangle and
    # mirror it so P stays exactly symmetric despite rounding.
    for a in range(n):
        for b in range(a, n):
            p_ab = P[a, b] - m * PH[a] * PH[b]   # eq. 16
            P[a, b] = p_ab
            P[b, a] = p_ab
        P[a, a] += q[a]                      # eq. 16, Q diagonal
    for a in range(n):
        PH[a] *= m                           # K = P H M, eq. 15
        w[a] += eta * PH[a] * e              # eq. 14
