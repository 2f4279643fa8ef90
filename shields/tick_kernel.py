"""Compiled arithmetic of one shield tick (behind shields.filter, numba).

The same formulas as the numpy code that stays the reference and that the tests hold
this to (~1e-12, tests/shields/test_tick_kernel.py): the null-space bases (eq. 36,
shields.tick_basis), the field rates g = sum_l W^T J (eq. 25 before the reduction) and
the hard rows (32)-(36) (shields.tick_rows), the capsule clearances
(shields.tick_clearance), the barrier rows (31), (31r), (31b), (31c) (shields.barriers),
the QP assembly (shields.qp), the protective brake (shields.tick_brake) and the numbers
of the approach tests (shields.filter). One call per tick: the numpy code is ~500 array
calls on a few dozen numbers each, whose fixed overhead was the tick's time. Sums run in
another order than numpy's, so the two agree to rounding, not bit for bit.

No fastmath: the approach tests compare IEEE infinities and NaNs (a stop time of
inf) exactly as the numpy code does. Compiled on first use (cache=True).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from shields.tick_basis import CONDITION_FLOOR, null_bases_ok
from shields.tick_brake import _brake
from shields.tick_checks import _state_ok
from shields.tick_clearance import _pair_normal, clearance_pairs, human_closure
from shields.tick_layout import (
    I_BASIS_GIVEN,
    I_HOLDS,
    I_K_BONE,
    I_K_ROBOT,
    I_K_SEG,
    I_N_BAR,
    I_N_KEPT,
    I_N_PAIRS,
    I_STATUS,
    P_C_DECEL,
    P_C_GAMMA,
    P_C_HORIZON,
    P_C_MAX_ROWS,
    P_C_MIN,
    P_DELTA1,
    P_DELTA2,
    P_EPS,
    P_GAMMA_F,
    P_HUMAN_CAP,
    P_REACTION,
    P_TORQUE_MARGIN,
    S_BARRIER_MIN,
    S_BRAKE_C_DDOT,
    S_BRAKE_SLACK,
    S_CLR_K,
    S_CLR_MIN,
    S_GAP_K,
    S_GAP_MIN,
    S_HA_K,
    S_HC_K,
    S_HORIZON,
    S_HUMAN,
    S_LOWER_MARGIN,
    S_MARGIN,
    S_PREDICTED,
    S_RC_K,
    S_ROBOTS,
    S_STOP_TIME,
    views,
)
from shields.tick_rows import ROW_BOUND_CAP, _dot2, _field_rate, _row, hard_rows

#: Below this norm a barrier row has no authority: decided exactly, as shields.qp.
AUTHORITY_FLOOR = 1e-9


def _array(ndim: int, dtype=types.float64, readonly: bool = True):
    return types.Array(dtype, ndim, "A", readonly=readonly)


_IN1, _IN2, _IN3, _IN4 = (_array(k) for k in (1, 2, 3, 4))
_OUT1, _OUT2 = types.Array(types.float64, 1, "C"), types.Array(types.float64, 2, "C")
_OUT_INT = types.Array(types.int64, 1, "C")
#: One signature for float64 inputs of any layout (an env's segment arrays are views of
#: its kinematics' point arrays), writable or not (read-only field weights), so that a
#: new combination never triggers a new compile; another dtype raises TypeError (the
#: filter then runs the reference).
SHIELD_TICK_SIGNATURE = types.void(
    _IN2, _IN2, _IN2, _IN2, _IN3, _IN3, _IN3, _IN3, _IN3, _IN4, _IN4, _IN3, _IN3,
    _IN2, _IN2, _IN2, _IN3, _IN2, _IN1, _IN1, _IN1, _IN1, _IN1, _IN2,
    _IN1, _array(2, types.int64), _IN1, types.boolean,
    _IN3, _IN3, _IN3, _IN3, _IN3, _IN3, _IN2, _IN2, _IN1, _IN1,
    _OUT1, _OUT_INT, _OUT2, _OUT2, _OUT_INT)


@njit(SHIELD_TICK_SIGNATURE, cache=True, nogil=True)
def shield_tick(q, qd, clik_a, clik_b, task_jac, seg_p0, seg_p1, seg_v0, seg_v1,
                seg_jac0, seg_jac1, seg_jdqd0, seg_jdqd1, human_p, human_v, human_a,
                mass, bias, q_min, q_max, qd_max, tau_max, du_max, delta_u,
                seg_radius, bones, bone_radius, has_bodies,
                W0t, W1t, W0f, W1f, W0l, W1l, acc_lo, acc_hi, scalars, prm,
                wsf, wsi, Cb, barb, srcb):
    """Everything numeric of SafetyFilter.filter but the solve and the supervisor.

    scalars: c, c_dot, field_min, dt, c_ddot_max, m_h, f_min (checked finite), c_ddot
    (the policy's), then the real, frozen and ungated fields' values and w.
    Writes, through views: basis (N, J, r); g (3, N, J) and fs (3, 3) = const, mu1,
    mu3 of the real, frozen and ungated field rates; q (qvec) and the unconstrained
    minimiser x0; the clearance pairs (pair_f, pair_i); the brake (brake_qdd,
    brake_du, so); the approach numbers (so); io as the I_* names say. And the tick's
    own arrays: Cb (rows, n_x + 4) = the QP's C, lower, upper (hard rows, then the kept
    barrier rows), then the hard rows' uncapped lower and upper; barb (B, n_x + 6) = each
    barrier row's coefficients, offset, bound, value, norm, kept (1), blocked (2) or
    neither (0); srcb = the hard rows' lo_src, hi_src, then robot, segment, bone of each
    barrier row (-1 for the field rows). io[I_STATUS] = 0 (and nothing else written)
    when the state fails a check of ShieldState.validate, 2 when a task Jacobian is
    ill-conditioned (condition() < CONDITION_FLOOR): the caller then writes the SVD basis
    into basis, sets io[I_BASIS_GIVEN] = 1 and calls again.
    """
    n, n_j = q.shape
    n_l = seg_p0.shape[1]
    n_b = bones.shape[0] if has_bodies else 0
    basis, g, fs, qvec, x0, pair_f, brake_qdd, brake_du, so, pair_i, io = views(
        wsf, wsi, n, n_j, n_j - 6, n_l, n_b)
    ok = _state_ok(q, qd, clik_a, clik_b, task_jac, seg_p0, seg_p1, seg_v0, seg_v1,
                   seg_jac0, seg_jac1, seg_jdqd0, seg_jdqd1, human_p, human_v, human_a,
                   mass, bias, q_min, q_max, qd_max, tau_max, du_max, delta_u, seg_radius,
                   bones, bone_radius, has_bodies, W0t, W1t, W0f, W1f, W0l, W1l, acc_lo,
                   acc_hi, scalars[:7])
    io[I_STATUS] = 1 if ok else 0
    if not ok:
        return
    c_dot, field_min, dt, c_ddot_max = scalars[1], scalars[2], scalars[3], scalars[4]
    c_ddot = scalars[7]
    values, ws = scalars[8:11], scalars[11:14]
    m_all = (n_l if has_bodies else 0)
    used = np.empty(m_all, dtype=np.int64)
    radius_l = np.empty(m_all)
    n_used = 0
    for sl in range(m_all):
        if not math.isnan(seg_radius[sl]):
            used[n_used], radius_l[n_used] = sl, seg_radius[sl]
            n_used += 1
    used, radius_l = used[:n_used], radius_l[:n_used]
    m_rows = Cb.shape[0]
    n_x_all = Cb.shape[1] - 4
    C = Cb[:, :n_x_all]
    lower, upper = Cb[:, n_x_all], Cb[:, n_x_all + 1]
    lo_raw, hi_raw = Cb[:, n_x_all + 2], Cb[:, n_x_all + 3]
    n_bar_max = barb.shape[0]
    bar = barb[:, :n_x_all]
    bar_s = barb[:, n_x_all:]
    m_hard = (srcb.shape[0] - 3 * n_bar_max) // 2
    lo_src, hi_src = srcb[:m_hard], srcb[m_hard: 2 * m_hard]
    bar_i = srcb[2 * m_hard:].reshape((n_bar_max, 3))
    r = n_j - 6
    n_x = 1 + n * r
    if io[I_BASIS_GIVEN] == 0 and not null_bases_ok(task_jac, basis, CONDITION_FLOOR):
        io[I_STATUS] = 2  # an ill-conditioned Jacobian: the caller gives the SVD basis
        return
    m = hard_rows(q, qd, clik_a, clik_b, mass, bias, q_min, q_max, qd_max, tau_max, du_max,
                  basis, acc_lo, acc_hi, c_dot, dt, c_ddot_max, prm, C, lower, upper,
                  lo_raw, hi_raw, lo_src, hi_src, so)
    for k in range(m, m_rows):
        lo_raw[k] = hi_raw[k] = math.nan
    # the objective (30) over [c_ddot, w]: q = -[delta2 c_ddot_n, delta1 B^T delta_u_n]
    qvec[0] = -prm[P_DELTA2] * c_ddot
    x0[0] = -qvec[0] / prm[P_DELTA2]
    for i in range(n):
        for k in range(r):
            acc = 0.0
            for j in range(n_j):
                acc += delta_u[i, j] * basis[i, j, k]
            qvec[1 + i * r + k] = -prm[P_DELTA1] * acc
            x0[1 + i * r + k] = -qvec[1 + i * r + k] / prm[P_DELTA1]
    # the field rates and rows (31), (31r), (31b)
    fs[0, 0] = _field_rate(W0t, W1t, ws[0], seg_jac0, seg_jac1, seg_jdqd0, seg_jdqd1, g[0])
    fs[1, 0] = _field_rate(W0f, W1f, ws[1], seg_jac0, seg_jac1, seg_jdqd0, seg_jdqd1, g[1])
    fs[2, 0] = _field_rate(W0l, W1l, ws[2], seg_jac0, seg_jac1, seg_jdqd0, seg_jdqd1, g[2])
    eps = prm[P_EPS]
    gamma_f = prm[P_GAMMA_F]
    margin = values[0] - field_min
    lower_margin = values[2] - field_min
    for f in range(3):
        fs[f, 2] = _row(g[f], clik_a, clik_b, basis, fs[f, 0], bar[f])
        fs[f, 1] = bar[f, 0]
        bar_s[f, 0] = fs[f, 2]
        bar_s[f, 1] = -gamma_f * ((lower_margin if f == 2 else margin) - eps)
        bar_s[f, 2] = lower_margin if f == 2 else margin
        bar_i[f, 0] = bar_i[f, 1] = bar_i[f, 2] = -1
    n_bar = 3
    # the protective brake first: its stop time bounds the pairs that can matter
    _brake(qd, mass, bias, tau_max, clik_a, clik_b, c_dot, dt, prm[P_TORQUE_MARGIN],
           brake_qdd, brake_du, so)
    stop = so[S_STOP_TIME]
    window = stop + prm[P_REACTION]
    # the clearances and their rows (31c)
    n_pairs = 0
    so[S_CLR_MIN] = math.inf
    if used.shape[0] and n_b:
        n_pairs = clearance_pairs(seg_p0, seg_p1, seg_v0, seg_v1, human_p, human_v, human_a,
                                  used,
                                  bones, radius_l, bone_radius, stop, window, prm, pair_f,
                                  pair_i, so)
    io[I_N_PAIRS] = n_pairs
    c_min, decel, horizon = prm[P_C_MIN], prm[P_C_DECEL], prm[P_C_HORIZON]
    max_rows = int(prm[P_C_MAX_ROWS])
    chosen = np.empty(max_rows, dtype=np.int64)
    chosen_h = np.empty(max_rows)
    n_chosen = 0
    barrier_min = math.inf
    for k in range(n_pairs):
        closing = max(-pair_f[k, 1], 0.0)
        h = pair_f[k, 0] - c_min - closing * closing / (2.0 * decel)
        barrier_min = min(barrier_min, h)
        if not pair_f[k, 0] < horizon:
            continue
        # the max_rows lowest barriers, ties in pair order (a stable sort)
        pos = n_chosen
        while pos > 0 and chosen_h[pos - 1] > h:
            pos -= 1
        if pos >= max_rows:
            continue
        for p in range(min(n_chosen, max_rows - 1), pos, -1):
            chosen[p], chosen_h[p] = chosen[p - 1], chosen_h[p - 1]
        chosen[pos], chosen_h[pos] = k, h
        n_chosen = min(n_chosen + 1, max_rows)
    so[S_BARRIER_MIN] = barrier_min
    normal = np.empty(3)
    gc = np.zeros((n, n_j))
    for c in range(n_chosen):
        k = chosen[c]
        h = chosen_h[c]
        i, sl = pair_i[k, 0], pair_i[k, 1]
        s = pair_f[k, 5]
        _pair_normal(seg_p0, seg_p1, human_p, bones, pair_f, pair_i, k, normal)
        gain = max(-pair_f[k, 1], 0.0) / decel
        drift = 0.0
        for a in range(3):
            drift += normal[a] * ((1.0 - s) * seg_jdqd0[i, sl, a] + s * seg_jdqd1[i, sl, a])
        for j in range(n_j):
            jr = 0.0
            for a in range(3):
                jr += normal[a] * ((1.0 - s) * seg_jac0[i, sl, a, j] + s * seg_jac1[i, sl, a, j])
            gc[i, j] = gain * jr
        const = pair_f[k, 1] + gain * drift
        bar_s[n_bar, 0] = _row(gc, clik_a, clik_b, basis, const, bar[n_bar])
        bar_s[n_bar, 1] = -prm[P_C_GAMMA] * h
        bar_s[n_bar, 2] = h
        bar_i[n_bar, 0], bar_i[n_bar, 1], bar_i[n_bar, 2] = i, sl, pair_i[k, 2]
        for j in range(n_j):
            gc[i, j] = 0.0
        n_bar += 1
    io[I_N_BAR] = n_bar
    # the barrier rows into the QP: kept (unit norm, lower side) or decided exactly
    n_kept = 0
    for b in range(n_bar):
        norm = 0.0
        for c in range(n_x):
            norm += bar[b, c] * bar[b, c]
        norm = math.sqrt(norm)
        bar_s[b, 3] = norm
        if norm > AUTHORITY_FLOOR:
            row = m + n_kept
            for c in range(n_x):
                C[row, c] = bar[b, c] / norm
            lower[row] = min(max((bar_s[b, 1] - bar_s[b, 0]) / norm, -ROW_BOUND_CAP),
                             ROW_BOUND_CAP)
            upper[row] = math.inf
            bar_s[b, 4] = 1.0
            n_kept += 1
        else:
            bar_s[b, 4] = 2.0 if bar_s[b, 0] < bar_s[b, 1] else 0.0
    io[I_N_KEPT] = n_kept
    holds = True
    for k in range(m + n_kept):
        cx = 0.0
        for c in range(n_x):
            cx += C[k, c] * x0[c]
        holds = holds and cx <= upper[k] and cx >= lower[k]
    io[I_HOLDS] = 1 if holds else 0
    # the approach tests (SafetyFilter._approach)
    robots = _dot2(g[1], brake_qdd) + fs[1, 0]
    human = (_dot2(g[0], brake_qdd) + fs[0, 0]) - robots
    margin_eps = values[0] - field_min - eps
    so[S_MARGIN] = margin_eps
    so[S_HUMAN] = human
    so[S_ROBOTS] = robots
    so[S_PREDICTED] = margin_eps + (min(human, 0.0) + min(robots, 0.0)) * window
    so[S_HORIZON] = window
    so[S_LOWER_MARGIN] = values[2] - field_min - eps
    # the field barriers' shortfall under the brake (the slack reported when it applies),
    # at the qdd the env applies: clik_a + clik_b c_ddot + delta_u
    c_b = so[S_BRAKE_C_DDOT]
    r_total = r_frozen = r_lower = 0.0
    for i in range(n):
        for j in range(n_j):
            qdd_env = clik_a[i, j] + clik_b[i, j] * c_b + brake_du[i, j]
            r_total += g[0, i, j] * qdd_env
            r_frozen += g[1, i, j] * qdd_env
            r_lower += g[2, i, j] * qdd_env
    worst = max(0.0, bar_s[0, 1] - (r_total + fs[0, 0]))
    worst = max(worst, bar_s[1, 1] - (r_frozen + fs[1, 0]))
    so[S_BRAKE_SLACK] = max(worst, bar_s[2, 1] - (r_lower + fs[2, 0]))
    # the clearance approach: the pair of the least gap, as np.argmin picks it (the
    # first NaN if any: a stop time of inf times a closing speed of 0)
    cap = prm[P_HUMAN_CAP]
    k_min = -1
    gap_min = math.inf
    for k in range(n_pairs):
        gap = (pair_f[k, 0] - c_min - 0.5 * pair_f[k, 3] * stop) - human_closure(
            pair_f[k, 4], pair_f[k, 8], window, cap)
        if gap != gap:
            k_min, gap_min = k, gap
            break
        if k_min < 0 or gap < gap_min:
            k_min, gap_min = k, gap
    so[S_GAP_MIN] = gap_min
    if k_min >= 0:
        so[S_GAP_K] = gap_min
        so[S_CLR_K] = pair_f[k_min, 0]
        so[S_RC_K] = pair_f[k_min, 3]
        so[S_HC_K] = pair_f[k_min, 4]
        so[S_HA_K] = pair_f[k_min, 8]
        io[I_K_ROBOT], io[I_K_SEG], io[I_K_BONE] = \
            pair_i[k_min, 0], pair_i[k_min, 1], pair_i[k_min, 2]


@njit(cache=True, nogil=True)
def residual(Cb, n_rows, x):
    """shields.qp.residual over the first n_rows rows of Cb (C, lower, upper); inf for a
    non-finite x."""
    n_x = Cb.shape[1] - 4
    for c in range(n_x):
        if not math.isfinite(x[c]):
            return math.inf
    worst = 0.0
    for k in range(n_rows):
        cx = 0.0
        for c in range(n_x):
            cx += Cb[k, c] * x[c]
        worst = max(worst, cx - Cb[k, n_x + 1], Cb[k, n_x] - cx)
    return worst


@njit(cache=True, nogil=True)
def daqp_rows(Cb, n_rows, bound, C, lower, upper):
    """The first n_rows rows of Cb as DaqpSolve.solve_compact hands them to daqp: C
    (n_rows, n_x) contiguous, lower = np.maximum(lower, -bound), upper =
    np.minimum(upper, bound) (a NaN kept, as numpy keeps it)."""
    n_x = Cb.shape[1] - 4
    for k in range(n_rows):
        for c in range(n_x):
            C[k, c] = Cb[k, c]
        lo, up = Cb[k, n_x], Cb[k, n_x + 1]
        lower[k] = -bound if lo < -bound else lo
        upper[k] = bound if up > bound else up


@njit(cache=True, nogil=True)
def apply_point(x, basis, Cb, n_rows, barb, n_bar, tol, du_max, c_ddot_max, c_ddot,
                delta_u, du_out, active, out):
    """The QP point as the command: c_ddot = clip(x[0]), delta_u = clip(B w) into du_out;
    active[k] = 1 (upper side), 2 (lower side), 3 (both) within tol (active_rows); out =
    c_ddot, the barrier rows' largest shortfall (slack), correction."""
    n, n_j, r = basis.shape
    n_x = 1 + n * r
    c_out = min(max(x[0], -c_ddot_max), c_ddot_max)
    for i in range(n):
        for j in range(n_j):
            acc = 0.0
            for k in range(r):
                acc += basis[i, j, k] * x[1 + i * r + k]
            du_out[i, j] = min(max(acc, -du_max[j]), du_max[j])
    for k in range(n_rows):
        cx = 0.0
        for c in range(n_x):
            cx += Cb[k, c] * x[c]
        active[k] = (1 if Cb[k, n_x + 1] - cx <= tol else 0) + (
            2 if cx - Cb[k, n_x] <= tol else 0)
    slack = 0.0
    for b in range(n_bar):
        rate = barb[b, n_x]
        for c in range(n_x):
            rate += barb[b, c] * x[c]
        slack = max(slack, barb[b, n_x + 1] - rate)
    out[0] = c_out
    out[1] = slack
    out[2] = correction(c_out, c_ddot, du_out, delta_u, c_ddot_max, du_max)


@njit(cache=True, nogil=True)
def correction(c_out, c_ddot, du_out, delta_u, c_ddot_max, du_max):
    """|filtered - policy| in normalised action units (ShieldReport.correction)."""
    acc = 0.0
    for i in range(du_out.shape[0]):
        for j in range(du_out.shape[1]):
            d = (du_out[i, j] - delta_u[i, j]) / du_max[j]
            acc += d * d
    d = (c_out - c_ddot) / c_ddot_max
    return math.sqrt(d * d + acc)
