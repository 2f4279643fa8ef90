"""Compiled arithmetic of one shield tick (behind shields.filter, numba).

The same formulas as the numpy code that stays the reference and that the tests hold
this to (~1e-12, tests/shields/test_tick_kernel.py): the null-space bases (eq. 36), the
field rates g = sum_l W^T J (eq. 25 before the reduction), the capsule clearances
(shields.clearance), the hard rows (32)-(36) (shields.cbf), the barrier rows (31),
(31r), (31b), (31c) (shields.barriers), the QP assembly (shields.qp), the protective
brake (shields.brake) and the numbers of the approach tests (shields.filter). One call
per tick: the numpy code is ~500 array calls on a few dozen numbers each, whose
fixed overhead was the tick's time. Sums run in another order than numpy's, so the
two agree to rounding, not bit for bit.

The null-space basis is the one exception in kind: a Householder QR of J_i^T (its
last J - 6 columns of Q), not the SVD of shields.cbf.null_space_basis (~20 us per 6x8
matrix in LAPACK). Both are orthonormal bases of (a subspace of, at a singularity)
null(J_i) of the same size; the QP over w = B^T delta_u is the same problem in
rotated coordinates (P = diag(delta2, delta1 I) is invariant), so its point in
(c_ddot, delta_u), the active rows and every reported number agree to rounding.

No fastmath: the approach tests compare IEEE infinities and NaNs (a stop time of
inf) exactly as the numpy code does. Compiled on first use (cache=True).
"""

from __future__ import annotations

import math

import numpy as np
from numba import literal_unroll, njit, types

#: Floors, as in the reference modules (shields.clearance, shields.cbf, shields.qp).
GEOMETRY_EPS = 1e-9
ROW_NORM_FLOOR = 1e-12
AUTHORITY_FLOOR = 1e-9
ROW_BOUND_CAP = 1e4
BRAKE_BISECTIONS = 60

# prm: the parameters, packed once per filter (shields.filter._pack_params)
(P_GAMMA_F, P_GAMMA_C, P_K0, P_K1, P_GAMMA_V, P_DELTA1, P_DELTA2, P_TORQUE_MARGIN,
 P_EPS, P_C_MIN, P_C_DECEL, P_C_GAMMA, P_C_HORIZON, P_C_MAX_ROWS, P_C_RELEASE,
 P_REACTION, P_REST, P_RELEASE_MARGIN, P_EXACT, N_PRM) = range(20)
# so: scalar results
(S_LAM, S_BRAKE_C_DDOT, S_STOP_TIME, S_VIOLATION, S_MARGIN, S_HUMAN, S_ROBOTS,
 S_PREDICTED, S_HORIZON, S_LOWER_MARGIN, S_CLR_MIN, S_GAP_K, S_CLR_K, S_RC_K, S_HC_K,
 S_GAP_MIN, S_BARRIER_MIN, S_BRAKE_SLACK, S_C_LO, S_C_HI, S_MAX_QD, N_SO) = range(22)
# io: integer results
(I_STATUS, I_N_PAIRS, I_K_ROBOT, I_K_SEG, I_K_BONE, I_N_BAR, I_N_KEPT, I_HOLDS,
 I_BASIS_GIVEN, N_IO) = range(10)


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
        worst = min(worst, condition(task_jac[i]))
        for col in range(j - m):  # Q e_{m + col} = H_0 ... H_{m-1} e_{m + col}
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
    return worst


@njit(cache=True, nogil=True, inline="always")
def _clip01(x):
    return min(max(x, 0.0), 1.0)


#: Slack (m) on the sphere bound of a capsule pair's clearance, far above rounding.
BOUND_SLACK = 1e-6


@njit(cache=True, nogil=True)
def clearance_pairs(seg_p0, seg_p1, seg_v0, seg_v1, human_p, human_v, used, bones,
                    radius_l, bone_radius, stop, window, prm, pair_f, pair_i, so):
    """The (robot, used segment, bone) pairs of shields.clearance.clearances, in its
    order: pair_f (P, 8) = clearance, robot_rate, human_rate, robot_closing,
    human_closing, s, t, max(axis distance, eps), and pair_i (P, 3) = robot, segment,
    bone. Returns the number of pairs written.

    A pair is left out only when a lower bound on its clearance (the axes' bounding
    spheres, less BOUND_SLACK) shows that it cannot matter: the bound is at least the
    row horizon (no row), its approach gap and its barrier, bounded with the segment's
    largest endpoint speed and the human's mean speed, pass the approach test and the
    release margins, and it is not below the least clearance found (written to so as
    S_CLR_MIN, exact). Every pair within the horizon is computed exactly, and every
    test reads the same outcome as over all pairs (shields.filter._approach)."""
    n = seg_p0.shape[0]
    n_o = human_p.shape[0]
    n_b = bones.shape[0]
    c_min, decel, horizon, release = prm[P_C_MIN], prm[P_C_DECEL], prm[P_C_HORIZON], \
        prm[P_C_RELEASE]
    hmx = hmy = hmz = 0.0  # the mean human velocity
    for j in range(n_o):
        hmx += human_v[j, 0]
        hmy += human_v[j, 1]
        hmz += human_v[j, 2]
    hmx /= n_o
    hmy /= n_o
    hmz /= n_o
    h_speed = math.sqrt(hmx * hmx + hmy * hmy + hmz * hmz)
    # per bone: ends, axis, velocities, bounding sphere
    bq = np.empty((n_b, 16))
    for bi in range(n_b):
        i0, i1 = bones[bi, 0], bones[bi, 1]
        ex = ey = ez = 0.0
        for k in range(3):
            bq[bi, k] = human_p[i0, k]
            bq[bi, 3 + k] = human_p[i1, k] - human_p[i0, k]
            bq[bi, 6 + k] = human_v[i0, k]
            bq[bi, 9 + k] = human_v[i1, k] - human_v[i0, k]
            bq[bi, 12 + k] = 0.5 * (human_p[i0, k] + human_p[i1, k])
        ex, ey, ez = bq[bi, 3], bq[bi, 4], bq[bi, 5]
        bq[bi, 15] = 0.5 * math.sqrt(ex * ex + ey * ey + ez * ez) + bone_radius[bi]
    eps2 = GEOMETRY_EPS * GEOMETRY_EPS
    eps4 = GEOMETRY_EPS ** 4
    skipped = np.empty(n * used.shape[0] * n_b, dtype=np.int64)
    n_skipped = 0
    clr_min = math.inf
    k_pair = 0
    for i in range(n):
        for li in range(used.shape[0]):
            l = used[li]
            p0x, p0y, p0z = seg_p0[i, l, 0], seg_p0[i, l, 1], seg_p0[i, l, 2]
            d1x, d1y, d1z = seg_p1[i, l, 0] - p0x, seg_p1[i, l, 1] - p0y, seg_p1[i, l, 2] - p0z
            v0x, v0y, v0z = seg_v0[i, l, 0], seg_v0[i, l, 1], seg_v0[i, l, 2]
            v1x, v1y, v1z = seg_v1[i, l, 0], seg_v1[i, l, 1], seg_v1[i, l, 2]
            a = d1x * d1x + d1y * d1y + d1z * d1z
            a_ok = a > eps2
            a_safe = a if a_ok else 1.0
            cx, cy, cz = p0x + 0.5 * d1x, p0y + 0.5 * d1y, p0z + 0.5 * d1z
            reach = 0.5 * math.sqrt(a) + radius_l[li] + BOUND_SLACK
            v_max = math.sqrt(max(v0x * v0x + v0y * v0y + v0z * v0z,
                                  v1x * v1x + v1y * v1y + v1z * v1z))
            for bi in range(n_b):
                # the sphere bound: clearance >= |centres| - half lengths - radii
                gx, gy, gz = cx - bq[bi, 12], cy - bq[bi, 13], cz - bq[bi, 14]
                bound = math.sqrt(gx * gx + gy * gy + gz * gz) - reach - bq[bi, 15]
                if bound >= horizon and bound - c_min - v_max * v_max / (2.0 * decel) \
                        >= release and (bound - c_min - 0.5 * v_max * stop) \
                        - h_speed * window >= max(release, 0.0):
                    skipped[n_skipped] = (i * used.shape[0] + li) * n_b + bi
                    n_skipped += 1
                    continue
                clr_min = min(clr_min, _pair(
                    p0x, p0y, p0z, d1x, d1y, d1z, v0x, v0y, v0z, v1x, v1y, v1z, a, a_ok,
                    a_safe, bq, bi, radius_l[li] + bone_radius[bi], hmx, hmy, hmz, eps2,
                    eps4, pair_f, k_pair))
                pair_i[k_pair, 0] = i
                pair_i[k_pair, 1] = l
                pair_i[k_pair, 2] = bi
                k_pair += 1
    # a skipped pair can still hold the least clearance (every pair far): compute those
    # whose bound is below the least found, exactly, for it alone
    scratch = np.empty((1, 8))
    for q in range(n_skipped):
        code = skipped[q]
        bi = code % n_b
        li = (code // n_b) % used.shape[0]
        i = code // (n_b * used.shape[0])
        l = used[li]
        p0x, p0y, p0z = seg_p0[i, l, 0], seg_p0[i, l, 1], seg_p0[i, l, 2]
        d1x, d1y, d1z = seg_p1[i, l, 0] - p0x, seg_p1[i, l, 1] - p0y, seg_p1[i, l, 2] - p0z
        a = d1x * d1x + d1y * d1y + d1z * d1z
        cx, cy, cz = p0x + 0.5 * d1x, p0y + 0.5 * d1y, p0z + 0.5 * d1z
        gx, gy, gz = cx - bq[bi, 12], cy - bq[bi, 13], cz - bq[bi, 14]
        bound = math.sqrt(gx * gx + gy * gy + gz * gz) - (
            0.5 * math.sqrt(a) + radius_l[li] + BOUND_SLACK) - bq[bi, 15]
        if bound < clr_min:
            clr_min = min(clr_min, _pair(
                p0x, p0y, p0z, d1x, d1y, d1z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, a, a > eps2,
                a if a > eps2 else 1.0, bq, bi, radius_l[li] + bone_radius[bi], 0.0, 0.0,
                0.0, eps2, eps4, scratch, 0))
    so[S_CLR_MIN] = clr_min
    return k_pair


@njit(cache=True, nogil=True, inline="always")
def _pair(p0x, p0y, p0z, d1x, d1y, d1z, v0x, v0y, v0z, v1x, v1y, v1z, a, a_ok, a_safe,
          bq, bi, radius, hmx, hmy, hmz, eps2, eps4, pair_f, k):
    """One pair into pair_f[k] (closest_axis_points, then the rates); its clearance."""
    q0x, q0y, q0z = bq[bi, 0], bq[bi, 1], bq[bi, 2]
    d2x, d2y, d2z = bq[bi, 3], bq[bi, 4], bq[bi, 5]
    rx, ry, rz = p0x - q0x, p0y - q0y, p0z - q0z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    b = d1x * d2x + d1y * d2y + d1z * d2z
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz
    e_ok = e > eps2
    e_safe = e if e_ok else 1.0
    denom = a * e - b * b
    parallel = denom <= 1e-12 * max(a * e, eps4)
    s = 0.0 if parallel else (b * f - c * e) / denom
    s = _clip01(s) if a_ok else 0.0
    if a_ok and not e_ok:  # the bone is a point
        s = _clip01(-c / a_safe)
    t = (b * s + f) / e_safe if e_ok else 0.0
    t_clamped = _clip01(t)
    if a_ok and t != t_clamped:
        s = _clip01((b * t_clamped - c) / a_safe)
    t = t_clamped
    gx = (p0x + s * d1x) - (q0x + t * d2x)
    gy = (p0y + s * d1y) - (q0y + t * d2y)
    gz = (p0z + s * d1z) - (q0z + t * d2z)
    dist = math.sqrt(gx * gx + gy * gy + gz * gz)
    inv = max(dist, GEOMETRY_EPS)
    nx, ny, nz = gx / inv, gy / inv, gz / inv
    u0x, u0y, u0z = bq[bi, 6], bq[bi, 7], bq[bi, 8]
    rr = nx * (v0x + s * (v1x - v0x)) + ny * (v0y + s * (v1y - v0y)) \
        + nz * (v0z + s * (v1z - v0z))
    hr = nx * (u0x + t * bq[bi, 9]) + ny * (u0y + t * bq[bi, 10]) + nz * (u0z + t * bq[bi, 11])
    c0 = nx * v0x + ny * v0y + nz * v0z
    c1 = nx * v1x + ny * v1y + nz * v1z
    hc = nx * hmx + ny * hmy + nz * hmz
    clearance = dist - radius
    pair_f[k, 0] = clearance
    pair_f[k, 1] = rr
    pair_f[k, 2] = -hr
    pair_f[k, 3] = max(0.0, -min(c0, c1))
    pair_f[k, 4] = max(0.0, hc)
    pair_f[k, 5] = s
    pair_f[k, 6] = t
    pair_f[k, 7] = inv
    return clearance


@njit(cache=True, nogil=True)
def _pair_normal(seg_p0, seg_p1, human_p, bones, pair_f, pair_i, k, normal):
    i, l, bi = pair_i[k, 0], pair_i[k, 1], pair_i[k, 2]
    s, t, inv = pair_f[k, 5], pair_f[k, 6], pair_f[k, 7]
    p0, p1 = seg_p0[i, l], seg_p1[i, l]
    q0, q1 = human_p[bones[bi, 0]], human_p[bones[bi, 1]]
    for a in range(3):
        normal[a] = ((p0[a] + s * (p1[a] - p0[a])) - (q0[a] + t * (q1[a] - q0[a]))) / inv


@njit(cache=True, nogil=True)
def _field_rate(W0, W1, w, seg_jac0, seg_jac1, seg_jdqd0, seg_jdqd1, g):
    """g = sum_l W_k^T seg_jac_k (N, J) and const = sum W_k seg_jdqd_k + w (FieldRate)."""
    n, n_l, _, n_j = seg_jac0.shape
    const = 0.0
    for i in range(n):
        for j in range(n_j):
            g[i, j] = 0.0
        for l in range(n_l):
            for x in range(3):
                w0, w1 = W0[i, l, x], W1[i, l, x]
                for j in range(n_j):
                    g[i, j] += w0 * seg_jac0[i, l, x, j] + w1 * seg_jac1[i, l, x, j]
                const += w0 * seg_jdqd0[i, l, x] + w1 * seg_jdqd1[i, l, x]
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
def _finite_any(a):
    """Whether every element of a (any layout, any numeric dtype) is finite."""
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True, nogil=True)
def all_finite(arrays):
    """Whether every element of a tuple of arrays is finite (ShieldState.validate): any
    layout and dtype (an env's views, int limits); each new combination of array types
    compiles once (cache=True)."""
    for a in literal_unroll(arrays):
        if not _finite_any(a):
            return False
    return True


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


@njit(cache=True, nogil=True)
def _same(a, b):
    if a.ndim != b.ndim:
        return False
    for k in range(a.ndim):
        if a.shape[k] != b.shape[k]:
            return False
    return True


@njit(cache=True, nogil=True)
def _state_ok(q, qd, clik_a, clik_b, task_jac, seg_p0, seg_p1, seg_v0, seg_v1, seg_jac0,
              seg_jac1, seg_jdqd0, seg_jdqd1, human_p, human_v, human_a, mass, bias, q_min,
              q_max, qd_max, tau_max, du_max, delta_u, seg_radius, bones, bone_radius,
              has_bodies, W0t, W1t, W0f, W1f, W0l, W1l, acc_lo, acc_hi, scalars):
    """Whether everything ShieldState.validate checks holds (shapes, finiteness, the
    body fields), delta_u has q's shape and is finite, and the field weights have the
    segments' shape: else the caller runs the reference path for its message."""
    n, n_j = q.shape
    n_l = seg_p0.shape[1]
    n_o = human_p.shape[0]
    if seg_p0.shape[2] != 3 or human_p.shape[1] != 3 or task_jac.shape[0] != n \
            or task_jac.shape[1] != 6 or task_jac.shape[2] != n_j or n_j < 6:
        return False
    for a in (qd, clik_a, clik_b, bias, delta_u, acc_lo, acc_hi):
        if not _same(a, q):
            return False
    for a in (seg_p1, seg_v0, seg_v1, seg_jdqd0, seg_jdqd1, W0t, W1t, W0f, W1f, W0l, W1l):
        if not _same(a, seg_p0):
            return False
    for a in (human_v, human_a):
        if not _same(a, human_p):
            return False
    for a in (seg_jac0, seg_jac1):
        if a.shape[0] != n or a.shape[1] != n_l or a.shape[2] != 3 or a.shape[3] != n_j:
            return False
    if mass.shape[0] != n or mass.shape[1] != n_j or mass.shape[2] != n_j:
        return False
    for a in (q_min, q_max, qd_max, tau_max, du_max):
        if a.shape[0] != n_j:
            return False
    for k in range(scalars.shape[0]):
        if not math.isfinite(scalars[k]):
            return False
    if not (_finite_any(q) and _finite_any(qd) and _finite_any(clik_a)
            and _finite_any(clik_b) and _finite_any(task_jac) and _finite_any(seg_p0)
            and _finite_any(seg_p1) and _finite_any(seg_v0) and _finite_any(seg_v1)
            and _finite_any(seg_jac0) and _finite_any(seg_jac1) and _finite_any(seg_jdqd0)
            and _finite_any(seg_jdqd1) and _finite_any(human_p) and _finite_any(human_v)
            and _finite_any(human_a) and _finite_any(mass) and _finite_any(bias)
            and _finite_any(q_min) and _finite_any(q_max) and _finite_any(qd_max)
            and _finite_any(tau_max) and _finite_any(du_max) and _finite_any(delta_u)):
        return False
    if has_bodies:
        if seg_radius.shape[0] != n_l or bones.shape[1] != 2 \
                or bone_radius.shape[0] != bones.shape[0]:
            return False
        for k in range(n_l):
            x = seg_radius[k]
            if math.isinf(x) or x < 0.0:  # NaN: a segment without a capsule
                return False
        for k in range(bones.shape[0]):
            if not (math.isfinite(bone_radius[k]) and bone_radius[k] >= 0.0):
                return False
            for e in range(2):
                if bones[k, e] < 0 or bones[k, e] >= n_o:
                    return False
    return True


def workspace(n: int, n_j: int, n_l: int, n_b: int, max_rows: int, exact: bool):
    """The arrays shield_tick writes (see there), allocated once per problem size:
    (wsf, wsi) scratch and the sizes of the per-tick arrays (Cb, barb, srcb)."""
    r = n_j - 6
    n_x = 1 + n * r
    m = 1 + n * n_j * (3 if exact else 2)
    n_bar = 3 + max_rows
    n_pairs = n * n_l * n_b
    sizes = (n * n_j * r, 3 * n * n_j, 9, n_x, n_x, 8 * n_pairs, n * n_j, n * n_j, N_SO)
    wsf = np.zeros(sum(sizes))
    wsi = np.zeros(3 * n_pairs + N_IO, dtype=np.int64)
    return wsf, wsi, ((m + n_bar, n_x + 4), (n_bar, n_x + 6), 2 * m + 3 * n_bar)


@njit(cache=True, nogil=True)
def _views(wsf, wsi, n, n_j, r, n_l, n_b):
    """The views of shield_tick's scratch arrays into wsf / wsi (the order of workspace)."""
    n_x = 1 + n * r
    n_pairs = n * n_l * n_b
    o = 0
    basis = wsf[o: o + n * n_j * r].reshape((n, n_j, r))
    o += n * n_j * r
    g = wsf[o: o + 3 * n * n_j].reshape((3, n, n_j))
    o += 3 * n * n_j
    fs = wsf[o: o + 9].reshape((3, 3))
    o += 9
    qvec = wsf[o: o + n_x]
    o += n_x
    x0 = wsf[o: o + n_x]
    o += n_x
    pair_f = wsf[o: o + 8 * n_pairs].reshape((n_pairs, 8))
    o += 8 * n_pairs
    brake_qdd = wsf[o: o + n * n_j].reshape((n, n_j))
    o += n * n_j
    brake_du = wsf[o: o + n * n_j].reshape((n, n_j))
    o += n * n_j
    so = wsf[o: o + N_SO]
    pair_i = wsi[: 3 * n_pairs].reshape((n_pairs, 3))
    io = wsi[3 * n_pairs: 3 * n_pairs + N_IO]
    return basis, g, fs, qvec, x0, pair_f, brake_qdd, brake_du, so, pair_i, io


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
    Writes, through _views: basis (N, J, r); g (3, N, J) and fs (3, 3) = const, mu1,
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
    basis, g, fs, qvec, x0, pair_f, brake_qdd, brake_du, so, pair_i, io = _views(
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
    for l in range(m_all):
        if not math.isnan(seg_radius[l]):
            used[n_used], radius_l[n_used] = l, seg_radius[l]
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
    if io[I_BASIS_GIVEN] == 0 and null_bases(task_jac, basis) < CONDITION_FLOOR:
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
        n_pairs = clearance_pairs(seg_p0, seg_p1, seg_v0, seg_v1, human_p, human_v, used,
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
        i, l = pair_i[k, 0], pair_i[k, 1]
        s = pair_f[k, 5]
        _pair_normal(seg_p0, seg_p1, human_p, bones, pair_f, pair_i, k, normal)
        gain = max(-pair_f[k, 1], 0.0) / decel
        drift = 0.0
        for a in range(3):
            drift += normal[a] * ((1.0 - s) * seg_jdqd0[i, l, a] + s * seg_jdqd1[i, l, a])
        for j in range(n_j):
            jr = 0.0
            for a in range(3):
                jr += normal[a] * ((1.0 - s) * seg_jac0[i, l, a, j] + s * seg_jac1[i, l, a, j])
            gc[i, j] = gain * jr
        const = pair_f[k, 1] + gain * drift
        bar_s[n_bar, 0] = _row(gc, clik_a, clik_b, basis, const, bar[n_bar])
        bar_s[n_bar, 1] = -prm[P_C_GAMMA] * h
        bar_s[n_bar, 2] = h
        bar_i[n_bar, 0], bar_i[n_bar, 1], bar_i[n_bar, 2] = i, l, pair_i[k, 2]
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
    k_min = -1
    gap_min = math.inf
    for k in range(n_pairs):
        gap = (pair_f[k, 0] - c_min - 0.5 * pair_f[k, 3] * stop) - pair_f[k, 4] * window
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
