"""Quadrature of the safety field's integrals (the machinery behind shields.field).

Gauss-Legendre chunks in tau, s = s* + (h/|e|) sinh(tau), over every robot segment x
human point pair, and the speed pieces around m_h: see the shields.field module
docstring for the method and its cost. Private: the public API is shields.field.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from shields.field_coefficients import TABLES, seg_map

if TYPE_CHECKING:
    from shields.field import FieldParams

D_EPS = 1e-9  # m, floor on point-to-line distances and on segment lengths

# m(x) = x^3 (M_C3 + M_C4 x + M_C5 x^2) for x = |pdot| / m_h <= 1, and 1 above (eq. 15,
# the paper's 0 is a typo); m'(x) = M_D x^2 (1 - x)^2.
M_C3, M_C4, M_C5, M_D = 10.0, -15.0, 6.0, 30.0
STILL_FRACTION = 1e-4  # |pdot| / m_h below which a whole segment counts as still
_MAX_LEVELS = 7  # grading k < 7: beyond c sinh(6 width) the near-singularity is negligible


def _constant(value: float, dtype: type = float) -> np.ndarray:
    """A read-only 0-d array: a numpy operation converts a Python float operand on every
    call, which costs about as much as an operation on a few hundred numbers."""
    out = np.array(value, dtype=dtype)
    out.flags.writeable = False
    return out


_ZERO, _ONE, _HALF, _MINUS_HALF = (_constant(v) for v in (0.0, 1.0, 0.5, -0.5))
_EPS2 = _constant(D_EPS * D_EPS)
_ONE_INT, _TWO_INT8 = _constant(1, np.intp), _constant(2, np.int8)
_M_C3, _M_C4, _M_C5 = (_constant(v) for v in (M_C3, M_C4, M_C5))


class _Scalars(NamedTuple):
    """The parameters' scalars as 0-d arrays (see _constant)."""

    inv_width: np.ndarray  # 1 / chunk_width
    f_min: np.ndarray
    m2: np.ndarray  # m_h^2
    inv_m2: np.ndarray  # 1 / m_h^2
    m_d_m2: np.ndarray  # M_D / m_h^2
    still2: np.ndarray  # (STILL_FRACTION m_h)^2


@lru_cache(maxsize=16)
def _scalars(m_h: float, f_min: float, width: float) -> _Scalars:
    return _Scalars(*(_constant(v) for v in (
        1.0 / width, f_min, m_h * m_h, 1.0 / (m_h * m_h), M_D / (m_h * m_h),
        (STILL_FRACTION * m_h) ** 2)))


@lru_cache(maxsize=8)
def _rule(n: int, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes as a map from chunk ends (lo, hi) to tau, their weights, and
    the speed grading -+ sinh(k width), k = 0 .. _MAX_LEVELS - 1, sorted (see _pieces)."""
    x, w = np.polynomial.legendre.leggauss(n)
    ends = 0.5 * width * np.column_stack([1.0 - x, 1.0 + x])
    sinh_k = np.sinh(width * np.arange(1, _MAX_LEVELS))
    grading = np.concatenate([-sinh_k[::-1], [0.0], sinh_k])[:, None]
    for a in (ends, w, grading):
        a.flags.writeable = False
    return ends, w, grading


def _pieces(vv: np.ndarray, v1v1: np.ndarray, k: _Scalars, grading: np.ndarray) -> tuple | None:
    """Speed pieces of the segments: (segment, s_lo, s_hi) of each piece, the still ones
    (|pdot| = 0, so m = m' = 0) first, then the slow ones (|pdot| < m_h, where m < 1),
    and their numbers; None if every segment is one piece faster than m_h.
    vv (3, n_s): |pdot(s)|^2 = vv0 + vv1 s + vv2 s^2; v1v1 (n_s,): |pdot(1)|^2.

    Breakpoints: the crossings s_v -+ g of |pdot| = m_h, where m is only C2, and, in
    between, s_v -+ c sinh(k width), k = 1, ..., with s_v the slowest point and
    c = v_min / |dv|: |pdot(s)| = |dv| sqrt(c^2 + (s - s_v)^2) is nearly singular at
    s_v +- i c, and this grading (as tau does for d) keeps each piece clear of it.
    Breakpoints outside [0, 1] collapse onto 0 or 1 (empty pieces, dropped). A piece
    lies on one side of m_h: the first and the last are fast, the others slow.
    """
    m2 = k.m2
    v0, v1, v2 = vv[0], vv[1], vv[2]
    n_s = v0.size
    top = np.maximum(v0, v1v1)  # the largest |pdot|^2 on [0, 1] (it is convex in s)
    # kind of a whole segment: 0 still, 1 slow all along (all but still: there m <=
    # M_C3 x^3 and m' <= M_D x^2 with x < STILL_FRACTION, far below the quadrature
    # tolerance, so grading around its slowest point buys nothing), 2 otherwise
    whole = _TWO_INT8 - (top <= k.still2)
    whole -= top == _ZERO
    a = np.maximum(v2, _EPS2)  # (1e-9 m/s)^2: constant speed below
    s_v = v1 / a
    s_v *= _MINUS_HALF
    v_min2 = v1 * s_v
    v_min2 *= _HALF
    v_min2 += v0
    np.maximum(v_min2, _ZERO, out=v_min2)
    gap = np.minimum(v_min2, m2)
    np.subtract(m2, gap, gap)
    gap /= a
    np.sqrt(gap, gap)
    # the speed goes below m_h on (0, 1): slow between the crossings s_v -+ gap
    dips = np.abs(s_v - _HALF) < gap + _HALF
    dips &= gap > _ZERO
    dips &= whole == _TWO_INT8
    if np.count_nonzero(dips):
        c = v_min2 / a
        np.sqrt(c, c)
        n_b = grading.shape[0] + 4
        breaks = np.empty((n_b, n_s))
        breaks[0], breaks[-1] = 0.0, 1.0
        offsets = breaks[1:-1]
        grade = offsets[1:-1]
        np.multiply(c, grading, grade)
        np.minimum(grade, gap, out=grade)
        offsets[0] = np.negative(gap, c)
        np.maximum(grade, c, out=grade)
        offsets[-1] = gap
        offsets += s_v
        offsets *= dips
        np.maximum(offsets, _ZERO, out=offsets)
        np.minimum(offsets, _ONE, out=offsets)
        nonempty = np.flatnonzero(breaks[1:] > breaks[:-1])  # over (piece, segment)
        kinds = _piece_kinds(n_b - 1, n_s).copy()
        kinds[-1] = whole
        kind = kinds.ravel().take(nonempty)
        seg = nonempty % n_s
        s_lo, s_hi = breaks[:-1].ravel().take(nonempty), breaks[1:].ravel().take(nonempty)
    else:
        if np.count_nonzero(whole == 2) == n_s:
            return None
        kind, seg, s_lo, s_hi = whole, np.arange(n_s), np.zeros(n_s), np.ones(n_s)
    counts = np.bincount(kind, minlength=3)
    order = np.argsort(kind, kind="stable")
    return (seg.take(order), s_lo.take(order), s_hi.take(order),
            int(counts[0]), int(counts[0] + counts[1]))


def _integrate(seg: np.ndarray, hum: np.ndarray, prm: FieldParams, mode: str,
               gated: bool = True) -> tuple:
    """Chunk sums of the field's integrands, for seg (N, L, 3 k): p0, p1, v0, v1 and, for
    the direct rate, a0, a1, side by side; hum (9, n_o): positions, velocities,
    accelerations, one coordinate a row (centred in place). Returns (rows, pair of each
    chunk (in mode "affine", else its group, see below), segment atoms (p0, e, v0, dv,
    ...) (3 atoms, n_s), number of c2 rows + 2, node count).

    Rows, each summed over a chunk's nodes, times the chunk's weight and over n_o, so
    that their sum over a pair's chunks is its share of eq. 18 (the integral over s in
    [0, 1], over n_o): f (eq. 16); fdot without the robot acceleration (the full fdot
    for mode "direct"); for mode "affine" and only if some piece is slower than m_h, the
    moments of s^k (k = 0, 1, 2) of c2 = (alpha2 - f_min) m'(x) / (m_h |pdot|), weight
    of pdot . pddot (without the factor M_D / m_h^2); then those of c1 = m sech^2(ddot)
    / d, weight of (p - p_o) . pddot (eq. 20); and last the integral of c1 ddot^2 (used
    in the second row). Mode "value": the first row only.

    Chunks come in groups, one group per piece and human point, in that order: with
    every segment one fast piece, a group is a pair (segment, human point).

    ``gated=False`` sets m = 1 at every speed (no speed gate): the integrand is then
    d + tanh(ddot), the ungated field that the shield uses as a lower bound (shields.field).
    """
    tab_def = TABLES[mode]
    n_s, n_o = seg.shape[0] * seg.shape[1], hum.shape[1]
    k = _scalars(prm.m_h, prm.f_min, prm.chunk_width)
    # positions relative to the first human point: the field is translation invariant,
    # and this limits cancellation in the dot products
    centre = hum[:3, :1].copy()
    hum[:3] -= centre
    seg_cols = seg_map(seg.shape[2] // 3, tab_def.n_seg) @ seg.reshape(n_s, -1).T
    seg_cols[:3] -= centre
    seg_part = tab_def.segment_part(seg_cols)
    n_pair = tab_def.n_pair
    ee, vv_rev = seg_part[n_pair], seg_part[n_pair + 1: n_pair + 4]  # vv2, vv1, vv0
    bern = seg_part[n_pair + 3: n_pair + 6]  # v0.v0, v0.v1, v1.v1
    rate = mode != "value"
    ends_tau, _, grading = _rule(prm.nodes, prm.chunk_width)
    # |pdot|^2 = (1 - s)^2 v0.v0 + 2 s (1 - s) v0.v1 + s^2 v1.v1 >= min(v0.v0, v0.v1,
    # v1.v1) on [0, 1]: if that is m_h^2 or more, no point is slow
    # ungated (m = 1 everywhere, the shield's lower bound F-hat) takes the fast path too
    fast = not gated or float(np.minimum.reduce(bern, axis=None)) >= prm.m_h * prm.m_h
    pieces = None if fast else _pieces(vv_rev[::-1], bern[2], k, grading)
    # the pair columns, then per group: tau at the piece's ends in units of
    # chunk_width and the lower end of its first grid cell (see below), and with slow
    # pieces the segment's |pdot|^2 / m_h^2 polynomial (and M_D / m_h^2 pdot . pddot);
    # all gathered onto the chunks at once
    n_seg_rows = 0 if pieces is None else 3 + 3 * (mode == "direct")
    tab = tab_def.pair_part(seg_cols, hum, seg_part, 3 + n_seg_rows)
    if n_seg_rows:
        np.multiply(vv_rev[:, :, None], k.inv_m2, out=tab[n_pair + 3: n_pair + 6])
    if n_seg_rows > 3:
        np.multiply(seg_part[n_pair + 6:, :, None], k.m_d_m2, out=tab[n_pair + 6:])

    inv_len2 = np.maximum(ee, _EPS2)
    np.divide(_ONE, inv_len2, inv_len2)  # 1 / |e|^2
    inv_len = np.sqrt(inv_len2)
    inv_len2 *= ee > _EPS2  # shorter segments count as points: s* = 0
    s_star, h, b = tab[0], tab[1], tab[2]  # filled in place
    np.multiply(b, inv_len2[:, None], s_star)  # s* = -(p0 - po).e / |e|^2
    b *= s_star
    h -= b  # the squared distance to the segment's line
    np.maximum(h, _EPS2, out=h)
    np.sqrt(h, h)
    np.multiply(h, inv_len[:, None], b)  # s = s* + b sinh(tau)

    if pieces is None:
        n_still = n_m = 0
        groups = tab
        np.subtract(_UNIT, s_star, groups[n_pair: n_pair + 2])
    else:
        seg_of, s_lo, s_hi, n_still, n_m = pieces
        groups = tab.take(seg_of, axis=1)
        np.subtract(np.array([s_lo, s_hi])[:, :, None], groups[0],
                    groups[n_pair: n_pair + 2])
    groups = groups.reshape(groups.shape[0], -1)
    u = groups[n_pair: n_pair + 2]
    u /= groups[2]
    np.arcsinh(u, u)
    u *= k.inv_width
    # chunks: the pieces [u_a, u_b] cut at the half-integers (grid cells [k -+ 1/2]),
    # flat and in group order; rint gives the cells of the ends (at a tie, at worst one
    # more chunk, of zero width)
    cell = np.rint(u)
    cell_a, cell_b = cell[0], cell[1]
    reps = (cell_b - cell_a).astype(np.intp)
    reps += _ONE_INT
    csum = np.add.accumulate(reps)
    n_chunks = int(csum[-1])
    np.subtract(cell_b, csum, groups[n_pair + 2])  # + chunk index + 1/2: its cell
    pair = _int_index(reps.size).repeat(reps)  # the group of every chunk
    chunks = groups.take(pair, axis=1)
    if pieces is not None and mode == "affine":  # the pairs, for _pair_sums
        pair = (n_o * seg_of[:, None] + _int_index(n_o)).ravel().take(pair)
    lo, hi, cell = chunks[n_pair], chunks[n_pair + 1], chunks[n_pair + 2]
    cell += _half_index(n_chunks)
    np.maximum(lo, cell, out=lo)
    cell += _ONE
    np.minimum(hi, cell, out=hi)
    # the chunks of still pieces, then of slow ones: prefixes
    n_still = int(csum[n_still * n_o - 1]) if n_still else 0
    n_m = int(csum[n_m * n_o - 1]) if n_m else 0

    # nodes (nodes, chunks): s = s* + b sinh(tau), d = h cosh(tau), ddot = rho / d
    s_c, h_c, b_c, rho0, rho1, rho2 = \
        chunks[0], chunks[1], chunks[2], chunks[3], chunks[4], chunks[5]
    slow = n_m > n_still
    n_alpha = 1 + rate + 3 * (mode == "affine" and slow)  # rows weighted by ds
    # rows weighted by ds / d: the moments of m sech^2 (c1 d) and m sech^2 ddot^2
    rows = np.empty((n_alpha + 4 * rate, ends_tau.shape[0], n_chunks))
    tau = ends_tau @ chunks[n_pair: n_pair + 2]
    sh, ch = np.sinh(tau), np.cosh(tau, tau)
    s = sh
    s *= b_c
    s += s_c
    d = ch * h_c
    ddot = np.multiply(s, rho2, rows[1]) if rate else s * rho2  # Horner
    ddot += rho1
    ddot *= s
    ddot += rho0
    ddot /= d
    t = np.tanh(ddot)

    f_row = np.add(t, d, rows[0])  # f = d + m (alpha2 - f_min) + f_min, m = 1 if fast
    if rate:
        sech = np.multiply(t, t, rows[n_alpha])
        np.subtract(_ONE, sech, sech)  # dalpha2/dddot = sech^2(ddot)
    if n_still:  # m = 0
        np.add(d[:, :n_still], k.f_min, f_row[:, :n_still])
        if rate:
            sech[:, :n_still] = _ZERO
    if slow:
        sp = slice(n_still, n_m)
        s_m = s[:, sp]
        vv_c = chunks[n_pair + 3: n_pair + 6, sp]  # over m_h^2
        x2 = s_m * vv_c[0]
        x2 += vv_c[1]
        x2 *= s_m
        x2 += vv_c[2]
        np.maximum(x2, _ZERO, out=x2)
        np.minimum(x2, _ONE, out=x2)  # m = 1 and m' = 0 from m_h on
        x = np.sqrt(x2)  # |pdot| / m_h
        m = x2 * _M_C5
        m += _M_C3
        m += _M_C4 * x
        m *= x2
        m *= x
        t_m = t[:, sp] - k.f_min
        m_1 = _ONE - m
        m_1 *= t_m
        f_row[:, sp] -= m_1
        if rate:
            sech[:, sp] *= m
    f_row *= ch  # ds = b cosh(tau) dtau
    if rate:
        # fdot without pddot: alpha1' ddot + m sech^2 (acc - ddot^2) / d with the
        # polynomial acc = |u|^2 - r . pddot_o (+ r . pddot): its integral is a
        # combination of the moments of m sech^2 / d, made per chunk below
        m1 = np.multiply(sech, s, rows[n_alpha + 1])
        np.multiply(m1, s, rows[n_alpha + 2])
        last = np.multiply(sech, ddot, rows[n_alpha + 3])
        last *= ddot
        ddot *= ch
    if rate and slow:
        # dm/dpdot . pddot = m'(x) / (m_h |pdot|) pdot . pddot, and m'(x) / x =
        # M_D x (1 - x)^2: c2 without M_D / m_h^2, times cosh (ds)
        c2 = np.subtract(x, _ONE, rows[2, :, sp]) if mode == "affine" else x - _ONE
        c2 *= c2
        c2 *= x
        c2 *= t_m
        c2 *= ch[:, sp]
    if mode == "affine" and slow:
        c2_rows = rows[2:5]
        if n_still:
            c2_rows[:, :, :n_still] = _ZERO
        c2_rows[:, :, n_m:] = _ZERO
        c2_s = np.multiply(c2, s_m, c2_rows[1, :, sp])
        np.multiply(c2_s, s_m, c2_rows[2, :, sp])
    elif mode == "direct" and slow:
        va_c = chunks[n_pair + 6:, sp]  # times M_D / m_h^2
        va = s_m * va_c[2]
        va += va_c[1]
        va *= s_m
        va += va_c[0]
        va *= c2
        rows[1, :, sp] += va

    sums = _node_weights(prm.nodes, prm.chunk_width, n_o) @ rows  # (rows, chunks)
    weight = hi - lo
    weight *= b_c
    sums[:n_alpha] *= weight
    if rate:
        weight /= h_c  # ds / d = dtau / |e|
        sums[n_alpha:] *= weight
        row_1 = sums[1]  # + the integral of c1 acc, by its moments
        row_1 += np.einsum("kc,kc->c", chunks[6:n_pair], sums[n_alpha: n_alpha + 3])
        row_1 -= sums[-1]
    return sums, pair, seg_cols, n_alpha, s.size


def _pair_sums(rows: np.ndarray, pair: np.ndarray, n_p: int) -> np.ndarray:
    """Chunk rows (k, chunks) summed per pair (segment, human point): (k, n_p)."""
    index = pair + _row_offsets(rows.shape[0], n_p)
    return np.bincount(index.ravel(), rows.ravel(), minlength=rows.shape[0] * n_p).reshape(-1, n_p)


_UNIT = np.array([0.0, 1.0])[:, None, None]
@lru_cache(maxsize=16)
def _node_weights(n: int, width: float, n_o: int) -> np.ndarray:
    """The Gauss-Legendre weights times chunk_width / 2 (dtau per unit chunk), over n_o."""
    out = _rule(n, width)[1] * (0.5 * width / n_o)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=16)
def _piece_kinds(n_pieces: int, n_s: int) -> np.ndarray:
    """(n_pieces, n_s) int8: the first piece of a segment fast (2), the others slow (1)."""
    out = np.ones((n_pieces, n_s), dtype=np.int8)
    out[0] = 2
    out.flags.writeable = False
    return out


@lru_cache(maxsize=16)
def _int_index(n: int) -> np.ndarray:
    """0, 1, ..., n - 1."""
    out = np.arange(n)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=16)
def _half_index(n: int) -> np.ndarray:
    """1/2, 3/2, ..., n - 1/2."""
    out = np.arange(0.5, n, dtype=float)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=16)
def _row_offsets(n_rows: int, n_p: int) -> np.ndarray:
    """0, n_p, 2 n_p, ... as a column: row k's bins in _pair_sums' flat bincount."""
    out = n_p * np.arange(n_rows)[:, None]
    out.flags.writeable = False
    return out
