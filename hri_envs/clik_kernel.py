"""Compiled analytic pose (task.analytic_pose) and CLIK law (clik.Clik, eq. 10).

The same formulas as the numpy references in hri_envs.task and hri_envs.clik, which
the tests hold these kernels to, as loops over robots and small fixed-size matrices.
Two differences of method, both exact in exact arithmetic: T(phi)^-1 is the 3x3
adjugate over the determinant (numpy: LU), and the pseudo-inverse of the full-row-rank
6x8 analytic Jacobian is J^T (J J^T)^-1 by a Cholesky factorisation (numpy: an SVD), so
the two agree to ~cond(J)^2 x 1e-16. A Jacobian whose J J^T is not numerically positive
definite (a singular configuration) makes the kernel decline and the caller use numpy.
Compiled on first use (numba, cache=True).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def pose_kernel(ee_pos, ee_rot, ee_jac, ee_jdqd, qd, rot_ref):
    """x = [p; phi], x_dot, the analytic Jacobian and J_A-dot q-dot, per robot."""
    n = ee_pos.shape[0]
    x = np.empty((n, 6))
    x_dot = np.empty((n, 6))
    jac = np.empty((n, 6, 8))
    jdqd = np.empty((n, 6))
    rel = np.empty((3, 3))
    t_inv = np.empty((3, 3))
    to_phi = np.empty((3, 3))
    t_dot = np.zeros((3, 3))
    for r in range(n):
        for i in range(3):
            for k in range(3):
                rel[i, k] = rot_ref[r, 0, i] * ee_rot[r, 0, k] + rot_ref[r, 1, i] \
                    * ee_rot[r, 1, k] + rot_ref[r, 2, i] * ee_rot[r, 2, k]
        yaw = math.atan2(rel[1, 0], rel[0, 0])
        pitch = -math.asin(min(max(rel[2, 0], -1.0), 1.0))
        roll = math.atan2(rel[2, 1], rel[2, 2])
        ca, sa, cb, sb = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
        # T = [[0, -sa, ca cb], [0, ca, sa cb], [1, 0, -sb]]; det = cb; T^-1 by adjugate
        inv_cb = 1.0 / cb
        t_inv[0, 0] = ca * sb * inv_cb
        t_inv[0, 1] = sa * sb * inv_cb
        t_inv[0, 2] = 1.0
        t_inv[1, 0] = -sa
        t_inv[1, 1] = ca
        t_inv[1, 2] = 0.0
        t_inv[2, 0] = ca * inv_cb
        t_inv[2, 1] = sa * inv_cb
        t_inv[2, 2] = 0.0
        for i in range(3):
            for k in range(3):  # T^-1 R_ref^T
                to_phi[i, k] = t_inv[i, 0] * rot_ref[r, k, 0] + t_inv[i, 1] * rot_ref[r, k, 1] \
                    + t_inv[i, 2] * rot_ref[r, k, 2]
        for i in range(3):
            x[r, i] = ee_pos[r, i]
            jdqd[r, i] = ee_jdqd[r, i]
            for c in range(8):
                jac[r, i, c] = ee_jac[r, i, c]
                jac[r, 3 + i, c] = to_phi[i, 0] * ee_jac[r, 3, c] + to_phi[i, 1] \
                    * ee_jac[r, 4, c] + to_phi[i, 2] * ee_jac[r, 5, c]
        x[r, 3], x[r, 4], x[r, 5] = yaw, pitch, roll
        for i in range(6):
            acc = 0.0
            for c in range(8):
                acc += jac[r, i, c] * qd[r, c]
            x_dot[r, i] = acc
        ad, bd = x_dot[r, 3], x_dot[r, 4]
        t_dot[0, 1] = -ca * ad
        t_dot[0, 2] = -sa * cb * ad - ca * sb * bd
        t_dot[1, 1] = -sa * ad
        t_dot[1, 2] = ca * cb * ad - sa * sb * bd
        t_dot[2, 2] = -cb * bd
        # phi_ddot at qdd = 0: T^-1 (R_ref^T omega_dot - T_dot phi_dot)
        td0 = t_dot[0, 1] * x_dot[r, 4] + t_dot[0, 2] * x_dot[r, 5]
        td1 = t_dot[1, 1] * x_dot[r, 4] + t_dot[1, 2] * x_dot[r, 5]
        td2 = t_dot[2, 2] * x_dot[r, 5]
        for i in range(3):
            jdqd[r, 3 + i] = (to_phi[i, 0] * ee_jdqd[r, 3] + to_phi[i, 1] * ee_jdqd[r, 4]
                              + to_phi[i, 2] * ee_jdqd[r, 5]) - (
                t_inv[i, 0] * td0 + t_inv[i, 1] * td1 + t_inv[i, 2] * td2)
    return x, x_dot, jac, jdqd


@njit(cache=True, nogil=True)
def _pinv_rows(j):
    """J^+ = J^T (J J^T)^-1 of a 6x8 J by Cholesky; ok = False if J J^T is not
    numerically positive definite."""
    m, n = j.shape
    a = np.empty((m, m))
    for i in range(m):
        for k in range(i + 1):
            s = 0.0
            for c in range(n):
                s += j[i, c] * j[k, c]
            a[i, k] = s
    low = np.zeros((m, m))
    for i in range(m):
        for k in range(i + 1):
            s = a[i, k]
            for p in range(k):
                s -= low[i, p] * low[k, p]
            if i == k:
                if s <= 1e-14 * a[i, i]:
                    return np.empty((n, m)), False
                low[i, i] = math.sqrt(s)
            else:
                low[i, k] = s / low[k, k]
    # Y = (J J^T)^-1 J, column by column: L L^T Y = J
    y = np.empty((m, n))
    tmp = np.empty(m)
    for c in range(n):
        for i in range(m):
            s = j[i, c]
            for p in range(i):
                s -= low[i, p] * tmp[p]
            tmp[i] = s / low[i, i]
        for i in range(m - 1, -1, -1):
            s = tmp[i]
            for p in range(i + 1, m):
                s -= low[p, i] * y[p, c]
            y[i, c] = s / low[i, i]
    return y.T.copy(), True


@njit(cache=True, nogil=True)
def clik_kernel(x, x_dot, jac, jdqd, q, qd, j_sigma, j_sigma_inv, sigma_r, vel_r,
                acc_drift, acc_gain, k_d, k_p, k_null_d, k_null_p, posture, arm):
    """a, b (N, 8), sigma, error, error_dot (N p,) of eq. 10; ok = False on a singular
    Jacobian (the caller then uses numpy)."""
    n = x.shape[0]
    xf, xdf = x.ravel(), x_dot.ravel()
    sigma = j_sigma @ xf
    error = sigma_r - sigma
    error_dot = vel_r - j_sigma @ xdf
    drift = j_sigma_inv @ (acc_drift + k_d * error_dot + k_p * error)
    gain = j_sigma_inv @ acc_gain
    a = np.empty((n, 8))
    b = np.empty((n, 8))
    for r in range(n):
        pinv, ok = _pinv_rows(jac[r])
        if not ok:
            return a, b, sigma, error, error_dot, False
        rhs = np.empty(6)
        for i in range(6):
            rhs[i] = drift[6 * r + i] - jdqd[r, i]
        posture_acc = np.empty(8)
        for c in range(8):
            posture_acc[c] = -arm[c] * (k_null_d * qd[r, c] + k_null_p * (q[r, c] - posture[r, c]))
        # J^+ J posture_acc, through J posture_acc (6)
        jp = np.zeros(6)
        for i in range(6):
            for c in range(8):
                jp[i] += jac[r, i, c] * posture_acc[c]
        for c in range(8):
            s = 0.0
            g = 0.0
            proj = 0.0
            for i in range(6):
                s += pinv[c, i] * rhs[i]
                g += pinv[c, i] * gain[6 * r + i]
                proj += pinv[c, i] * jp[i]
            a[r, c] = s + (posture_acc[c] - proj)
            b[r, c] = g
    return a, b, sigma, error, error_dot, True
