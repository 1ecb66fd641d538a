"""The packed arrays of a DNBS network bank: the one table of their indices.

A bank holds one network per joint (all the alpha networks, or all the u
networks), padded to the largest term set L, so that a tick passes a few
arrays to the kernel (each argument costs Numba's dispatcher time).  For
joint i of a bank (:class:`rtctl.control.dnbs.bank.Bank`):

    array          shape         row / index        holds
    L[i]           ()                               the number of nodes of joint i's term set
    W[i, :L]       (L,)                             the weights w (eq. 14)
    P[i, :L, :L]   (L, L)                           the EKF's covariance P (eq. 16)
    E[i, :L]       (L, p)                           the exponents of each node's tanh product (eq. 4)
    X[i]           (4, p)        IN_SCALE           per-input scale c_j
                                 IN_OFFSET          per-input offset o_j
                                 IN_Z               scratch: the inputs z
                                 IN_TANH            scratch: tanh(c_j (z_j - o_j))
    hyper[i]       (12,)         HYPER_Q, _R, _ETA  Q, R, eta of eqs. 14-16 (scalars)
                                 HYPER_GAIN         the error gain
                                 HYPER_RATE         error_rate / T
                                 HYPER_LIMIT        error limit (inf: none)
                                 HYPER_OUT          output limit (inf: none)
                                 HYPER_KAPPA        kappa of alpha's look-ahead step
                                 HYPER_HOLD         hold band (-1: none)
                                 HYPER_CLIPS        state: steps whose output was at the output limit
                                                    (counted since the last reset; the run's summary)
                                 HYPER_LAST         state: r(k-1) of the rate term
                                 HYPER_SAT          state: output saturated last tick (-1, 0, 1)
    N[i, :, :L]    (5, L)        NODE_S             scratch: on return H = S(z)
                                 NODE_K             scratch: on return the Kalman gain K
                                 NODE_Q             Q's diagonal per node
                                 NODE_LEAK          share of the weight lost per tick
                                 NODE_BOUND         bound on |w| (inf: none)

p is the network's number of inputs: ALPHA_INPUTS for alpha ([x1(k), x1d(k+2)]),
U_INPUTS for u ([x1(k), x2(k), alpha]).
"""

HYPER_Q, HYPER_R, HYPER_ETA, HYPER_GAIN, HYPER_RATE, HYPER_LIMIT, HYPER_OUT, HYPER_KAPPA, HYPER_HOLD = range(9)
HYPER_CLIPS, HYPER_LAST, HYPER_SAT = 9, 10, 11      # state, not configuration (see the table)
# (HYPER_LAST and HYPER_SAT last: a weights file keeps hyper[HYPER_LAST:], the network's memory)
IN_SCALE, IN_OFFSET, IN_Z, IN_TANH = 0, 1, 2, 3
IN_ROWS = 4
NODE_S, NODE_K, NODE_Q, NODE_LEAK, NODE_BOUND = 0, 1, 2, 3, 4
NODE_ROWS = 5
ALPHA_INPUTS, U_INPUTS = 2, 3
