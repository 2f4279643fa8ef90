"""Compiled kernel of the safety field and its affine rate (behind shields.field).

The same quadrature rule as shields.field_quadrature (the numpy reference, which the
tests hold this kernel to): Gauss-Legendre chunks in tau, s = s* + (h/|e|) sinh(tau),
cut at the grid tau = (k - 1/2) chunk_width and at the robot-speed breakpoints around
m_h, and the same integrands (eqs. 14-20). Written as loops over segments x human
points x pieces x chunks x nodes, so nothing is materialised but a few accumulators:
the numpy version is a fixed sequence of ~120 array calls whose overhead sets its time,
this one is arithmetic only. Sums run in another order than numpy's, and the pair
coefficients are formed from differences (r0 = p0 - po) rather than expanded dot
products, so the two agree to rounding (~1e-13 relative), not bit for bit.

sinh and cosh at a chunk's nodes come from the addition formulas: one expm1 for the
chunk's centre, and for the offsets a table (an interior chunk, of full width) or one
expm1 per pair of symmetric nodes (expm1 keeps sinh accurate at tiny tau, where a short
segment puts every node); one exp per node gives tanh.
Compiled on first use with numba (cache=True: later processes load it from
__pycache__); see README, Performance.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from shields.field_quadrature import D_EPS, M_C3, M_C4, M_C5, M_D, STILL_FRACTION, _rule

# Reassociation, contraction and approximate reciprocals only: no-NaN / no-inf flags
# would let LLVM drop the finiteness check.
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
N_BREAKS = 17  # 0, s_v - gap, 13 graded points, s_v + gap, 1 (field_quadrature._pieces)


@njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _exp_tanh(x: float) -> float:
    """tanh(x) = 1 - 2 / (exp(2 x) + 1): absolute error ~1e-16 (tanh(20) = 1 in double)."""
    return 1.0 - 2.0 / (math.exp(2.0 * min(max(x, -20.0), 20.0)) + 1.0)


# The node sums of one chunk, per speed kind (rows of field_quadrature._integrate, before
# the chunk weight): f ch, ddot ch, then the moments of m sech^2 (s^0, s^1, s^2), of
# m sech^2 ddot^2 and, for slow chunks, of c2 (s^0, s^1, s^2).
@njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _nodes_fast(chs, sh, wn, b, s_star, h, rho0, rho1, rho2):
    sf = srate = sm0 = sm1 = sm2 = slast = 0.0
    for n in range(sh.shape[0]):
        ch = chs[n]
        s = sh[n] * b + s_star
        d = ch * h
        ddot = ((s * rho2 + rho1) * s + rho0) / d
        t = _exp_tanh(ddot)
        w = wn[n]
        sech = w * (1.0 - t * t)
        sf += w * ((t + d) * ch)
        srate += w * (ddot * ch)
        sm0 += sech
        sm1 += sech * s
        sm2 += sech * s * s
        slast += sech * ddot * ddot
    return sf, srate, sm0, sm1, sm2, slast


@njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _nodes_still(chs, sh, wn, b, s_star, h, rho0, rho1, rho2, f_min):
    sf = srate = 0.0
    for n in range(sh.shape[0]):
        ch = chs[n]
        s = sh[n] * b + s_star
        d = ch * h
        ddot = ((s * rho2 + rho1) * s + rho0) / d
        sf += wn[n] * ((d + f_min) * ch)
        srate += wn[n] * (ddot * ch)
    return sf, srate


@njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _nodes_slow(chs, sh, wn, b, s_star, h, rho0, rho1, rho2, f_min, vvc0, vvc1, vvc2):
    sf = srate = sm0 = sm1 = sm2 = slast = sc0 = sc1 = sc2 = 0.0
    for n in range(sh.shape[0]):
        ch = chs[n]
        s = sh[n] * b + s_star
        d = ch * h
        ddot = ((s * rho2 + rho1) * s + rho0) / d
        t = _exp_tanh(ddot)
        w = wn[n]
        x2 = min(max((s * vvc0 + vvc1) * s + vvc2, 0.0), 1.0)  # |pdot|^2 / m_h^2
        xs = math.sqrt(x2)
        mm = ((x2 * M_C5 + M_C3) + M_C4 * xs) * x2 * xs  # m (eq. 15)
        t_m = t - f_min
        sf += w * (((t + d) - (1.0 - mm) * t_m) * ch)
        srate += w * (ddot * ch)
        sech = w * ((1.0 - t * t) * mm)
        sm0 += sech
        sm1 += sech * s
        sm2 += sech * s * s
        slast += sech * ddot * ddot
        c2 = w * ((xs - 1.0) * (xs - 1.0) * xs * t_m * ch)  # m'(x) / x over M_D, times ds
        sc0 += c2
        sc1 += c2 * s
        sc2 += c2 * s * s
    return sf, srate, sm0, sm1, sm2, slast, sc0, sc1, sc2


@njit(cache=True, nogil=True, fastmath=_FAST)
def field_kernel(seg, hum, twin, m_h, f_min, gated, x, wgt, width, grading,
                 per_robot, w_per_robot, weights, counts):
    """F-bar_i, w_i and the endpoint weights (W0, W1) of the affine rate, for V human
    variants of one robot state (the same human positions, their own velocities and
    accelerations, gated or not), sharing what does not depend on the variant: the
    segments' speed pieces, the pair geometry (s*, h, the chunks) and sinh, cosh at
    every node. Each variant's result is that of a call with it alone.

    seg (N, L, 12): p0, p1, v0, v1; hum (V, n_o, 9): p, v, a; twin (V,): the first
    variant with the same hum rows (a variant whose twin runs the same piece reuses its
    node sums: the gated and the ungated field of one human share every uncut
    segment); gated (V,) bool. Writes
    per_robot (V, N), w_per_robot (V, N), weights (V, 2, N, L, 3) and counts (V, 2): the
    node count and the number of segments cut into speed pieces (none: the gate changed
    nothing, the result equals the ungated one); returns the node count, or -1 if an
    input is not finite (the caller names it).
    """
    n_r, n_l, n_o, n_n = seg.shape[0], seg.shape[1], hum.shape[1], x.shape[0]
    n_v = hum.shape[0]
    for k in range(seg.size):
        if not math.isfinite(seg.flat[k]):
            return -1
    for k in range(hum.size):
        if not math.isfinite(hum.flat[k]):
            return -1
    eps2 = D_EPS * D_EPS
    m2 = m_h * m_h
    inv_m2 = 1.0 / m2
    still2 = (STILL_FRACTION * m_h) ** 2
    inv_width = 1.0 / width
    k_c2 = M_D / m2
    e0 = np.empty(n_n)
    e1 = np.empty(n_n)
    wn = np.empty(n_n)
    sh_full = np.empty(n_n)  # sinh, cosh of a full chunk's node offsets from its centre
    ch_full = np.empty(n_n)
    sh_buf = np.empty(n_n)  # sinh(tau), cosh(tau) at a chunk's nodes
    ch_buf = np.empty(n_n)
    n_half = n_n // 2
    for n in range(n_n):
        e0[n] = 0.5 * width * (1.0 - x[n])
        e1[n] = 0.5 * width * (1.0 + x[n])
        wn[n] = wgt[n] * (0.5 * width / n_o)
        sh_full[n] = math.sinh(0.5 * width * x[n])
        ch_full[n] = math.cosh(0.5 * width * x[n])
    n_g = grading.shape[0]
    breaks = np.empty(N_BREAKS)
    # pass 0: the speed pieces (gated variants, on a cut segment); pass 1: one fast piece
    s_lo = np.empty((2, N_BREAKS - 1))
    s_hi = np.empty((2, N_BREAKS - 1))
    kind = np.empty((2, N_BREAKS - 1), dtype=np.int64)
    n_pieces = np.zeros(2, dtype=np.int64)
    in_pass = np.zeros((2, n_v), dtype=np.bool_)
    any_gated = False
    for v in range(n_v):
        any_gated = any_gated or gated[v]
    poc = np.empty((n_o, 3))
    for j in range(n_o):
        for a in range(3):
            poc[j, a] = hum[0, j, a] - hum[0, 0, a]  # centred on the first human point
    # per variant: robot sums, segment moments, pair sums, pair coefficients
    f_r = np.empty(n_v)
    w_r = np.empty(n_v)
    mom = np.empty((n_v, 12))  # m1_0..2, m2_0..2, q0 xyz, q1 xyz
    pair = np.empty((n_v, 8))  # pf, pw, c1_0..2, c2_0..2
    coef = np.empty((n_v, 4))  # rho0, rho1, acc0, acc1 (rho2 and acc2 are shared)
    sums = np.empty((n_v, 9))  # a chunk's node sums, per variant
    node_count = np.zeros(n_v, dtype=np.int64)
    cut_count = np.zeros(n_v, dtype=np.int64)
    n_nodes = 0
    for r in range(n_r):
        f_r[:] = 0.0
        w_r[:] = 0.0
        for seg_l in range(n_l):
            p0x = seg[r, seg_l, 0] - hum[0, 0, 0]
            p0y = seg[r, seg_l, 1] - hum[0, 0, 1]
            p0z = seg[r, seg_l, 2] - hum[0, 0, 2]
            ex = seg[r, seg_l, 3] - seg[r, seg_l, 0]
            ey = seg[r, seg_l, 4] - seg[r, seg_l, 1]
            ez = seg[r, seg_l, 5] - seg[r, seg_l, 2]
            v0x, v0y, v0z = seg[r, seg_l, 6], seg[r, seg_l, 7], seg[r, seg_l, 8]
            dvx = seg[r, seg_l, 9] - v0x
            dvy = seg[r, seg_l, 10] - v0y
            dvz = seg[r, seg_l, 11] - v0z
            ee = ex * ex + ey * ey + ez * ez
            vv2 = dvx * dvx + dvy * dvy + dvz * dvz
            v0dv = v0x * dvx + v0y * dvy + v0z * dvz
            vv1 = 2.0 * v0dv
            vv0 = v0x * v0x + v0y * v0y + v0z * v0z
            inv_len2 = 1.0 / max(ee, eps2)
            inv_len = math.sqrt(inv_len2)
            if ee <= eps2:  # a point: s* = 0
                inv_len2 = 0.0
            # speed pieces (field_quadrature._pieces): still 0, slow 1, fast 2
            n_pieces[1] = 1
            s_lo[1, 0], s_hi[1, 0], kind[1, 0] = 0.0, 1.0, 2
            cut = any_gated and min(vv0, vv0 + v0dv, vv0 + vv1 + vv2) < m2
            if cut:
                n_pc = 1
                s_lo[0, 0], s_hi[0, 0], kind[0, 0] = 0.0, 1.0, 2
                top = max(vv0, vv0 + vv1 + vv2)
                whole = 2 - (1 if top <= still2 else 0) - (1 if top == 0.0 else 0)
                a = max(vv2, eps2)
                s_v = vv1 / a * -0.5
                v_min2 = max(vv1 * s_v * 0.5 + vv0, 0.0)
                gap = math.sqrt((m2 - min(v_min2, m2)) / a)
                if abs(s_v - 0.5) < gap + 0.5 and gap > 0.0 and whole == 2:
                    c = math.sqrt(v_min2 / a)
                    breaks[0] = 0.0
                    breaks[N_BREAKS - 1] = 1.0
                    breaks[1] = min(max(-gap + s_v, 0.0), 1.0)
                    for g in range(n_g):
                        grade = max(min(c * grading[g], gap), -gap)
                        breaks[2 + g] = min(max(grade + s_v, 0.0), 1.0)
                    breaks[N_BREAKS - 2] = min(max(gap + s_v, 0.0), 1.0)
                    n_pc = 0
                    for q in range(N_BREAKS - 1):
                        if breaks[q + 1] > breaks[q]:
                            s_lo[0, n_pc], s_hi[0, n_pc] = breaks[q], breaks[q + 1]
                            kind[0, n_pc] = 2 if q == 0 or q == N_BREAKS - 2 else 1
                            n_pc += 1
                else:
                    kind[0, 0] = whole
                n_pieces[0] = n_pc
            for v in range(n_v):
                in_pass[0, v] = cut and gated[v]
                in_pass[1, v] = not in_pass[0, v]
                if in_pass[0, v]:
                    cut_count[v] += 1
            vvc0, vvc1, vvc2 = vv2 * inv_m2, vv1 * inv_m2, vv0 * inv_m2
            # the moments over j of c1 (plain and times po_j) and of c2
            mom[:] = 0.0
            for j in range(n_o):
                r0x, r0y, r0z = p0x - poc[j, 0], p0y - poc[j, 1], p0z - poc[j, 2]
                r0e = r0x * ex + r0y * ey + r0z * ez
                s_star = -r0e * inv_len2
                h2 = (r0x * r0x + r0y * r0y + r0z * r0z) + r0e * s_star
                h = math.sqrt(max(h2, eps2))
                b = h * inv_len
                r0dv = r0x * dvx + r0y * dvy + r0z * dvz
                rho2 = ex * dvx + ey * dvy + ez * dvz
                acc2 = vv2
                for v in range(n_v):
                    u0x, u0y, u0z = v0x - hum[v, j, 3], v0y - hum[v, j, 4], v0z - hum[v, j, 5]
                    coef[v, 0] = r0x * u0x + r0y * u0y + r0z * u0z
                    coef[v, 1] = r0dv + (ex * u0x + ey * u0y + ez * u0z)
                    coef[v, 2] = (u0x * u0x + u0y * u0y + u0z * u0z) \
                        - (r0x * hum[v, j, 6] + r0y * hum[v, j, 7] + r0z * hum[v, j, 8])
                    coef[v, 3] = 2.0 * (u0x * dvx + u0y * dvy + u0z * dvz) \
                        - (ex * hum[v, j, 6] + ey * hum[v, j, 7] + ez * hum[v, j, 8])
                pair[:] = 0.0
                for ps in range(2):
                    if ps == 0 and not cut:
                        continue
                    busy = False
                    for v in range(n_v):
                        busy = busy or in_pass[ps, v]
                    if not busy:
                        continue
                    for pc in range(n_pieces[ps]):
                        kd = kind[ps, pc]
                        ua = math.asinh((s_lo[ps, pc] - s_star) / b) * inv_width
                        ub = math.asinh((s_hi[ps, pc] - s_star) / b) * inv_width
                        cell_a = np.rint(ua)
                        n_ch = int(np.rint(ub) - cell_a) + 1
                        for ci in range(n_ch):
                            lo = max(ua, cell_a - 0.5 + ci)
                            hi = min(ub, cell_a + 0.5 + ci)
                            # sinh, cosh at tau = centre + offset: the addition formulas,
                            # with the offsets' from a table (a full chunk) or from expm1
                            # for half the nodes (the rule is symmetric); expm1 keeps sinh
                            # accurate at tiny tau, where a short segment puts every node
                            e_c = math.expm1(0.5 * width * (lo + hi))
                            i_c = 1.0 / (1.0 + e_c)
                            s_c = 0.5 * e_c * (1.0 + i_c)
                            c_c = 0.5 * ((1.0 + e_c) + i_c)
                            if lo == cell_a - 0.5 + ci and hi == cell_a + 0.5 + ci:
                                for n in range(n_n):
                                    sh_buf[n] = s_c * ch_full[n] + c_c * sh_full[n]
                                    ch_buf[n] = c_c * ch_full[n] + s_c * sh_full[n]
                            else:
                                hw = 0.5 * width * (hi - lo)
                                for n in range(n_half):
                                    e_d = math.expm1(hw * x[n])
                                    i_d = 1.0 / (1.0 + e_d)
                                    sh_d = 0.5 * e_d * (1.0 + i_d)
                                    ch_d = 0.5 * ((1.0 + e_d) + i_d)
                                    sh_buf[n] = s_c * ch_d + c_c * sh_d
                                    ch_buf[n] = c_c * ch_d + s_c * sh_d
                                    m = n_n - 1 - n
                                    sh_buf[m] = s_c * ch_d - c_c * sh_d
                                    ch_buf[m] = c_c * ch_d - s_c * sh_d
                                if n_n % 2:
                                    sh_buf[n_half] = s_c
                                    ch_buf[n_half] = c_c
                            wt = (hi - lo) * b  # ds = b cosh(tau) dtau
                            wd = wt / h  # ds / d = dtau / |e|
                            for v in range(n_v):
                                if not in_pass[ps, v]:
                                    continue
                                tw = twin[v]
                                if tw < v and in_pass[ps, tw]:  # the same sums: reuse
                                    for k in range(9):
                                        sums[v, k] = sums[tw, k]
                                else:
                                    rho0, rho1 = coef[v, 0], coef[v, 1]
                                    if kd == 2:
                                        sums[v, 0], sums[v, 1], sums[v, 2], sums[v, 3], \
                                            sums[v, 4], sums[v, 5] = _nodes_fast(
                                                ch_buf, sh_buf, wn, b, s_star, h, rho0, rho1,
                                                rho2)
                                        sums[v, 6] = sums[v, 7] = sums[v, 8] = 0.0
                                    elif kd == 0:
                                        sums[v, 0], sums[v, 1] = _nodes_still(
                                            ch_buf, sh_buf, wn, b, s_star, h, rho0, rho1, rho2,
                                            f_min)
                                        for k in range(2, 9):
                                            sums[v, k] = 0.0
                                    else:
                                        sums[v, 0], sums[v, 1], sums[v, 2], sums[v, 3], \
                                            sums[v, 4], sums[v, 5], sums[v, 6], sums[v, 7], \
                                            sums[v, 8] = _nodes_slow(
                                                ch_buf, sh_buf, wn, b, s_star, h, rho0, rho1,
                                                rho2, f_min, vvc0, vvc1, vvc2)
                                sf, srate, sm0, sm1, sm2, slast = sums[v, 0], sums[v, 1], \
                                    sums[v, 2], sums[v, 3], sums[v, 4], sums[v, 5]
                                sc0, sc1, sc2 = sums[v, 6], sums[v, 7], sums[v, 8]
                                node_count[v] += n_n
                                pair[v, 0] += sf * wt
                                sm0 *= wd
                                sm1 *= wd
                                sm2 *= wd
                                pair[v, 1] += srate * wt + (coef[v, 2] * sm0 + coef[v, 3] * sm1
                                                            + acc2 * sm2) - slast * wd
                                pair[v, 2] += sm0
                                pair[v, 3] += sm1
                                pair[v, 4] += sm2
                                pair[v, 5] += sc0 * wt
                                pair[v, 6] += sc1 * wt
                                pair[v, 7] += sc2 * wt
                for v in range(n_v):
                    f_r[v] += pair[v, 0]
                    w_r[v] += pair[v, 1]
                    for k in range(3):
                        mom[v, k] += pair[v, 2 + k]
                        mom[v, 3 + k] += pair[v, 5 + k]
                    for a in range(3):
                        mom[v, 6 + a] += (pair[v, 2] - pair[v, 3]) * poc[j, a]
                        mom[v, 9 + a] += pair[v, 3] * poc[j, a]
            # W0 = sum_j int (1 - s) [c1 (p - po_j) + c2' pdot], W1 the same with s, and
            # p - po_j = (p0 - po_j) + e s, pdot = v0 + dv s (c2' = c2 M_D / m_h^2)
            for v in range(n_v):
                a0p, a0e = mom[v, 0] - mom[v, 1], mom[v, 1] - mom[v, 2]
                a0v, a0d = k_c2 * (mom[v, 3] - mom[v, 4]), k_c2 * (mom[v, 4] - mom[v, 5])
                a1p, a1e, a1v, a1d = mom[v, 1], mom[v, 2], k_c2 * mom[v, 4], k_c2 * mom[v, 5]
                weights[v, 0, r, seg_l, 0] = a0p * p0x + a0e * ex + a0v * v0x + a0d * dvx \
                    - mom[v, 6]
                weights[v, 0, r, seg_l, 1] = a0p * p0y + a0e * ey + a0v * v0y + a0d * dvy \
                    - mom[v, 7]
                weights[v, 0, r, seg_l, 2] = a0p * p0z + a0e * ez + a0v * v0z + a0d * dvz \
                    - mom[v, 8]
                weights[v, 1, r, seg_l, 0] = a1p * p0x + a1e * ex + a1v * v0x + a1d * dvx \
                    - mom[v, 9]
                weights[v, 1, r, seg_l, 1] = a1p * p0y + a1e * ey + a1v * v0y + a1d * dvy \
                    - mom[v, 10]
                weights[v, 1, r, seg_l, 2] = a1p * p0z + a1e * ez + a1v * v0z + a1d * dvz \
                    - mom[v, 11]
        for v in range(n_v):
            per_robot[v, r] = f_r[v]
            w_per_robot[v, r] = w_r[v]
    for v in range(n_v):
        counts[v, 0] = node_count[v]
        counts[v, 1] = cut_count[v]
        n_nodes += node_count[v]
    return n_nodes


def rule_tables(nodes: int, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1], and the speed grading (sorted)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    return x, w, np.ascontiguousarray(_rule(nodes, width)[2][:, 0])
