"""Riccati solutions for the TV-LQR (paper eq. wheelcontrol): the
infinite-horizon gain (CARE) and the finite-horizon sweep

    -S' = A^T S + S A - S B R^-1 B^T S + Q,    S(t_f) = S_final,

by fixed-step RK4 backwards in time (compiled).
"""

import math

import numpy as np
from numba import njit, void
from pydrake.math import ContinuousAlgebraicRiccatiEquation
from scipy.linalg import solve_continuous_are

from wslip_drake.compiled import FLOAT, MATRIX, OUT_TENSOR, TENSOR, VECTOR
from wslip_drake.linalg import matmul


def lqr_gain(A, B, Q, R):
    """Infinite-horizon gain K = R^-1 B^T S and S of the CARE."""
    # Drake's CARE (the same S to round-off) is ~1000x faster here than
    # scipy's, whose small triangular solves stall in OpenBLAS threading
    # on this machine; scipy stays as the fallback.
    try:
        S = ContinuousAlgebraicRiccatiEquation(A, B, Q, R)
    except (RuntimeError, ValueError):
        S = None
    if S is None or not np.all(np.isfinite(S)):
        S = solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ S), S


def riccati_backward(times, A_nodes, B_nodes, A_mids, B_mids, Q, R, S_final):
    """S at ``times`` from -S' = A^T S + S A - S B R^-1 B^T S + Q, S(times[-1]) = S_final.

    Classic RK4 backwards in time; A, B at the nodes (N, 4, 4), (N, 4, 2) and
    at the interval midpoints (N-1, ...), quadratic in between. Each interval
    is split into enough substeps to keep RK4 well inside its stability
    region for the fastest closed-loop mode. (The steps: _riccati_kernel.)
    """
    R_inv = np.linalg.inv(R)
    S = np.empty((len(times), *S_final.shape))
    K_f = R_inv @ B_nodes[-1].T @ S_final
    fastest = max(1.0, float(np.max(np.abs(np.linalg.eigvals(A_nodes[-1] - B_nodes[-1] @ K_f)))))
    _riccati_kernel(np.asarray(times, dtype=float), A_nodes, B_nodes, A_mids, B_mids,
                    np.asarray(Q, dtype=float), R_inv, np.asarray(S_final, dtype=float),
                    fastest, S)
    return S


@njit(cache=True)
def _quadratic(start, middle, end, frac):
    """The value at ``frac`` in [0, 1] of an interval, quadratic through its
    start, midpoint and end values."""
    w0 = 2.0 * (frac - 0.5) * (frac - 1.0)
    wm = -4.0 * frac * (frac - 1.0)
    w1 = 2.0 * frac * (frac - 0.5)
    # At the three nodes themselves (every point with one substep per
    # interval) the weights are exactly one 1 and two 0s: the node's value.
    if w0 == 0.0 and w1 == 0.0 and wm == 1.0:
        return middle.copy()
    if wm == 0.0 and w0 == 1.0 and w1 == 0.0:
        return start.copy()
    if wm == 0.0 and w1 == 1.0 and w0 == 0.0:
        return end.copy()
    return w0 * start + wm * middle + w1 * end


@njit(cache=True)
def _riccati_rate(S, A, B, R_inv, Q):
    """dS/d(-t) = A^T S + S A - S B R^-1 B^T S + Q."""
    return (matmul(A.T, S) + matmul(S, A)
            - matmul(matmul(matmul(matmul(S, B), R_inv), B.T), S) + Q)


@njit(void(VECTOR, TENSOR, TENSOR, TENSOR, TENSOR, MATRIX, MATRIX, MATRIX, FLOAT, OUT_TENSOR),
      cache=True)
def _riccati_kernel(times, A_nodes, B_nodes, A_mids, B_mids, Q, R_inv, S_final, fastest, S):
    """riccati_backward's RK4 steps into S (N, 4, 4). Compiled (numba)."""
    n = times.shape[0]
    S[n - 1] = S_final
    for k in range(n - 2, -1, -1):
        h = times[k + 1] - times[k]
        # The Riccati error dynamics run at up to twice the fastest closed-loop rate.
        m = max(1, math.ceil(2.0 * fastest * h))
        Sk = S[k + 1].copy()
        hs = h / m
        for j in range(m):
            # Sub-interval from a0 down to a1, as fractions of [t_k, t_k+1].
            a0, a1 = 1.0 - j / m, 1.0 - (j + 1) / m
            Aa = _quadratic(A_nodes[k], A_mids[k], A_nodes[k + 1], a0)
            Ba = _quadratic(B_nodes[k], B_mids[k], B_nodes[k + 1], a0)
            Am = _quadratic(A_nodes[k], A_mids[k], A_nodes[k + 1], 0.5 * (a0 + a1))
            Bm = _quadratic(B_nodes[k], B_mids[k], B_nodes[k + 1], 0.5 * (a0 + a1))
            Ab = _quadratic(A_nodes[k], A_mids[k], A_nodes[k + 1], a1)
            Bb = _quadratic(B_nodes[k], B_mids[k], B_nodes[k + 1], a1)
            k1 = _riccati_rate(Sk, Aa, Ba, R_inv, Q)
            k2 = _riccati_rate(Sk + 0.5 * hs * k1, Am, Bm, R_inv, Q)
            k3 = _riccati_rate(Sk + 0.5 * hs * k2, Am, Bm, R_inv, Q)
            k4 = _riccati_rate(Sk + hs * k3, Ab, Bb, R_inv, Q)
            Sk = Sk + hs / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            Sk = 0.5 * (Sk + Sk.T)
        S[k] = Sk


