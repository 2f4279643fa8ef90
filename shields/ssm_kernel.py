"""The SSM filter's torque interval and the fastest point's speed, compiled (numba);
shields.ssm holds the references."""

from __future__ import annotations

import math

from numba import njit

#: |coefficient| at or below which a torque row does not depend on c_ddot (as shields.ssm).
STILL_COEF = 1e-12


@njit(cache=True, nogil=True)
def plan_accel_interval(mass, bias, clik_a, clik_b, tau_max, margin):
    """shields.ssm.plan_accel_interval: the c_ddot interval (lo, hi) in which every
    torque row |M (a + b c_ddot) + h| <= (1 - margin) tau_max holds (lo > hi: none)."""
    n, n_j = clik_a.shape
    lo, hi = -math.inf, math.inf
    fixed_ok, any_moves = True, False
    for i in range(n):
        for r in range(n_j):
            base = bias[i, r]
            coef = 0.0
            for c in range(n_j):
                base += mass[i, r, c] * clik_a[i, c]
                coef += mass[i, r, c] * clik_b[i, c]
            tau = (1.0 - margin) * tau_max[r]
            lower, upper = -tau - base, tau - base
            if abs(coef) > STILL_COEF:
                any_moves = True
                if coef > 0.0:
                    lo, hi = max(lo, lower / coef), min(hi, upper / coef)
                else:
                    lo, hi = max(lo, upper / coef), min(hi, lower / coef)
            elif not (lower <= 0.0 and upper >= 0.0):
                fixed_ok = False
    if not fixed_ok:
        return math.inf, -math.inf
    if not any_moves:
        return -math.inf, math.inf
    return lo, hi


@njit(cache=True, nogil=True)
def _largest_square(v, best):
    for i in range(v.shape[0]):
        for k in range(v.shape[1]):
            sq = v[i, k, 0] * v[i, k, 0] + v[i, k, 1] * v[i, k, 1] + v[i, k, 2] * v[i, k, 2]
            if sq > best or sq != sq:  # NaN propagates, as numpy's max
                best = sq
    return best


@njit(cache=True, nogil=True)
def fastest_point_speed(seg_v0, seg_v1):
    """shields.ssm.fastest_point_speed: the root of the largest squared endpoint speed
    (each x^2 + y^2 + z^2 in numpy's order of a three-number sum: the same value)."""
    best = _largest_square(seg_v0, 0.0)
    if best == best:
        best = _largest_square(seg_v1, best)
    return math.sqrt(best)
