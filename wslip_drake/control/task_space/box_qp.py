"""The task-space controller's QP: a box-bounded QP in 4 variables, solved
exactly by its active set (compiled).

    min 1/2 tau^T H tau + f^T tau   s.t.   |tau_i| <= limit

The 3^4 choices of free / lower / upper bound per variable are tried in
order of how many bounds they hold (none first); the first that meets the
KKT conditions is the unique optimum when H is positive definite.
"""

import math

import numpy as np
from numba import njit

from wslip_drake.compiled import BOOL, FLOAT, INT, MATRIX, OUT_MATRIX, OUT_VECTOR, VECTOR
from wslip_drake.linalg import lu_solve_in_place, matmul, matvec

#: QP exit flags (qp_status): >= 1 is a solution, < 1 a failure.
QP_OK = 1
#: The cost's H is not positive definite (or no active set meets the KKT conditions).
QP_NO_SOLUTION = -1
#: Non-finite QP data or solution.
QP_NOT_FINITE = -100


@njit(cache=True)
def _try_active_set(H, f, limit, code, tau, scale):
    """tau for the active set ``code`` (base 3 per variable: 0 free, 1 at
    -limit, 2 at +limit): the free entries minimise the cost with the others
    fixed; returns whether that tau meets the KKT conditions (free entries
    within the bounds, the fixed ones' multipliers >= 0). Compiled (numba)."""
    n = H.shape[0]
    state = np.empty(n, dtype=np.int64)
    free = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        state[i] = code % 3
        code //= 3
        tau[i] = 0.0 if state[i] == 0 else (-limit if state[i] == 1 else limit)
        if state[i] == 0:
            free[m] = i
            m += 1
    # H_FF tau_F = -(f_F + H_FA tau_A).
    a = np.empty((m, m))
    b = np.empty((m, 1))
    for r in range(m):
        i = free[r]
        rhs = -f[i]
        for j in range(n):
            if state[j] != 0:
                rhs -= H[i, j] * tau[j]
        for c in range(m):
            a[r, c] = H[i, free[c]]
        b[r, 0] = rhs
    lu_solve_in_place(a, b)
    for r in range(m):
        if not math.isfinite(b[r, 0]):
            return False  # singular: H is not positive definite
        tau[free[r]] = b[r, 0]
    tol = 1e-9 * scale
    for i in range(n):
        if state[i] == 0:
            if abs(tau[i]) > limit * (1.0 + 1e-12):
                return False
        else:
            g = f[i]
            for j in range(n):
                g += H[i, j] * tau[j]
            # At -limit the gradient must be >= 0, at +limit <= 0.
            if (state[i] == 1 and g < -tol) or (state[i] == 2 and g > tol):
                return False
    return True


@njit(INT(MATRIX, VECTOR, FLOAT, OUT_VECTOR), cache=True)
def box_qp_kernel(H, f, limit, tau):
    """min 1/2 tau^T H tau + f^T tau s.t. |tau_i| <= limit (H positive
    definite, 4 x 4): the exact solution into tau. The 3^4 active sets are
    tried in order of how many bounds they hold (none first: the usual case,
    one linear solve); the first that meets the KKT conditions is the unique
    optimum. Returns QP_OK, or QP_NO_SOLUTION (tau unset) when H is not
    positive definite (its Cholesky factorisation fails; a KKT point need
    not be the minimum then) or no set passes. Compiled (numba)."""
    n = H.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = H[j, j] - np.dot(L[j, :j], L[j, :j])
        if not d > 0.0:
            return QP_NO_SOLUTION
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            L[i, j] = (0.5 * (H[i, j] + H[j, i]) - np.dot(L[i, :j], L[j, :j])) / L[j, j]
    scale = 1.0
    for i in range(n):
        scale = max(scale, abs(f[i]))
        for j in range(n):
            scale = max(scale, abs(H[i, j]) * limit)
    total = 3 ** n
    for held in range(n + 1):
        for code in range(total):
            count, c = 0, code
            for _ in range(n):
                count += c % 3 != 0
                c //= 3
            if count == held and _try_active_set(H, f, limit, code, tau, scale):
                for i in range(n):  # exactly on the bounds
                    tau[i] = min(max(tau[i], -limit), limit)
                return QP_OK
    return QP_NO_SOLUTION


@njit(BOOL(MATRIX, VECTOR, VECTOR, FLOAT, OUT_MATRIX, OUT_VECTOR), cache=True)
def qp_cost_kernel(A, c, weights, regularization, H, f):
    """H = A^T Q A + eps I and f = -(Q A)^T c (Q = diag(weights)); returns
    whether every entry is finite."""
    QA = np.empty((4, 4))
    for k in range(4):
        QA[k, :] = weights[k] * A[k, :]
    H[:, :] = matmul(A.T, QA)
    for i in range(4):
        H[i, i] += regularization
    f[:] = -matvec(QA.T, c)
    finite = True
    for i in range(4):
        finite = finite and math.isfinite(f[i])
        for j in range(4):
            finite = finite and math.isfinite(H[i, j])
    return finite

