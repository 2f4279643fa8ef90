"""The hard rows (32)-(36) of shields.cbf and the field rates and rows (25), (31) of
shields.barriers, compiled (numba)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from shields.tick_layout import (
    P_EXACT,
    P_GAMMA_C,
    P_GAMMA_V,
    P_K0,
    P_K1,
    P_TORQUE_MARGIN,
    S_C_HI,
    S_C_LO,
)

#: Floors and caps, as in shields.cbf and shields.qp.
ROW_NORM_FLOOR = 1e-12
ROW_BOUND_CAP = 1e4


@njit(cache=True, nogil=True)
def _field_rate(W0, W1, w, seg_jac0, seg_jac1, seg_jdqd0, seg_jdqd1, g):
    """g = sum_l W_k^T seg_jac_k (N, J) and const = sum W_k seg_jdqd_k + w (FieldRate)."""
    n, n_l, _, n_j = seg_jac0.shape
    const = 0.0
    for i in range(n):
        for j in range(n_j):
            g[i, j] = 0.0
        for sl in range(n_l):
            for x in range(3):
                w0, w1 = W0[i, sl, x], W1[i, sl, x]
                for j in range(n_j):
                    g[i, j] += w0 * seg_jac0[i, sl, x, j] + w1 * seg_jac1[i, sl, x, j]
                const += w0 * seg_jdqd0[i, sl, x] + w1 * seg_jdqd1[i, sl, x]
    return const + w


@njit(cache=True, nogil=True)
def _dot2(a, b):
    out = 0.0
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            out += a[i, j] * b[i, j]
    return out


@njit(cache=True, nogil=True)
def _row(g, clik_a, clik_b, basis, const, coeff):
    """FieldRate.row: coeff = [mu1, g_i^T B_i ...]; returns mu3 (the row's offset)."""
    n, n_j, r = basis.shape
    coeff[0] = _dot2(g, clik_b)
    for i in range(n):
        for k in range(r):
            acc = 0.0
            for j in range(n_j):
                acc += g[i, j] * basis[i, j, k]
            coeff[1 + i * r + k] = acc
    return _dot2(g, clik_a) + const


@njit(cache=True, nogil=True)
def hard_rows(q, qd, clik_a, clik_b, mass, bias, q_min, q_max, qd_max, tau_max, du_max,
              basis, acc_lo, acc_hi, c_dot, dt, c_ddot_max, prm, C, lower, upper,
              lo_raw, hi_raw, lo_src, hi_src, so):
    """shields.cbf.build_hard_rows into C[:m], lower[:m], upper[:m] (unit-norm rows,
    bounds capped as shields.qp.build_qp caps them; lo_raw, hi_raw uncapped, as in
    HardRows); lo_src / hi_src the binding source of each side (the index into
    shields.cbf._name_tables). Returns m."""
    n, n_j, r = basis.shape
    nj = n * n_j
    exact = prm[P_EXACT] != 0.0
    n_src = 2 if exact else 3
    m = 1 + nj * (3 if exact else 2)
    n_x = 1 + n * r
    for k in range(m):
        for c in range(n_x):
            C[k, c] = 0.0
    # the c_ddot row: (32) and the action box
    c_lo0, c_lo1 = -c_dot / dt, -c_ddot_max
    c_hi0, c_hi1 = prm[P_GAMMA_C] * (1.0 - c_dot), c_ddot_max
    C[0, 0] = 1.0
    lo_src[0] = 0 if c_lo0 >= c_lo1 else 1
    hi_src[0] = 0 if c_hi0 <= c_hi1 else 1
    lower[0] = c_lo0 if lo_src[0] == 0 else c_lo1
    upper[0] = c_hi0 if hi_src[0] == 0 else c_hi1
    so[S_C_LO] = max(c_lo0, c_lo1)
    so[S_C_HI] = min(c_hi0, c_hi1)
    k0, k1, gv = prm[P_K0], prm[P_K1], prm[P_GAMMA_V]
    margin = prm[P_TORQUE_MARGIN]
    lo_v = np.empty(3)
    hi_v = np.empty(3)
    for i in range(n):
        for a in range(n_j):
            row = 1 + i * n_j + a
            lo_v[0] = -k1 * qd[i, a] - k0 * (q[i, a] - q_min[a])             # (33)
            lo_v[1] = -gv * (qd[i, a] + qd_max[a])                           # (34)
            hi_v[0] = -k1 * qd[i, a] + k0 * (q_max[a] - q[i, a])
            hi_v[1] = gv * (qd_max[a] - qd[i, a])
            if not exact:
                lo_v[2] = acc_lo[i, a]                                       # (5), (35)
                hi_v[2] = acc_hi[i, a]
            bl, bh = 0, 0
            for s in range(1, n_src):  # first max / first min, as np.argmax / argmin
                if lo_v[s] > lo_v[bl]:
                    bl = s
                if hi_v[s] < hi_v[bh]:
                    bh = s
            lo_src[row], hi_src[row] = bl, bh
            lower[row] = lo_v[bl] - clik_a[i, a]
            upper[row] = hi_v[bh] - clik_a[i, a]
            C[row, 0] = clik_b[i, a]
            box = 1 + nj * (2 if exact else 1) + i * n_j + a
            lower[box], upper[box] = -du_max[a], du_max[a]
            lo_src[box], hi_src[box] = 0, 0
            for k in range(r):
                C[row, 1 + i * r + k] = basis[i, a, k]
                C[box, 1 + i * r + k] = basis[i, a, k]
            if exact:  # (35): tau = M a + h + (M b) c_ddot + (M B) w
                tr = 1 + nj + i * n_j + a
                off = 0.0
                mb = 0.0
                for b in range(n_j):
                    off += mass[i, a, b] * clik_a[i, b]
                    mb += mass[i, a, b] * clik_b[i, b]
                off += bias[i, a]
                C[tr, 0] = mb
                for k in range(r):
                    acc = 0.0
                    for b in range(n_j):
                        acc += mass[i, a, b] * basis[i, b, k]
                    C[tr, 1 + i * r + k] = acc
                tau = (1.0 - margin) * tau_max[a]
                lower[tr], upper[tr] = -tau - off, tau - off
                lo_src[tr], hi_src[tr] = 0, 0
    for k in range(m):
        norm = 0.0
        for c in range(n_x):
            norm += C[k, c] * C[k, c]
        norm = math.sqrt(norm)
        scale = 1.0 / (norm if norm > ROW_NORM_FLOOR else 1.0)
        for c in range(n_x):
            C[k, c] *= scale
        lo_raw[k], hi_raw[k] = lower[k] * scale, upper[k] * scale
        lower[k] = min(max(lo_raw[k], -ROW_BOUND_CAP), ROW_BOUND_CAP)
        upper[k] = min(hi_raw[k], ROW_BOUND_CAP)
    return m
