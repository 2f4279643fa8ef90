"""Human-multi-robot safety field F-bar, its rate and its affine form (eqs. 14-25).

Shapes: N robots with L link segments; ``seg_*`` (N, L, 3) hold segment start and end
points, their velocities and accelerations, and a segment point moves as the linear
interpolation of its endpoints (eq. 16). ``human_*`` (n_o, 3) hold the human points.

Quadrature along a segment, for one human point: with s* the projection of the human
point on the segment's line, h its distance to the line and e = p1 - p0, the distance
d(s) = sqrt(h^2 + |e|^2 (s - s*)^2) is nearly singular at s* +- i h/|e| when the human
is close. The substitution s = s* + (h/|e|) sinh(tau) gives d = h cosh(tau) and
ds/d = dtau/|e|, so d and every 1/d of eq. 20 become entire in tau. The tau range is
cut at the fixed grid tau = (k - 1/2) chunk_width and at the robot-speed breakpoints
(see _speed_breaks), and each chunk gets Gauss-Legendre nodes: a close pair gets about
2 ln(2|e|/h) / chunk_width chunks, a far pair one. The rule moves continuously with the
state, so F-bar has no artificial jumps between control ticks. The default, 6 nodes
per chunk of width 0.7, is the cheapest setting found to match adaptive quadrature to
better than 1e-6 relative (worst case seen: 2e-8 for F, 3e-7 for its rate) for
distances down to 0.05 m, speeds from 0 to 10 m_h and human speeds up to 2 m/s; see
tests/shields/test_field.py. Everything is vectorised over robots x links x human
points x nodes; chunks are flat ragged arrays (np.repeat), with no Python loop.

Guard: a human point closer than D_EPS to a segment's line counts as D_EPS away from
it, so d >= D_EPS and every term stays finite (never a silent NaN); segments shorter
than D_EPS count as points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from shields.errors import ShieldConfigError

M_H_DEFAULT = 0.1  # m/s, speed from which a robot point counts as moving (Sec. VI)
F_MIN_DEFAULT = 0.1  # local safety of a still robot point (Sec. VI)
NODES_DEFAULT = 6  # Gauss-Legendre nodes per chunk
CHUNK_WIDTH_DEFAULT = 0.7  # chunk width in tau
D_EPS = 1e-9  # m, floor on point-to-line distances and on segment lengths

# m(x) = x^3 (M_C3 + M_C4 x + M_C5 x^2) for x = |pdot| / m_h <= 1, and 1 above (eq. 15,
# the paper's 0 is a typo); m'(x) = M_D x^2 (1 - x)^2.
M_C3, M_C4, M_C5, M_D = 10.0, -15.0, 6.0, 30.0


@dataclass(frozen=True)
class FieldParams:
    """Field parameters (eq. 15, the paper's defaults) and the quadrature setting."""

    m_h: float = M_H_DEFAULT
    f_min: float = F_MIN_DEFAULT
    nodes: int = NODES_DEFAULT
    chunk_width: float = CHUNK_WIDTH_DEFAULT

    def __post_init__(self) -> None:
        for name, positive in (("m_h", True), ("f_min", False), ("chunk_width", True)):
            v = getattr(self, name)
            if not isinstance(v, int | float | np.number) or isinstance(v, bool) \
                    or not math.isfinite(v) or (positive and v <= 0):
                kind = "a finite positive" if positive else "a finite"
                raise ShieldConfigError(f"{name} must be {kind} number, got {v!r}")
        if not isinstance(self.nodes, int | np.integer) or isinstance(self.nodes, bool) \
                or self.nodes < 1:
            raise ShieldConfigError(f"nodes must be an int >= 1, got {self.nodes!r}")


_cached_params = lru_cache(maxsize=32)(FieldParams)  # each setting is validated once


def _params(m_h: float, f_min: float, nodes: int, chunk_width: float) -> FieldParams:
    try:
        return _cached_params(m_h, f_min, nodes, chunk_width)
    except TypeError:  # unhashable: validate without the cache (raises ShieldConfigError)
        return FieldParams(m_h, f_min, nodes, chunk_width)


@dataclass(frozen=True)
class FieldEvaluation:
    """F-bar, F-bar_i and the affine form of dF-bar/dt from one pass (eqs. 18-20, 25).

    dF-bar/dt = sum(W0 * a0) + sum(W1 * a1) + w for endpoint accelerations a0, a1
    (N, L, 3); with a = J qdd + Jdot qdot this gives mu1, mu2, mu3 of eq. 25.
    ``w_per_robot`` splits w over the robots; ``n_nodes`` counts quadrature nodes.
    """

    value: float
    per_robot: np.ndarray
    W0: np.ndarray
    W1: np.ndarray
    w: float
    w_per_robot: np.ndarray
    params: FieldParams
    n_nodes: int

    def rate(self, seg_a0: np.ndarray, seg_a1: np.ndarray) -> float:
        """dF-bar/dt (eq. 19) for the endpoint accelerations seg_a0, seg_a1 (N, L, 3)."""
        return float(self.rate_per_robot(seg_a0, seg_a1).sum())

    def rate_per_robot(self, seg_a0: np.ndarray, seg_a1: np.ndarray) -> np.ndarray:
        """dF-bar_i/dt for every robot, shape (N,)."""
        a = _stacked({"seg_a0": seg_a0, "seg_a1": seg_a1}, self.W0.shape)
        return (self.W0 * a[0] + self.W1 * a[1]).sum(axis=(1, 2)) + self.w_per_robot


def _stacked(arrays: dict[str, object], shape: tuple[int, ...]) -> np.ndarray:
    """The arrays as one float array (k, *shape); ShieldConfigError names a bad one."""
    for name, a in arrays.items():
        if np.shape(a) != shape:
            raise ShieldConfigError(f"{name} must have shape {shape}, got {np.shape(a)}")
    try:
        out = np.array(list(arrays.values()), dtype=float)
    except (TypeError, ValueError) as err:
        raise ShieldConfigError(f"{', '.join(arrays)} must hold real numbers: {err}") from err
    if not math.isfinite(np.add.reduce(out, axis=None)):  # one pass; exact check on failure
        bad = [n for n, a in zip(arrays, out, strict=True) if not np.isfinite(a).all()]
        if bad:
            raise ShieldConfigError(f"{bad[0]} contains NaN or inf")
    return out


def _inputs(seg: dict[str, object], hum: dict[str, object]) -> tuple[np.ndarray, np.ndarray]:
    """Validated (k, N, L, 3) and (3, n_o, 3) arrays, positions centred on the human (the
    field is translation invariant; centring limits cancellation in the dot products)."""
    shape = np.shape(seg["seg_p0"])
    if len(shape) != 3 or shape[2] != 3 or 0 in shape:
        raise ShieldConfigError(f"seg_p0 must have shape (N, L, 3), N, L >= 1, got {shape}")
    h_shape = np.shape(hum["human_p"])
    if len(h_shape) != 2 or h_shape[1] != 3 or h_shape[0] == 0:
        raise ShieldConfigError(f"human_p must have shape (n_o, 3), n_o >= 1, got {h_shape}")
    s, h = _stacked(seg, shape), _stacked(hum, h_shape)
    centre = np.add.reduce(h[0], axis=0) * (1.0 / h_shape[0])
    s[:2] -= centre
    h[0] -= centre
    return s, h


# Pair coefficients are bilinear in the segment atoms (p0, v0, e = p1 - p0, dv = v1 - v0,
# a0, da = a1 - a0) and the human atoms (po, vo, ao), with r0 = p0 - po and u0 = v0 - vo,
# so one matrix product evaluates them all (_PairTable). Each polynomial in s is given by
# its s^0, s^1, s^2 coefficients; all are evaluated together at the nodes.
_SEG_ATOMS, _HUM_ATOMS = ("p0", "v0", "e", "dv", "a0", "da"), ("po", "vo", "ao")
_SEG_FROM_INPUT = np.array([  # the atoms from the inputs (p0, p1, v0, v1, a0, a1)
    [1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [-1, 1, 0, 0, 0, 0],
    [0, 0, -1, 1, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, -1, 1]], dtype=float)
_COMBOS = {"r0": {"p0": 1.0, "po": -1.0}, "u0": {"v0": 1.0, "vo": -1.0}}
_DERIVED = ("s_star", "b_half", "h_half")  # columns filled in after the product
_SCALARS = {"r0e": "r0.e", "r0r0": "r0.r0", "ee": "e.e"}
_POLYS = {
    "rho": ("r0.u0", "r0.dv + e.u0", "e.dv"),  # (p - p_o).(pdot - pdot_o)
    "uu": ("u0.u0", "2 u0.dv", "dv.dv"),  # |pdot - pdot_o|^2
    "rao": ("r0.ao", "e.ao", ""),  # (p - p_o).pddot_o
    "vv": ("v0.v0", "2 v0.dv", "dv.dv"),  # |pdot|^2
}
_DIRECT_POLYS = {"ra": ("r0.a0", "r0.da + e.a0", "e.da"),  # (p - p_o).pddot
                 "va": ("v0.a0", "v0.da + dv.a0", "dv.da")}  # pdot.pddot


class _PairTable:
    """Coefficient table (n_cols, n_s, n_o): _DERIVED, _SCALARS, poly coefficients by power."""

    def __init__(self, polys: dict[str, tuple[str, str, str]]) -> None:
        self.n_g, self.poly = len(polys), {name: k for k, name in enumerate(polys)}
        self.col = {name: k for k, name in enumerate((*_DERIVED, *_SCALARS))}
        self.power = len(self.col)  # first column of the s^0 block
        self.n_cols, self.n_seg = self.power + 3 * self.n_g, 4 + 2 * ("ra" in polys)
        seg, hum = _SEG_ATOMS[: self.n_seg], _HUM_ATOMS
        seg_seg = np.zeros((self.n_cols, len(seg), len(seg)))
        cross = np.zeros((self.n_cols, len(seg), len(hum)))
        hum_hum = np.zeros((self.n_cols, len(hum), len(hum)))
        specs = [*_SCALARS.values(), *(p[k] for k in range(3) for p in polys.values())]
        for q, spec in enumerate(specs, start=len(_DERIVED)):
            for term in filter(None, spec.split("+")):
                *factor, dot = term.split()
                x, y = (_COMBOS.get(v, {v: 1.0}) for v in dot.split("."))
                for a, b in ((a, b) for a in x for b in y):
                    c = x[a] * y[b] * (float(factor[0]) if factor else 1.0)
                    a, b = (b, a) if a in hum and b in seg else (a, b)  # segment atom first
                    if a in hum:
                        hum_hum[q, hum.index(a), hum.index(b)] += c
                    elif b in hum:
                        cross[q, seg.index(a), hum.index(b)] += c
                    else:
                        seg_seg[q, seg.index(a), seg.index(b)] += c
        self.cross = cross.reshape(-1, len(hum))
        self.seg_coef, self.hum_coef = seg_seg.reshape(self.n_cols, -1), hum_hum.reshape(
            self.n_cols, -1)
        self._tiles: dict[int, np.ndarray] = {}  # seg_coef repeated for n_o human points

    def evaluate(self, seg: np.ndarray, hum: np.ndarray) -> np.ndarray:
        """seg (n_s, atoms, 3), hum (atoms, n_o, 3) -> table (n_cols, n_s, n_o)."""
        n_s, n_o = seg.shape[0], hum.shape[1]
        if n_o not in self._tiles:
            self._tiles[n_o] = np.repeat(self.seg_coef[:, :, None], n_o, axis=2)
        gram_s = np.matmul(seg, seg.transpose(0, 2, 1)).reshape(n_s, -1)
        gram_h = np.matmul(hum.transpose(1, 0, 2), hum.transpose(1, 2, 0)).reshape(n_o, -1)
        # table[q] = x y[q]: x = (segment atoms, segment dots, 1) per segment, y[q] =
        # (human atoms through the cross terms, segment-dot weights, human dots) per point
        cross = self.cross @ hum.transpose(0, 2, 1).reshape(hum.shape[0], -1)
        y = np.concatenate([cross.reshape(self.n_cols, -1, n_o), self._tiles[n_o],
                            (self.hum_coef @ gram_h.T)[:, None]], axis=1)
        x = np.concatenate([seg.reshape(n_s, -1), gram_s, np.ones((n_s, 1))], axis=1)
        return np.matmul(x, y)


_TABLE, _DIRECT_TABLE = _PairTable(_POLYS), _PairTable(_POLYS | _DIRECT_POLYS)


@lru_cache(maxsize=8)
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    x.flags.writeable = w.flags.writeable = False
    return x, w


def _speed_breaks(vv: np.ndarray, m_h: float, width: float) -> tuple[np.ndarray, bool]:
    """Sorted s-breakpoints (n_b, n_s) of |pdot(s)|^2 = vv0 + vv1 s + vv2 s^2 (vv: 3, n_s),
    and whether any segment point is slower than m_h (else m = 1 and is skipped).

    Breakpoints: the crossings s_v -+ g of |pdot| = m_h, where m is only C2, and, in
    between, s_v -+ c sinh(k width), k = 0, 1, ..., with s_v the slowest point and
    c = v_min / |dv|: |pdot(s)| = |dv| sqrt(c^2 + (s - s_v)^2) is nearly singular at
    s_v +- i c, and this grading (as tau does for d) keeps each piece clear of it.
    Absent or outside breakpoints collapse onto 0 or 1 (empty pieces) and stay sorted.
    """
    a = np.maximum(vv[2], D_EPS * D_EPS)  # (1e-9 m/s)^2: constant speed below
    s_v = vv[1] * (-0.5) / a
    v_min2 = np.maximum(vv[0] - a * s_v * s_v, 0.0)
    # The speed goes below m_h somewhere on the segment's line, on a segment that is not
    # all but still: there m <= M_C3 x^3 and m' <= M_D x^2 with x < STILL_FRACTION, far
    # below the quadrature tolerance, so grading around its slowest point buys nothing.
    v_max2 = np.maximum(vv[0], vv[0] + vv[1] + vv[2])  # |pdot|^2 is convex in s
    dips = (v_min2 < m_h * m_h) & (v_max2 > (STILL_FRACTION * m_h) ** 2)
    if not (dips & (vv[2] > 0)).any():  # |pdot| never crosses m_h: its sign at s = 0 holds
        return _NO_BREAKS.repeat(vv.shape[1], axis=1), bool((vv[0] < m_h * m_h).any())
    gap = np.sqrt((m_h * m_h - np.minimum(v_min2, m_h * m_h)) / a)
    c = np.sqrt(v_min2 / a)
    levels = np.arcsinh(gap[dips] / np.maximum(c[dips], D_EPS)).max() / width
    sinh_k = np.sinh(width * np.arange(1, min(int(np.ceil(levels)), _MAX_LEVELS)))
    grade = np.minimum(c * sinh_k[:, None], gap)
    offsets = np.concatenate([-gap[None], -grade[::-1], 0.0 * gap[None], grade, gap[None]])
    breaks = np.empty((offsets.shape[0] + 2, vv.shape[1]))
    breaks[0], breaks[-1] = 0.0, 1.0
    np.multiply(s_v + offsets, dips, out=breaks[1:-1])
    np.minimum(np.maximum(breaks, 0.0, out=breaks), 1.0, out=breaks)
    s_min = breaks[breaks.shape[0] // 2]  # slowest point on [0, 1], or 0 if never slow
    slowest = vv[0] + s_min * (vv[1] + s_min * vv[2])
    return breaks, bool((slowest < m_h * m_h).any())


_NO_BREAKS = np.array([[0.0], [1.0]])
STILL_FRACTION = 1e-4  # |pdot| / m_h below which a whole segment counts as still
_MAX_LEVELS = 7  # grading k < 7: beyond c sinh(6 width) the near-singularity is negligible


def _chunks(u_a: np.ndarray, u_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut pieces [u_a, u_b] (flat) at the half-integers: flat ragged chunks.

    Returns (piece index, lower, upper) per chunk, in piece order; empty pieces get none.
    """
    first = np.floor(u_a + 0.5)  # index of the grid cell [k - 1/2, k + 1/2] holding u_a
    count = ((np.ceil(u_b + 0.5) - first) * (u_b > u_a)).astype(np.intp)
    piece = np.arange(count.size).repeat(count)
    start = count.cumsum() - count
    k = first[piece] + (np.arange(piece.size) - start[piece])
    return piece, np.maximum(u_a[piece], k - 0.5), np.minimum(u_b[piece], k + 0.5)


def _integrate(seg: np.ndarray, hum: np.ndarray, prm: FieldParams) -> tuple:
    """Per-pair integrals (rows, N*L, n_o), the segment atoms and the node count.

    seg (4 or 6, N, L, 3): p0, p1, v0, v1 and, for the direct rate, a0, a1; hum
    (3, n_o, 3): positions, velocities, accelerations. Rows: the integral of f (eq. 16),
    of fdot without the robot acceleration (the full fdot for the direct rate), then
    for the affine form the moments of s^k (k = 0, 1, 2) of c1 = m sech^2(ddot) / d,
    weight of (p - p_o) . pddot, and c2 = (alpha2 - f_min) m'(x) / (m_h |pdot|), weight
    of pdot . pddot (eq. 20).
    """
    direct = seg.shape[0] == 6
    tab_def = _DIRECT_TABLE if direct else _TABLE
    col, n_s, n_o = tab_def.col, seg.shape[1] * seg.shape[2], hum.shape[1]
    atoms = (_SEG_FROM_INPUT[: tab_def.n_seg, : seg.shape[0]] @ seg.reshape(seg.shape[0], -1))
    atoms = atoms.reshape(-1, n_s, 3).transpose(1, 0, 2)  # (n_s, atoms, 3)
    tab = tab_def.evaluate(atoms, hum)

    ee = tab[col["ee"], :, :1]
    long_seg = ee > D_EPS * D_EPS  # shorter segments count as points (e = 0)
    ee = np.where(long_seg, ee, D_EPS * D_EPS)
    r0e = tab[col["r0e"]] * long_seg
    s_star = -r0e / ee
    h = np.sqrt(np.maximum(tab[col["r0r0"]] + s_star * r0e, D_EPS * D_EPS))
    b = h / np.sqrt(ee)  # s = s* + b sinh(tau)
    tab[col["s_star"]], tab[col["b_half"]], tab[col["h_half"]] = s_star, 0.5 * b, 0.5 * h
    g, n_g, p0 = tab_def.poly, tab_def.n_g, tab_def.power
    breaks, need_m = _speed_breaks(tab[p0 + g["vv"]::n_g, :, 0], prm.m_h, prm.chunk_width)
    # tau at the ends of the non-empty speed pieces, in units of chunk_width (the grid
    # is at the half-integers), for every human point: (pieces, n_o)
    nonempty = np.flatnonzero(breaks[1:] > breaks[:-1])  # over (piece, segment)
    seg_of = nonempty % n_s
    s_rel, b_rel = s_star[seg_of], b[seg_of]
    u_a = np.arcsinh((breaks[:-1].ravel()[nonempty, None] - s_rel) / b_rel)
    u_b = np.arcsinh((breaks[1:].ravel()[nonempty, None] - s_rel) / b_rel)
    u_a *= 1.0 / prm.chunk_width
    u_b *= 1.0 / prm.chunk_width
    piece, lo, hi = _chunks(u_a.ravel(), u_b.ravel())
    n_p = n_s * n_o
    pair = (seg_of[:, None] * n_o + np.arange(n_o)).ravel()[piece]

    c = tab.reshape(tab_def.n_cols, -1).take(pair, axis=1)  # (columns, chunks)
    xq, wq = _gauss_legendre(prm.nodes)
    half = (hi - lo) * (0.5 * prm.chunk_width)
    em = np.multiply.outer(xq, half)
    em += (lo + hi) * (0.5 * prm.chunk_width)
    np.expm1(em, out=em)  # e^tau - 1 at the nodes (nodes, chunks): exact for tiny tau
    ex = em + 1.0
    iex = 1.0 / ex
    s = iex + 1.0
    s *= em  # 2 sinh(tau), without cancellation
    s *= c[col["b_half"]]
    s += c[col["s_star"]]
    ex += iex  # 2 cosh(tau)
    d = c[col["h_half"]] * ex
    wgt = np.multiply.outer(wq, half * c[col["b_half"]])
    wgt *= ex  # ds = b cosh(tau) dtau
    n_eval = n_g if need_m or direct else g["vv"]  # |pdot|^2 only matters where m < 1
    poly = c[p0 + 2 * n_g: p0 + 2 * n_g + n_eval, None] * s  # Horner, all at once
    poly += c[p0 + n_g: p0 + n_g + n_eval, None]
    poly *= s
    poly += c[p0: p0 + n_eval, None]

    # rows: f - f_min, fdot without pddot, then s^k moments of c1 (and of c2)
    rows = np.empty((2 if direct else 5 + 3 * need_m, *s.shape))
    ddot = np.divide(poly[g["rho"]], d)
    t = np.tanh(ddot)
    t_f = np.subtract(t, prm.f_min, out=rows[0])
    c1 = np.multiply(t, t, out=rows[2] if not direct else None)
    np.subtract(1.0, c1, out=c1)  # dalpha2/dddot = sech^2(ddot)
    c1 /= d
    if need_m:
        x = np.sqrt(np.maximum(poly[g["vv"]], 0.0))
        x *= 1.0 / prm.m_h
        np.minimum(x, 1.0, out=x)  # m = 1 and m' = 0 from m_h on
        m = x * x * x * (M_C3 + x * (M_C4 + M_C5 * x))
        # dm/dpdot . pddot = m'(x) / (m_h |pdot|) pdot . pddot, and m'(x) / x = M_D x (1 - x)^2
        c2 = np.multiply(x, (M_D / (prm.m_h * prm.m_h)) * t_f,
                         out=rows[5] if not direct else None)
        x -= 1.0
        c2 *= x * x
        t_f *= m
        c1 *= m
    t_f += d  # f - f_min = d + m (alpha2 - f_min)
    # fdot without pddot: alpha1' ddot + m sech^2 (|u|^2 - ddot^2 - r . pddot_o) / d
    acc = poly[g["uu"]] - poly[g["rao"]]
    acc -= ddot * ddot
    if direct:
        acc += poly[g["ra"]]
    np.multiply(c1, acc, out=rows[1])
    rows[1] += ddot
    if direct and need_m:
        rows[1] += c2 * poly[g["va"]]
    if not direct:
        for k in range(3, rows.shape[0], 3):  # s and s^2 moments of c1 (k = 3), c2 (k = 6)
            np.multiply(rows[k - 1], s, out=rows[k])
            np.multiply(rows[k], s, out=rows[k + 1])
    per_chunk = np.einsum("rqc,qc->rc", rows, wgt)
    index = pair + n_p * np.arange(rows.shape[0])[:, None]
    sums = np.bincount(index.ravel(), per_chunk.ravel(), minlength=rows.shape[0] * n_p)
    sums = sums.astype(float, copy=False).reshape(-1, n_s, n_o)  # int if no chunk
    sums[0] += prm.f_min  # the integral of f_min over s in [0, 1]
    return sums, atoms, s.size


_SEG = ("seg_p0", "seg_p1", "seg_v0", "seg_v1")
_HUM = ("human_p", "human_v", "human_a")
# Endpoint weights from the per-segment s^k moments (c1: k = 0, 1, 2, then c2): with
# pddot(s) = (1 - s) a0 + s a1, r(s) = r0 + e s and pdot(s) = v0 + dv s, the rows give the
# weights of the atoms p0, v0, e, dv for a0, then for a1 (the -po_j part of r0 aside).
_TO_ATOMS = np.array([
    [1, -1, 0, 0, 0, 0], [0, 0, 0, 1, -1, 0], [0, 1, -1, 0, 0, 0], [0, 0, 0, 0, 1, -1],
    [0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 1]], dtype=float)
_TO_ENDPOINTS = np.array([[1.0, -1.0, 0.0], [0.0, 1.0, 0.0]])  # (1 - s) and s from s^k


def evaluate_field(
    seg_p0: np.ndarray, seg_p1: np.ndarray, seg_v0: np.ndarray, seg_v1: np.ndarray,
    human_p: np.ndarray, human_v: np.ndarray, human_a: np.ndarray, *,
    m_h: float = M_H_DEFAULT, f_min: float = F_MIN_DEFAULT,
    nodes: int = NODES_DEFAULT, chunk_width: float = CHUNK_WIDTH_DEFAULT,
) -> FieldEvaluation:
    """F-bar (eq. 19), F-bar_i (eq. 18) and the affine form of dF-bar/dt in one pass.

    Since pddot(s) = (1 - s) a0 + s a1, the s-integral of eq. 20 folds into weights on
    the endpoint accelerations: dF-bar/dt = sum(W0 * a0) + sum(W1 * a1) + w.
    """
    prm = _params(m_h, f_min, nodes, chunk_width)
    seg, hum = _inputs(dict(zip(_SEG, (seg_p0, seg_p1, seg_v0, seg_v1), strict=True)),
                       dict(zip(_HUM, (human_p, human_v, human_a), strict=True)))
    sums, atoms, n_nodes = _integrate(seg, hum, prm)
    n_robots, n_o = seg.shape[1], hum.shape[1]
    sums *= 1.0 / n_o  # eq. 18
    per_seg = np.add.reduce(sums, axis=2)  # rows summed over the human points, (rows, n_s)
    per_robot, w_per_robot = np.add.reduce(per_seg[:2].reshape(2, n_robots, -1), axis=2)
    # weight of a0 (a1): the sum over j of the integral of (1 - s) (of s) times
    # c1 (p - po_j) + c2 pdot, from the moments of the rows
    coef = _TO_ATOMS[:, : per_seg.shape[0] - 2] @ per_seg[2:]
    weights = np.matmul(coef.reshape(2, 4, -1).transpose(0, 2, 1)[:, :, None], atoms[:, :4])
    weights = weights.reshape(2, -1, 3)
    weights -= (_TO_ENDPOINTS @ sums[2:5].reshape(3, -1)).reshape(2, -1, n_o) @ hum[0]
    weights = weights.reshape(2, *seg.shape[1:])
    weights.flags.writeable = per_robot.flags.writeable = w_per_robot.flags.writeable = False
    return FieldEvaluation(
        value=float(per_robot.sum()), per_robot=per_robot, W0=weights[0], W1=weights[1],
        w=float(w_per_robot.sum()), w_per_robot=w_per_robot, params=prm, n_nodes=n_nodes,
    )


def safety_field(
    seg_p0: np.ndarray, seg_p1: np.ndarray, seg_v0: np.ndarray, seg_v1: np.ndarray,
    human_p: np.ndarray, human_v: np.ndarray, *,
    m_h: float = M_H_DEFAULT, f_min: float = F_MIN_DEFAULT,
    nodes: int = NODES_DEFAULT, chunk_width: float = CHUNK_WIDTH_DEFAULT,
) -> float:
    """F-bar (eq. 19); evaluate_field(...).per_robot holds the F-bar_i of eq. 18."""
    return evaluate_field(
        seg_p0, seg_p1, seg_v0, seg_v1, human_p, human_v, np.zeros(np.shape(human_p)),
        m_h=m_h, f_min=f_min, nodes=nodes, chunk_width=chunk_width,
    ).value


def safety_field_affine(
    seg_p0: np.ndarray, seg_p1: np.ndarray, seg_v0: np.ndarray, seg_v1: np.ndarray,
    human_p: np.ndarray, human_v: np.ndarray, human_a: np.ndarray, *,
    m_h: float = M_H_DEFAULT, f_min: float = F_MIN_DEFAULT,
    nodes: int = NODES_DEFAULT, chunk_width: float = CHUNK_WIDTH_DEFAULT,
) -> tuple[np.ndarray, np.ndarray, float]:
    """(W0, W1, w) with dF-bar/dt = sum(W0 * seg_a0) + sum(W1 * seg_a1) + w (eq. 25)."""
    ev = evaluate_field(
        seg_p0, seg_p1, seg_v0, seg_v1, human_p, human_v, human_a,
        m_h=m_h, f_min=f_min, nodes=nodes, chunk_width=chunk_width,
    )
    return ev.W0.copy(), ev.W1.copy(), ev.w


def safety_field_rate(
    seg_p0: np.ndarray, seg_p1: np.ndarray, seg_v0: np.ndarray, seg_v1: np.ndarray,
    seg_a0: np.ndarray, seg_a1: np.ndarray,
    human_p: np.ndarray, human_v: np.ndarray, human_a: np.ndarray, *,
    m_h: float = M_H_DEFAULT, f_min: float = F_MIN_DEFAULT,
    nodes: int = NODES_DEFAULT, chunk_width: float = CHUNK_WIDTH_DEFAULT,
) -> float:
    """dF-bar/dt (eqs. 19, 20), integrating fdot with the given accelerations directly.

    Equals evaluate_field(...).rate(seg_a0, seg_a1), computed without the affine folding.
    """
    prm = _params(m_h, f_min, nodes, chunk_width)
    seg, hum = _inputs(
        dict(zip((*_SEG, "seg_a0", "seg_a1"),
                 (seg_p0, seg_p1, seg_v0, seg_v1, seg_a0, seg_a1), strict=True)),
        dict(zip(_HUM, (human_p, human_v, human_a), strict=True)),
    )
    sums, _, _ = _integrate(seg, hum, prm)
    return float(sums[1].sum() / hum.shape[1])
