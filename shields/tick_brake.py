"""The protective brake of shields.brake, compiled (numba)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from shields.tick_layout import N_SO, S_BRAKE_C_DDOT, S_LAM, S_MAX_QD, S_STOP_TIME, S_VIOLATION

#: Ternary-search steps for the least-violation rate, as shields.brake.
BRAKE_BISECTIONS = 60


@njit(cache=True, nogil=True)
def _worst(coef, lower, upper, lam):
    worst = 0.0
    for k in range(coef.shape[0]):
        value = coef[k] * lam
        worst = max(worst, lower[k] - value, value - upper[k])
    return worst


@njit(cache=True, nogil=True)
def _brake(q_dot, mass, bias, tau_max, clik_a, clik_b, c_dot, dt, margin, qdd, du, so):
    """shields.brake.protective_brake: qdd = -lambda qdot, lambda the largest rate in
    [0, 1/dt] the torque rows allow (else the least-violation rate)."""
    n, n_j = q_dot.shape
    nj = n * n_j
    coef = np.empty(nj)
    lower = np.empty(nj)
    upper = np.empty(nj)
    for i in range(n):
        for a in range(n_j):
            mqd = 0.0
            for b in range(n_j):
                mqd += mass[i, a, b] * q_dot[i, b]
            tau = (1.0 - margin) * tau_max[a]
            coef[i * n_j + a] = -mqd
            lower[i * n_j + a] = -tau - bias[i, a]
            upper[i * n_j + a] = tau - bias[i, a]
    lo, hi = -math.inf, math.inf
    fixed_ok = True
    for k in range(nj):
        a = coef[k]
        if a == 0.0:
            fixed_ok = fixed_ok and lower[k] <= 0.0 and upper[k] >= 0.0
        elif a > 0.0:
            lo, hi = max(lo, lower[k] / a), min(hi, upper[k] / a)
        else:
            lo, hi = max(lo, upper[k] / a), min(hi, lower[k] / a)
    if not fixed_ok:
        lo, hi = math.inf, -math.inf
    lo, hi = max(lo, 0.0), min(hi, 1.0 / dt)
    if lo <= hi:
        lam, violation = hi, 0.0
    else:
        left, right = 0.0, 1.0 / dt
        for _ in range(BRAKE_BISECTIONS):
            m1 = left + (right - left) / 3.0
            m2 = right - (right - left) / 3.0
            if _worst(coef, lower, upper, m1) <= _worst(coef, lower, upper, m2):
                right = m2
            else:
                left = m1
        lam = 0.5 * (left + right)
        violation = _worst(coef, lower, upper, lam)
    bb = bq = 0.0
    max_qd = 0.0
    for i in range(n):
        for a in range(n_j):
            qdd[i, a] = -lam * q_dot[i, a]
            b = clik_b[i, a]
            bb += b * b
            bq += b * (q_dot[i, a] + qdd[i, a] * dt)
            max_qd = max(max_qd, abs(q_dot[i, a]))
    if bb <= 1e-12:
        c_ddot = -lam * c_dot
    else:
        target = min(max(bq / bb, 0.0), c_dot)
        c_ddot = (target - c_dot) / dt
    for i in range(n):
        for a in range(n_j):
            du[i, a] = qdd[i, a] - clik_a[i, a] - clik_b[i, a] * c_ddot
    if max_qd <= 0.0:
        stop = 0.0
    elif lam <= 0.0:
        stop = math.inf
    else:
        stop = max(1.0 / lam, dt)
    so[S_LAM] = lam
    so[S_BRAKE_C_DDOT] = c_ddot
    so[S_STOP_TIME] = stop
    so[S_VIOLATION] = violation
    so[S_MAX_QD] = max_qd


@njit(cache=True, nogil=True)
def brake_stop_time(q_dot, mass, bias, tau_max, margin, dt):
    """The stop time of _brake at these dynamics (shields.brake.brake_stop_time)."""
    n, n_j = q_dot.shape
    zeros = np.zeros((n, n_j))
    qdd = np.empty((n, n_j))
    du = np.empty((n, n_j))
    so = np.zeros(N_SO)
    _brake(q_dot, mass, bias, tau_max, zeros, zeros, 0.0, dt, margin, qdd, du, so)
    return so[S_STOP_TIME]
