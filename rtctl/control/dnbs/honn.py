"""High-order neural networks (HONN), eqs. 3-4 of the paper.

A HONN with p inputs and L nodes computes  phi(w, z) = w^T S(z)  with

    S_l(z) = prod_j s(c_j z_j) ** E[l, j],   s = tanh   (eq. 3-4)

where E is an (L, p) matrix of non-negative integer exponents (the paper's
d_j(i_l)) and c_j a per-input scale that brings z_j into tanh's useful range
(the paper applies tanh to the raw inputs: c_j = 1).  A row of zeros is the
constant (bias) node.

The paper does not say which products it used, so the term set is part of
the configuration: one of :data:`TERM_SETS` by name, or an explicit exponent
matrix.  The output is linear in w, so the EKF's H = dphi/dw is S itself.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit

TERM_SETS = ("degree1", "degree2", "degree3")
"""Named term sets: every product of total degree <= d, the constant included."""


def term_set(name: str, n_inputs: int) -> np.ndarray:
    """The exponent matrix (L, p) of a named set, ordered by degree then inputs.

    Raises ValueError for a name not in :data:`TERM_SETS`.
    """
    if name not in TERM_SETS:
        raise ValueError(f"unknown HONN term set {name!r}; known: {', '.join(TERM_SETS)}")
    max_degree = int(name[-1])
    rows = [e for d in range(max_degree + 1)
            for e in sorted(itertools.product(range(d + 1), repeat=n_inputs), reverse=True)
            if sum(e) == d]
    return np.array(rows, dtype=np.int64).reshape(len(rows), n_inputs)


@njit(cache=True)
def honn_features(z, scale, E, t, S):
    """Fill S (L,) with S_l(z) = prod_j tanh(scale_j z_j) ** E[l, j]  (eq. 3-4).

    ``t`` (p,) is scratch for s(c_j z_j): each tanh is taken once, not once a node.
    """
    n_terms, n_inputs = E.shape
    for j in range(n_inputs):
        t[j] = math.tanh(scale[j] * z[j])  # eq. 4
    for l in range(n_terms):
        s = 1.0
        for j in range(n_inputs):
            for _ in range(E[l, j]):  # integer powers by repeated product: cheap, no pow()
                s *= t[j]
        S[l] = s


@njit(cache=True)
def honn_output(w, S):
    """phi = w^T S (eq. 3)."""
    out = 0.0
    for l in range(w.shape[0]):
        out += w[l] * S[l]
    return out
