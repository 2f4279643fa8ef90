"""Orthonormal null-space bases of the task Jacobians (eq. 36), compiled (numba).

A Householder QR of J_i^T (its last J - 6 columns of Q), not the SVD of
shields.cbf.null_space_basis (~20 us per 6x8 matrix in LAPACK). Both are orthonormal
bases of (a subspace of, at a singularity) null(J_i) of the same size; the QP over
w = B^T delta_u is the same problem in rotated coordinates (P = diag(delta2, delta1 I)
is invariant), so its point in (c_ddot, delta_u), the active rows and every reported
number agree to rounding. Where the null space is not numerically unique (condition()
below CONDITION_FLOOR) the filter takes the reference's SVD basis instead.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Below this sigma_min / sigma_max of a task Jacobian the null space is not numerically
#: unique (at a singularity it has more dimensions than the basis holds, and which ones
#: a method keeps is its own): the filter then takes the reference's SVD basis.
CONDITION_FLOOR = 1e-5
JACOBI_SWEEPS = 12


@njit(cache=True, nogil=True)
def condition(jac) -> float:
    """sigma_min / sigma_max of a (m, J) matrix, m <= J, from the eigenvalues of J J^T
    (cyclic Jacobi: absolute accuracy ~eps sigma_max^2, enough to tell a ratio below
    CONDITION_FLOOR)."""
    m, n_j = jac.shape
    g = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            acc = 0.0
            for k in range(n_j):
                acc += jac[a, k] * jac[b, k]
            g[a, b] = acc
    for _ in range(JACOBI_SWEEPS):
        off = 0.0
        scale = 0.0
        for a in range(m):
            scale += g[a, a] * g[a, a]
            for b in range(a + 1, m):
                off += g[a, b] * g[a, b]
        if off <= 1e-32 * scale:
            break
        for p in range(m - 1):
            for q in range(p + 1, m):
                if g[p, q] == 0.0:
                    continue
                theta = (g[q, q] - g[p, p]) / (2.0 * g[p, q])
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(m):  # columns p, q
                    gkp, gkq = g[k, p], g[k, q]
                    g[k, p], g[k, q] = c * gkp - s * gkq, s * gkp + c * gkq
                for k in range(m):  # rows p, q
                    gpk, gqk = g[p, k], g[q, k]
                    g[p, k], g[q, k] = c * gpk - s * gqk, s * gpk + c * gqk
    lo, hi = math.inf, 0.0
    for a in range(m):
        lo, hi = min(lo, g[a, a]), max(hi, g[a, a])
    return math.sqrt(max(lo, 0.0) / hi) if hi > 0.0 else 0.0


@njit(cache=True, nogil=True)
def _householder(task_jac, i, a, v, beta):
    """Householder QR of J_i^T (J x m) in place in a: R in its upper triangle, the
    reflectors H_k = I - beta_k v_k v_k^T in v, beta."""
    m, j = task_jac.shape[1], task_jac.shape[2]
    for r in range(j):
        for c in range(m):
            a[r, c] = task_jac[i, c, r]
    for k in range(m):
        norm2 = 0.0
        for r in range(k, j):
            norm2 += a[r, k] * a[r, k]
        norm = math.sqrt(norm2)
        for r in range(j):
            v[k, r] = 0.0
        if norm == 0.0:
            beta[k] = 0.0  # nothing to reflect: H_k = I
            continue
        alpha = -norm if a[k, k] >= 0.0 else norm
        v[k, k] = a[k, k] - alpha
        for r in range(k + 1, j):
            v[k, r] = a[r, k]
        vv = v[k, k] * v[k, k] + (norm2 - a[k, k] * a[k, k])
        beta[k] = 2.0 / vv if vv > 0.0 else 0.0
        for c in range(k, m):  # H_k a[:, c] = a - beta v (v . a)
            dot = 0.0
            for r in range(k, j):
                dot += v[k, r] * a[r, c]
            dot *= beta[k]
            for r in range(k, j):
                a[r, c] -= dot * v[k, r]


@njit(cache=True, nogil=True)
def _null_columns(i, v, beta, out):
    """The last J - m columns of Q = H_0 ... H_{m-1} into out[i]."""
    m, j = v.shape
    for col in range(j - m):  # Q e_{m + col}
        for r in range(j):
            out[i, r, col] = 0.0
        out[i, m + col, col] = 1.0
        for k in range(m - 1, -1, -1):
            dot = 0.0
            for r in range(k, j):
                dot += v[k, r] * out[i, r, col]
            dot *= beta[k]
            for r in range(k, j):
                out[i, r, col] -= dot * v[k, r]


@njit(cache=True, nogil=True)
def condition_bound(a, m) -> float:
    """A lower bound on sigma_min / sigma_max of J from the R (m x m, the upper triangle
    of a) of its QR: 1 / (|R|_F |R^-1|_F), at most m times below the ratio (0 when a
    diagonal entry is 0). R^-1 by back substitution, one column at a time."""
    big = 0.0
    for r in range(m):
        for c in range(r, m):
            big += a[r, c] * a[r, c]
    inv = 0.0
    x = np.empty(m)
    for col in range(m):  # R x = e_col
        for r in range(m - 1, -1, -1):
            if a[r, r] == 0.0:
                return 0.0
            acc = 1.0 if r == col else 0.0
            for c in range(r + 1, m):
                acc -= a[r, c] * x[c]
            x[r] = acc / a[r, r]
            inv += x[r] * x[r]
    return 1.0 / math.sqrt(big * inv) if big > 0.0 and inv > 0.0 else 0.0


@njit(cache=True, nogil=True)
def null_bases(task_jac, out):
    """Orthonormal bases of null(J_i) (a subspace of it at a singularity), (N, J, J - m),
    from a Householder QR of J_i^T: the last J - m columns of Q are orthogonal to every
    row of J_i, for any rank. Returns the least condition() of the J_i."""
    n, m, j = task_jac.shape
    worst = math.inf
    a = np.empty((j, m))
    v = np.empty((m, j))
    beta = np.empty(m)
    for i in range(n):
        _householder(task_jac, i, a, v, beta)
        worst = min(worst, condition(task_jac[i]))
        _null_columns(i, v, beta, out)
    return worst


@njit(cache=True, nogil=True)
def null_bases_ok(task_jac, out, floor) -> bool:
    """null_bases' bases into out, and whether every J_i has condition() >= floor:
    decided by condition_bound where it is 2 floor or more (then the ratio is too),
    else by condition() itself (its Jacobi sweeps cost ~2.5 us a robot)."""
    n, m, j = task_jac.shape
    ok = True
    a = np.empty((j, m))
    v = np.empty((m, j))
    beta = np.empty(m)
    for i in range(n):
        _householder(task_jac, i, a, v, beta)
        if condition_bound(a, m) < 2.0 * floor and condition(task_jac[i]) < floor:
            ok = False
        _null_columns(i, v, beta, out)
    return ok
