"""Small compiled linear algebra shared by the 500 Hz kernels.

For the controllers' small systems (4 x 4 products, a 17 x 17 solve with 4
right-hand sides) plain loops beat LAPACK's and numpy's call overhead.
"""

import numpy as np
from numba import njit


@njit(cache=True)
def lu_solve_in_place(a, b):
    """b <- a^-1 b by Gaussian elimination with partial pivoting (a is
    overwritten). A singular a (a zero pivot) gives b = NaN, which the
    callers' finite checks catch: the QP's cost is then not finite and the
    tick falls back (TaskSpaceController._fallback) instead of raising in
    the loop. For the joint model's small systems (17 x 17 with 4
    right-hand sides), where LAPACK's call overhead outweighs its work."""
    n, k = a.shape[0], b.shape[1]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if a[p, c] == 0.0:
            b[:, :] = np.nan
            return
        if p != c:
            for j in range(c, n):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            for j in range(k):
                b[c, j], b[p, j] = b[p, j], b[c, j]
        pivot = a[c, c]
        for r in range(c + 1, n):
            w = a[r, c] / pivot
            if w != 0.0:
                for j in range(c + 1, n):
                    a[r, j] -= w * a[c, j]
                for j in range(k):
                    b[r, j] -= w * b[c, j]
    for c in range(n - 1, -1, -1):
        pivot = a[c, c]
        for j in range(k):
            v = b[c, j]
            for m in range(c + 1, n):
                v -= a[c, m] * b[m, j]
            b[c, j] = v / pivot



@njit(cache=True)
def matmul(X, Y):
    """X Y for small matrices (loops: no BLAS call per product); zero entries
    of X are skipped (the kernels' products are with sparse frame changes)."""
    Z = np.zeros((X.shape[0], Y.shape[1]))
    for i in range(X.shape[0]):
        for k in range(X.shape[1]):
            x = X[i, k]
            if x != 0.0:
                for j in range(Y.shape[1]):
                    Z[i, j] += x * Y[k, j]
    return Z


@njit(cache=True)
def matvec(A, x):
    """A x for a small matrix, summed left to right."""
    y = np.empty(A.shape[0])
    for i in range(A.shape[0]):
        acc = 0.0
        for k in range(A.shape[1]):
            acc += A[i, k] * x[k]
        y[i] = acc
    return y


@njit(cache=True)
def dot(a, b):
    """a . b, summed left to right."""
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def block(v, at, rows, cols):
    """v[at:at + rows cols] as a (rows, cols) matrix, row-major (a copy: v may
    be strided or read-only, which numba cannot reshape)."""
    M = np.empty((rows, cols))
    for i in range(rows):
        for j in range(cols):
            M[i, j] = v[at + cols * i + j]
    return M
