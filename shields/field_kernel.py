"""Compiled kernel of the safety field and its affine rate (behind shields.field).

The same quadrature rule as shields.field_quadrature (the numpy reference, which the
tests hold this kernel to): Gauss-Legendre chunks in tau, s = s* + (h/|e|) sinh(tau),
cut at the grid tau = (k - 1/2) chunk_width and at the robot-speed breakpoints around
m_h, and the same integrands (eqs. 14-20). Sums run in another order than numpy's, and
the pair coefficients are formed from differences (r0 = p0 - po) rather than expanded
dot products, so the two agree to rounding (~1e-13 relative), not bit for bit.

Laid out for SIMD, one segment at a time: the tau ends of every (human point, piece)
come from one vectorised loop over the points (asinh), the chunks of all of them are
gathered into flat arrays, s, cosh and 1 / cosh at every node from one loop over the
chunks (sinh and cosh by the addition formulas: the chunk centre's from exp, or its
series below 1/2 where e^x - e^-x cancels; the offsets' from their series), shared by
every variant, and each variant's integrands from one loop per node (or symmetric pair
of nodes) over the chunks, tanh through exp. Chunks of segments at rest (m = m' = 0)
get a loop without tanh. The transcendental functions
are shields.simd_math's (no libm call, so LLVM vectorises these loops; numba has no
vector libm without Intel's SVML); error_model="numpy" keeps divisions free of the
zero checks that would stop it. A ~3000-node field is then a few passes over arrays
of a few hundred numbers instead of ~3000 scalar exp calls.

Compiled on first use with numba (cache=True: later processes load it from
__pycache__); see README, Performance.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from shields import simd_math as sm
from shields.field_quadrature import D_EPS, M_C3, M_C4, M_C5, M_D, STILL_FRACTION, _rule

N_BREAKS = 17  # 0, s_v - gap, 13 graded points, s_v + gap, 1 (field_quadrature._pieces)
_OPTS = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_OPTS)
def _finite(a):
    """Whether every element of the C-contiguous array a is finite: no exponent of all
    ones (inf, NaN), in integer arithmetic (vectorised)."""
    bits = a.reshape(a.size).view(np.int64)
    bad = 0
    for k in range(bits.size):
        bad |= (((bits[k] >> 52) & 0x7FF) + 1) >> 11
    return bad == 0


@njit(**_OPTS)
def _finite3(a):
    """Whether every element of the (N, L, 3) array a, in any layout, is finite."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            for k in range(a.shape[2]):
                if not math.isfinite(a[i, j, k]):
                    return False
    return True


@njit(**_OPTS, inline="always")
def _tanh(x: float) -> float:
    """tanh(x) = 1 - 2 / (exp(2 x) + 1): absolute error ~1e-16 (tanh(20) = 1 in double)."""
    return 1.0 - 2.0 / (sm.exp(2.0 * min(max(x, -20.0), 20.0)) + 1.0)


@njit(**_OPTS, inline="always")
def _sinh_cosh_series(x: float) -> tuple[float, float]:
    """(sinh x, cosh x) by their Taylor series to within 1e-18 relative for |x| <= 0.33
    (a node's offset from its chunk's centre: chunk_width / 2 times a Gauss node)."""
    x2 = x * x
    ps = 1.0 / 6227020800.0  # 1 / 13!
    ps = ps * x2 + 1.0 / 39916800.0
    ps = ps * x2 + 1.0 / 362880.0
    ps = ps * x2 + 1.0 / 5040.0
    ps = ps * x2 + 1.0 / 120.0
    ps = ps * x2 + 1.0 / 6.0
    pc = 1.0 / 479001600.0  # 1 / 12!
    pc = pc * x2 + 1.0 / 3628800.0
    pc = pc * x2 + 1.0 / 40320.0
    pc = pc * x2 + 1.0 / 720.0
    pc = pc * x2 + 1.0 / 24.0
    pc = pc * x2 + 0.5
    return x + x * x2 * ps, 1.0 + x2 * pc


@njit(**_OPTS)
def _asinh_all(z, n, inv_width, u):
    """u = asinh(z) / chunk_width over the first n entries (the tau ends, in units of
    chunk_width), one vectorised loop."""
    for k in range(n):
        u[k] = sm.asinh(z[k]) * inv_width


@njit(**_OPTS)
def _node_points(c_lo, c_hi, n_c, width, xh, b_c, s_c, centre_sh, centre_ch, s_n, ch, sech):
    """s, cosh(tau) and its inverse at every node of the chunks (what every variant's
    integrands share): tau's centre 0.5 width (lo + hi) and offsets (hi - lo) xh[n],
    sinh and cosh by the addition formulas (each loop over the chunks), s = s* + b sinh.
    The Gauss nodes are symmetric (xh[n_n - 1 - n] = -xh[n]): sinh is odd and cosh even
    in the offset, so half the nodes' series serve both."""
    n_n = xh.shape[0]
    for c in range(n_c):
        centre_sh[c], centre_ch[c] = sm.sinh_cosh(0.5 * width * (c_lo[c] + c_hi[c]))
    for n in range((n_n + 1) // 2):
        xn = xh[n]
        m = n_n - 1 - n
        for c in range(n_c):
            s_o, c_o = _sinh_cosh_series((c_hi[c] - c_lo[c]) * xn)
            sc, cc = centre_sh[c] * c_o, centre_ch[c] * c_o
            ss, cs = centre_sh[c] * s_o, centre_ch[c] * s_o
            ch_n, ch_m = cc + ss, cc - ss  # offset -x: s_o -> -s_o
            s_n[n, c] = (sc + cs) * b_c[c] + s_c[c]
            s_n[m, c] = (sc - cs) * b_c[c] + s_c[c]
            ch[n, c], ch[m, c] = ch_n, ch_m
            sech[n, c], sech[m, c] = 1.0 / ch_n, 1.0 / ch_m


@njit(**_OPTS, inline="always")
def _fast_node(s, chn, sech, h, inv_h, rho0, rho1, rho2):
    """One node's six terms of _nodes_fast (m = 1): f cosh, ddot cosh, sech^2(ddot)
    times 1, s, s^2 and ddot^2 (d = h cosh: ddot = (rho(s) / h) sech)."""
    g = ((s * rho2 + rho1) * s + rho0) * inv_h  # ddot cosh
    ddot = g * sech
    t = _tanh(ddot)
    q = 1.0 - t * t
    return (t + chn * h) * chn, g, q, q * s, q * s * s, q * ddot * ddot


@njit(**_OPTS)
def _nodes_fast(s_n, ch, sech, wn, c0, c1, h_c, inv_h, rho0, rho1, rho2, out):
    """The node sums of the fast chunks c0 <= c < c1 (m = 1) into out (9, chunks): f ch,
    ddot ch, the moments of sech^2 (s^0, s^1, s^2) and of sech^2 ddot^2
    (field_quadrature._integrate's rows before the chunk weight), and zeros.

    A symmetric pair of nodes (the same weight) per pass: half the read-modify-writes of
    out, and two independent chains of exp for the lanes to overlap. The middle node of
    an odd rule is its own pair at half weight (exact: w / 2 (x + x) = w x)."""
    base = np.uint64(c0)  # unsigned indices: no wraparound test, so LLVM vectorises
    n_n = wn.shape[0]
    for k in range(9):
        for i in range(c1 - c0):
            out[k, base + np.uint64(i)] = 0.0
    for n in range((n_n + 1) // 2):
        m = n_n - 1 - n
        w = wn[n] * (0.5 if m == n else 1.0)
        for i in range(c1 - c0):
            c = base + np.uint64(i)
            h, ih, r0, r1, r2 = h_c[c], inv_h[c], rho0[c], rho1[c], rho2[c]
            a0, a1, a2, a3, a4, a5 = _fast_node(s_n[n, c], ch[n, c], sech[n, c], h, ih,
                                                r0, r1, r2)
            b0, b1, b2, b3, b4, b5 = _fast_node(s_n[m, c], ch[m, c], sech[m, c], h, ih,
                                                r0, r1, r2)
            out[0, c] += w * (a0 + b0)
            out[1, c] += w * (a1 + b1)
            out[2, c] += w * (a2 + b2)
            out[3, c] += w * (a3 + b3)
            out[4, c] += w * (a4 + b4)
            out[5, c] += w * (a5 + b5)


@njit(**_OPTS)
def _nodes_still(s_n, ch, wn, c0, c1, h_c, inv_h, rho0, rho1, rho2, f_min, out):
    """The node sums of the chunks c0 <= c < c1 of segments at rest (m = m' = 0: f = d +
    f_min and fdot = ddot, no tanh) into out (9, chunks): f ch and ddot ch, then zeros."""
    base = np.uint64(c0)  # unsigned indices: no wraparound test, so LLVM vectorises
    for k in range(9):
        for i in range(c1 - c0):
            out[k, base + np.uint64(i)] = 0.0
    for n in range(wn.shape[0]):
        w = wn[n]
        for i in range(c1 - c0):
            c = base + np.uint64(i)
            s = s_n[n, c]
            chn = ch[n, c]
            out[0, c] += w * ((chn * h_c[c] + f_min) * chn)
            out[1, c] += w * (((s * rho2[c] + rho1[c]) * s + rho0[c]) * inv_h[c])


@njit(**_OPTS, inline="always")
def _mixed_node(s, chn, sech, h, inv_h, rho0, rho1, rho2, lo, hi, f_min, vv0, vv1, vv2):
    """One node's terms of _nodes_mixed: those of _fast_node, gated by m(x) (eq. 15),
    and c2 = m'(x) / x (alpha2 - f_min) cosh / M_D; x^2 clamped to [lo, hi]."""
    g = ((s * rho2 + rho1) * s + rho0) * inv_h  # ddot cosh
    ddot = g * sech
    t = _tanh(ddot)
    x2 = min(max((s * vv0 + vv1) * s + vv2, lo), hi)
    xs = math.sqrt(x2)
    mm = ((x2 * M_C5 + M_C3) + M_C4 * xs) * x2 * xs  # m (eq. 15)
    t_m = t - f_min
    f_val = ((t + chn * h) - (1.0 - mm) * t_m) * chn
    q = (1.0 - t * t) * mm
    c2 = (xs - 1.0) * (xs - 1.0) * xs * t_m * chn
    return f_val, g, q, q * s, q * s * s, q * ddot * ddot, c2


@njit(**_OPTS)
def _nodes_mixed(s_n, ch, sech, wn, c0, c1, h_c, inv_h, rho0, rho1, rho2, kind_lim, f_min,
                 vvc, c2_nodes, out):
    """The node sums of the speed pieces c0 <= c < c1 of cut segments not at rest (those
    go to _nodes_still), each of its kind (slow: m(x) of eq. 15; fast: m = 1), into out
    (9, chunks): the six of _nodes_fast, then the moments (s^0, s^1, s^2) of c2 =
    m'(x) / x (alpha2 - f_min) cosh, over M_D. vvc (3, chunks): the segment's
    |pdot(s)|^2 / m_h^2 polynomial; kind_lim (2, chunks): the bounds that x^2 =
    |pdot|^2 / m_h^2 is clamped to, (0, 1) slow, (1, 1) fast (x = 1: m = 1, m' = 0
    exactly).
    c2 is kept per node (c2_nodes) and its moments summed in a second loop: LLVM
    vectorises a loop with at most 7 accumulated rows (its runtime alias checks). One
    node per pass: with two, the loop is no longer vectorised."""
    base = np.uint64(c0)  # unsigned indices: no wraparound test, so LLVM vectorises
    for k in range(9):
        for i in range(c1 - c0):
            out[k, base + np.uint64(i)] = 0.0
    for n in range(wn.shape[0]):
        w = wn[n]
        for i in range(c1 - c0):
            c = base + np.uint64(i)
            a0, a1, a2, a3, a4, a5, a6 = _mixed_node(
                s_n[n, c], ch[n, c], sech[n, c], h_c[c], inv_h[c], rho0[c], rho1[c],
                rho2[c], kind_lim[0, c], kind_lim[1, c], f_min, vvc[0, c], vvc[1, c],
                vvc[2, c])
            out[0, c] += w * a0
            out[1, c] += w * a1
            out[2, c] += w * a2
            out[3, c] += w * a3
            out[4, c] += w * a4
            out[5, c] += w * a5
            c2_nodes[n, c] = w * a6
    for n in range(wn.shape[0]):
        for i in range(c1 - c0):
            c = base + np.uint64(i)
            s = s_n[n, c]
            c2 = c2_nodes[n, c]
            out[6, c] += c2
            out[7, c] += c2 * s
            out[8, c] += c2 * s * s


def _in(ndim: int) -> types.Array:
    return types.Array(types.float64, ndim, "C", readonly=True)


def _any(ndim: int) -> types.Array:
    return types.Array(types.float64, ndim, "A", readonly=True)


def _out(ndim: int, dtype=types.float64) -> types.Array:
    return types.Array(dtype, ndim, "C")


#: float64 inputs, writable or not (one compiled version): the segments' in any layout
#: (an env's kinematics gives views; they are read once per segment), the rest
#: C-contiguous.
FIELD_KERNEL_SIGNATURE = types.int64(
    _any(3), _any(3), _any(3), _any(3), _in(2), _in(3), _in(3),
    types.Array(types.int64, 1, "C", readonly=True), types.float64, types.float64,
    types.Array(types.boolean, 1, "C", readonly=True), _in(1), _in(1), types.float64,
    _in(1), _out(2), _out(2), _out(5), _out(2, types.int64))


@njit(FIELD_KERNEL_SIGNATURE, **_OPTS)
def field_kernel(p0, p1, v0, v1, hp, hv, ha, twin, m_h, f_min, gated, x, wgt, width,
                 grading, per_robot, w_per_robot, weights, counts):
    """F-bar_i, w_i and the endpoint weights (W0, W1) of the affine rate, for V human
    variants of one robot state (the same human positions, their own velocities and
    accelerations, gated or not), sharing what does not depend on the variant: the
    segments' speed pieces, the pair geometry (s*, h, the chunks) and sinh, cosh at
    every node. Each variant's result is that of a call with it alone, bit for bit.

    p0, p1, v0, v1 (N, L, 3): the segments' ends and their velocities (any layout); hp
    (n_o, 3): the human points; hv, ha (V, n_o, 3): each variant's velocities and
    accelerations;
    twin (V,): the first variant with the same velocities and accelerations (a variant
    whose twin runs the same pass on a segment reuses its node sums there: the gated and
    the ungated field of one human share every uncut segment, and all of them when no
    segment is cut, so that variant copies the twin's results); gated (V,) bool. Writes
    per_robot (V, N), w_per_robot (V, N), weights (V, 2, N, L, 3) and counts (V, 2): the
    node count and the number of segments cut into speed pieces (none: the gate changed
    nothing, the result equals the ungated one); returns the node count, or -1 if an
    input is not finite (the caller names it).

    Chunks come in three blocks: A, the one fast piece of every uncut segment; B, that
    of every cut segment (for the ungated variants); C, the speed pieces of the cut
    segments (for the gated ones), those of segments at rest first (their integrands
    need no tanh). Within a block, by segment, human point, piece.
    """
    n_r, n_l, n_o, n_n = p0.shape[0], p0.shape[1], hp.shape[0], x.shape[0]
    n_v = hv.shape[0]
    if not (_finite3(p0) and _finite3(p1) and _finite3(v0) and _finite3(v1) and _finite(hp)
            and _finite(hv) and _finite(ha)):
        return -1
    eps2 = D_EPS * D_EPS
    m2 = m_h * m_h
    inv_m2 = 1.0 / m2
    still2 = (STILL_FRACTION * m_h) ** 2
    inv_width = 1.0 / width
    k_c2 = M_D / m2
    wn = np.empty(n_n)
    xh = np.empty(n_n)  # a node's tau offset from its chunk's centre per unit (hi - lo)
    for n in range(n_n):
        wn[n] = wgt[n] * (0.5 * width / n_o)
        xh[n] = 0.5 * width * x[n]
    n_g = grading.shape[0]
    any_gated, any_ungated = False, False
    for v in range(n_v):
        any_gated = any_gated or gated[v]
        any_ungated = any_ungated or not gated[v]
    poc = np.empty((n_o, 3))
    for j in range(n_o):
        for a in range(3):
            poc[j, a] = hp[j, a] - hp[0, a]  # centred on the first human point
    n_s = n_r * n_l
    n_p = n_s * n_o
    # ---- per segment: geometry, speeds and speed pieces (field_quadrature._pieces)
    sq = np.empty((n_s, 18))  # p0 - po_0, e, v0, dv, inv_len2, inv_len, rho2, vvc0..2
    cut = np.zeros(n_s, dtype=np.bool_)
    n_pc0 = np.zeros(n_s, dtype=np.int64)
    bp0 = np.empty((n_s, N_BREAKS))  # pass 0's piece ends: piece q is [bp[q], bp[q + 1]]
    kind0 = np.empty((n_s, N_BREAKS - 1), dtype=np.int64)
    breaks = np.empty(N_BREAKS)
    for r in range(n_r):
        for seg_l in range(n_l):
            si = r * n_l + seg_l
            for a in range(3):
                sq[si, a] = p0[r, seg_l, a] - hp[0, a]
                sq[si, 3 + a] = p1[r, seg_l, a] - p0[r, seg_l, a]
                sq[si, 6 + a] = v0[r, seg_l, a]
                sq[si, 9 + a] = v1[r, seg_l, a] - v0[r, seg_l, a]
            ex, ey, ez = sq[si, 3], sq[si, 4], sq[si, 5]
            v0x, v0y, v0z = sq[si, 6], sq[si, 7], sq[si, 8]
            dvx, dvy, dvz = sq[si, 9], sq[si, 10], sq[si, 11]
            ee = ex * ex + ey * ey + ez * ez
            vv2 = dvx * dvx + dvy * dvy + dvz * dvz
            v0dv = v0x * dvx + v0y * dvy + v0z * dvz
            vv1 = 2.0 * v0dv
            vv0 = v0x * v0x + v0y * v0y + v0z * v0z
            inv_len2 = 1.0 / max(ee, eps2)
            sq[si, 13] = math.sqrt(inv_len2)
            sq[si, 12] = 0.0 if ee <= eps2 else inv_len2  # a point: s* = 0
            sq[si, 14] = ex * dvx + ey * dvy + ez * dvz
            sq[si, 15], sq[si, 16], sq[si, 17] = vv2 * inv_m2, vv1 * inv_m2, vv0 * inv_m2
            cut[si] = any_gated and min(vv0, vv0 + v0dv, vv0 + vv1 + vv2) < m2
            if not cut[si]:
                continue
            n_pc = 1
            bp0[si, 0], bp0[si, 1], kind0[si, 0] = 0.0, 1.0, 2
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
                        bp0[si, n_pc + 1] = breaks[q + 1]
                        kind0[si, n_pc] = 2 if q == 0 or q == N_BREAKS - 2 else 1
                        n_pc += 1
            else:
                kind0[si, 0] = whole
            n_pc0[si] = n_pc
    # ---- per pair (segment, human point): s*, h, b and each variant's coefficients
    s_star = np.empty(n_p)
    h_p = np.empty(n_p)
    b_p = np.empty(n_p)
    coef = np.empty((n_v, 4, n_p))  # rho0, rho1, acc0, acc1 (rho2 and acc2: per segment)
    for si in range(n_s):
        p0x, p0y, p0z = sq[si, 0], sq[si, 1], sq[si, 2]
        ex, ey, ez = sq[si, 3], sq[si, 4], sq[si, 5]
        inv_len2, inv_len = sq[si, 12], sq[si, 13]
        o = si * n_o
        for j in range(n_o):
            r0x, r0y, r0z = p0x - poc[j, 0], p0y - poc[j, 1], p0z - poc[j, 2]
            r0e = r0x * ex + r0y * ey + r0z * ez
            st = -r0e * inv_len2
            h2 = (r0x * r0x + r0y * r0y + r0z * r0z) + r0e * st
            hh = math.sqrt(max(h2, eps2))
            s_star[o + j] = st
            h_p[o + j] = hh
            b_p[o + j] = hh * inv_len
        v0x, v0y, v0z = sq[si, 6], sq[si, 7], sq[si, 8]
        dvx, dvy, dvz = sq[si, 9], sq[si, 10], sq[si, 11]
        for v in range(n_v):
            for j in range(n_o):
                r0x, r0y, r0z = p0x - poc[j, 0], p0y - poc[j, 1], p0z - poc[j, 2]
                u0x, u0y, u0z = v0x - hv[v, j, 0], v0y - hv[v, j, 1], v0z - hv[v, j, 2]
                ax, ay, az = ha[v, j, 0], ha[v, j, 1], ha[v, j, 2]
                coef[v, 0, o + j] = r0x * u0x + r0y * u0y + r0z * u0z
                coef[v, 1, o + j] = (r0x * dvx + r0y * dvy + r0z * dvz) + (
                    ex * u0x + ey * u0y + ez * u0z)
                coef[v, 2, o + j] = (u0x * u0x + u0y * u0y + u0z * u0z) \
                    - (r0x * ax + r0y * ay + r0z * az)
                coef[v, 3, o + j] = 2.0 * (u0x * dvx + u0y * dvy + u0z * dvz) \
                    - (ex * ax + ey * ay + ez * az)
    # ---- the tau ends of every piece: pass 1 ([0, 1]) of every pair, then pass 0's
    z_off0 = np.empty(n_s, dtype=np.int64)
    n_z = 2 * n_p
    for si in range(n_s):
        z_off0[si] = n_z
        if cut[si]:
            n_z += (n_pc0[si] + 1) * n_o
    z = np.empty(n_z)
    for k in range(n_p):
        z[2 * k] = (0.0 - s_star[k]) / b_p[k]
        z[2 * k + 1] = (1.0 - s_star[k]) / b_p[k]
    for si in range(n_s):
        if cut[si]:
            o = si * n_o
            for q in range(n_pc0[si] + 1):
                for j in range(n_o):
                    z[z_off0[si] + q * n_o + j] = (bp0[si, q] - s_star[o + j]) / b_p[o + j]
    u = np.empty(n_z)
    _asinh_all(z, n_z, inv_width, u)
    cell = np.empty(n_z)  # the grid cell of each end, k: [k - 1/2, k + 1/2]
    for k in range(n_z):
        cell[k] = np.rint(u[k])
    # ---- the chunks: every piece [u_a, u_b] cut at the half-integers (the grid cells
    # [k -+ 1/2]); blocks A, B, C (see above)
    c_start = np.zeros((2, n_s), dtype=np.int64)  # [pass, segment]: first chunk
    c_count = np.zeros((2, n_s), dtype=np.int64)
    for si in range(n_s):
        if not cut[si] or any_ungated:
            o = si * n_o
            for j in range(n_o):
                c_count[1, si] += int(cell[2 * (o + j) + 1] - cell[2 * (o + j)]) + 1
        if cut[si]:
            for j in range(n_o):
                for q in range(n_pc0[si]):
                    c_count[0, si] += int(cell[z_off0[si] + (q + 1) * n_o + j]
                                          - cell[z_off0[si] + q * n_o + j]) + 1
    n_c = 0
    for si in range(n_s):  # block A
        if not cut[si]:
            c_start[1, si] = n_c
            n_c += c_count[1, si]
    end_a = n_c
    for si in range(n_s):  # block B
        if cut[si]:
            c_start[1, si] = n_c
            n_c += c_count[1, si]
    end_b = end_s = n_c
    for rest in (True, False):  # block C: first the segments at rest (one still piece)
        for si in range(n_s):
            if cut[si] and (n_pc0[si] == 1 and kind0[si, 0] == 0) == rest:
                c_start[0, si] = n_c
                n_c += c_count[0, si]
        if rest:
            end_s = n_c
    c_lo = np.empty(n_c)
    c_hi = np.empty(n_c)
    c_pair = np.empty(n_c, dtype=np.int64)
    b_c = np.empty(n_c)
    s_c = np.empty(n_c)
    h_c = np.empty(n_c)
    rho2_c = np.empty(n_c)
    vvc = np.empty((3, n_c))
    kind_lim = np.empty((2, n_c))
    for si in range(n_s):
        o = si * n_o
        rho2 = sq[si, 14]
        if c_count[1, si]:  # one piece [0, 1] a pair (blocks A, B)
            k_c = c_start[1, si]
            for j in range(n_o):
                ua, ub = u[2 * (o + j)], u[2 * (o + j) + 1]
                cell_a = cell[2 * (o + j)]
                b, st, hh = b_p[o + j], s_star[o + j], h_p[o + j]
                for ci in range(int(cell[2 * (o + j) + 1] - cell_a) + 1):
                    c_lo[k_c] = max(ua, cell_a - 0.5 + ci)
                    c_hi[k_c] = min(ub, cell_a + 0.5 + ci)
                    c_pair[k_c] = o + j
                    b_c[k_c], s_c[k_c], h_c[k_c], rho2_c[k_c] = b, st, hh, rho2
                    k_c += 1
        if c_count[0, si]:  # the speed pieces (block C); only _nodes_mixed reads vvc
            k_c = c_start[0, si]
            for j in range(n_o):
                b, st, hh = b_p[o + j], s_star[o + j], h_p[o + j]
                for pc in range(n_pc0[si]):
                    za = z_off0[si] + pc * n_o + j
                    ua, ub = u[za], u[za + n_o]
                    cell_a = cell[za]
                    kd = kind0[si, pc]
                    lim0, lim1 = (1.0 if kd == 2 else 0.0), (0.0 if kd == 0 else 1.0)
                    for ci in range(int(cell[za + n_o] - cell_a) + 1):
                        c_lo[k_c] = max(ua, cell_a - 0.5 + ci)
                        c_hi[k_c] = min(ub, cell_a + 0.5 + ci)
                        c_pair[k_c] = o + j
                        b_c[k_c], s_c[k_c], h_c[k_c], rho2_c[k_c] = b, st, hh, rho2
                        vvc[0, k_c], vvc[1, k_c], vvc[2, k_c] = sq[si, 15], sq[si, 16], sq[si, 17]
                        kind_lim[0, k_c], kind_lim[1, k_c] = lim0, lim1
                        k_c += 1
    s_n = np.empty((n_n, n_c))
    ch = np.empty((n_n, n_c))
    sech = np.empty((n_n, n_c))
    centre_sh = np.empty(n_c)
    centre_ch = np.empty(n_c)
    _node_points(c_lo, c_hi, n_c, width, xh, b_c, s_c, centre_sh, centre_ch, s_n, ch, sech)
    inv_h = np.empty(n_c)
    wt_c = np.empty(n_c)  # ds = b cosh(tau) dtau: a chunk's node sums times this
    wd_c = np.empty(n_c)  # ds / d = dtau / |e|
    for c in range(n_c):
        inv_h[c] = 1.0 / h_c[c]
        wt_c[c] = (c_hi[c] - c_lo[c]) * b_c[c]
        wd_c[c] = wt_c[c] * inv_h[c]
    # ---- each variant's node sums over its blocks (gated: A and C, ungated: A and B),
    # reused from its twin where the twin ran the same ones
    sums = np.empty((n_v, 9, n_c))
    c2_nodes = np.empty((n_n, n_c))
    rho0_c = np.empty(n_c)
    rho1_c = np.empty(n_c)
    # a variant whose twin runs the same passes (as gated, or no segment is cut) copies
    # the twin's results; twin[v] is the first of its kind, so its sums are never read
    any_cut = False
    for si in range(n_s):
        any_cut = any_cut or cut[si]
    copies = np.zeros(n_v, dtype=np.bool_)
    for v in range(n_v):
        copies[v] = twin[v] < v and (gated[twin[v]] == gated[v] or not any_cut)
    n_nodes = 0
    for v in range(n_v):
        tw = twin[v]
        if copies[v]:
            continue
        blocks = ((0, end_a), (end_b, end_s), (end_s, n_c)) if gated[v] else \
            ((0, end_a), (end_a, end_b), (end_b, end_b))
        for blk in range(3):
            c0, c1 = blocks[blk]
            if c1 <= c0:
                continue
            # the twin ran block A, and blocks B / C if it is as gated as v
            if tw < v and (blk == 0 or gated[tw] == gated[v]):
                for k in range(9):
                    for c in range(c0, c1):
                        sums[v, k, c] = sums[tw, k, c]
                continue
            for c in range(c0, c1):
                rho0_c[c] = coef[v, 0, c_pair[c]]
                rho1_c[c] = coef[v, 1, c_pair[c]]
            if gated[v] and blk == 1:
                _nodes_still(s_n, ch, wn, c0, c1, h_c, inv_h, rho0_c, rho1_c, rho2_c, f_min,
                             sums[v])
            elif gated[v] and blk == 2:
                _nodes_mixed(s_n, ch, sech, wn, c0, c1, h_c, inv_h, rho0_c, rho1_c, rho2_c,
                             kind_lim, f_min, vvc, c2_nodes, sums[v])
            else:
                _nodes_fast(s_n, ch, sech, wn, c0, c1, h_c, inv_h, rho0_c, rho1_c, rho2_c,
                            sums[v])
    # ---- per variant and segment: the pair sums, the moments over j, the weights. A
    # segment's chunks run by human point (every point has one at least), so each
    # pair's eight sums and the twelve moments stay in registers: the same additions in
    # the same order as summing into arrays.
    for v in range(n_v):
        tw = twin[v]
        if copies[v]:
            # the twin ran the same passes on the same sums: its results, bit for bit
            for r in range(n_r):
                per_robot[v, r] = per_robot[tw, r]
                w_per_robot[v, r] = w_per_robot[tw, r]
                for seg_l in range(n_l):
                    for a in range(3):
                        weights[v, 0, r, seg_l, a] = weights[tw, 0, r, seg_l, a]
                        weights[v, 1, r, seg_l, a] = weights[tw, 1, r, seg_l, a]
            counts[v, 0], counts[v, 1] = counts[tw, 0], counts[tw, 1]
            n_nodes += counts[v, 0]
            continue
        node_count = 0
        cut_count = 0
        sv = sums[v]
        for r in range(n_r):
            f_r = 0.0
            w_r = 0.0
            for seg_l in range(n_l):
                si = r * n_l + seg_l
                ps = 0 if cut[si] and gated[v] else 1
                cut_count += 1 if ps == 0 else 0
                acc2 = sq[si, 9] * sq[si, 9] + sq[si, 10] * sq[si, 10] + sq[si, 11] * sq[si, 11]
                o = si * n_o
                c = c_start[ps, si]
                c1 = c + c_count[ps, si]
                node_count += n_n * (c1 - c)
                m10 = m11 = m12 = m20 = m21 = m22 = 0.0  # moments of c1 and c2 (s^0..2)
                q0x = q0y = q0z = q1x = q1y = q1z = 0.0  # of c1 (1 - s), c1 s times po_j
                for j in range(n_o):
                    k2, k3 = coef[v, 2, o + j], coef[v, 3, o + j]
                    pf = pw = pc0 = pc1 = pc2 = pd0 = pd1 = pd2 = 0.0
                    while c < c1 and c_pair[c] == o + j:
                        wt, wd = wt_c[c], wd_c[c]
                        sm0 = sv[2, c] * wd
                        sm1 = sv[3, c] * wd
                        sm2 = sv[4, c] * wd
                        pf += sv[0, c] * wt
                        pw += sv[1, c] * wt + (k2 * sm0 + k3 * sm1 + acc2 * sm2) \
                            - sv[5, c] * wd
                        pc0 += sm0
                        pc1 += sm1
                        pc2 += sm2
                        pd0 += sv[6, c] * wt
                        pd1 += sv[7, c] * wt
                        pd2 += sv[8, c] * wt
                        c += 1
                    f_r += pf
                    w_r += pw
                    m10 += pc0
                    m11 += pc1
                    m12 += pc2
                    m20 += pd0
                    m21 += pd1
                    m22 += pd2
                    d01 = pc0 - pc1
                    q0x += d01 * poc[j, 0]
                    q0y += d01 * poc[j, 1]
                    q0z += d01 * poc[j, 2]
                    q1x += pc1 * poc[j, 0]
                    q1y += pc1 * poc[j, 1]
                    q1z += pc1 * poc[j, 2]
                # W0 = sum_j int (1 - s) [c1 (p - po_j) + c2' pdot], W1 the same with s,
                # p - po_j = (p0 - po_j) + e s, pdot = v0 + dv s (c2' = c2 M_D / m_h^2)
                a0p, a0e = m10 - m11, m11 - m12
                a0v, a0d = k_c2 * (m20 - m21), k_c2 * (m21 - m22)
                a1p, a1e, a1v, a1d = m11, m12, k_c2 * m21, k_c2 * m22
                for a in range(3):
                    p0a, ea, v0a, dva = sq[si, a], sq[si, 3 + a], sq[si, 6 + a], sq[si, 9 + a]
                    q0a = q0x if a == 0 else (q0y if a == 1 else q0z)
                    q1a = q1x if a == 0 else (q1y if a == 1 else q1z)
                    weights[v, 0, r, seg_l, a] = a0p * p0a + a0e * ea + a0v * v0a \
                        + a0d * dva - q0a
                    weights[v, 1, r, seg_l, a] = a1p * p0a + a1e * ea + a1v * v0a \
                        + a1d * dva - q1a
            per_robot[v, r] = f_r
            w_per_robot[v, r] = w_r
        counts[v, 0] = node_count
        counts[v, 1] = cut_count
        n_nodes += node_count
    return n_nodes


def rule_tables(nodes: int, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1], and the speed grading (sorted)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    return x, w, np.ascontiguousarray(_rule(nodes, width)[2][:, 0])


@njit(types.Array(types.int64, 1, "C")(_in(3), _in(3)), **_OPTS)
def twins(hv, ha):
    """field_kernel's twin (V,) for the variants' velocities and accelerations hv, ha
    (V, n_o, 3): the first variant whose arrays equal variant v's element by element
    (as numpy's array_equal compares them), v itself when none before it does."""
    n_v, n_o = hv.shape[0], hv.shape[1]
    twin = np.empty(n_v, dtype=np.int64)
    for v in range(n_v):
        twin[v] = v
        for k in range(v):
            same = True
            for j in range(n_o):
                for a in range(3):
                    if hv[k, j, a] != hv[v, j, a] or ha[k, j, a] != ha[v, j, a]:
                        same = False
                        break
                if not same:
                    break
            if same:
                twin[v] = k
                break
    return twin
