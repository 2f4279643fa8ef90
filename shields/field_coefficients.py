"""Pair coefficients of the safety field's integrands (behind shields.field_quadrature).

Every coefficient the quadrature needs per (segment, human point) pair, e.g. the
squared distance |p0 - po|^2 or the coefficients of the polynomial
(p - po) . (pdot - pdot_o) in s, is a bilinear form in the segment's atoms (p0, e,
v0, dv, ...) and the human point's (po, vo, ao). A Bilinear table, built once from
the column specs below, gets all of them for every pair from one small matrix
product. Private: the public API is shields.field.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

# Pair coefficients are bilinear in the segment atoms (p0, e = p1 - p0, v0, dv = v1 - v0,
# a0, da = a1 - a0) and the human atoms (po, vo, ao), with r0 = p0 - po and u0 = v0 - vo.
# Each polynomial in s is given by its s^0, s^1, s^2 coefficients.
_SEG_ATOMS, _HUM_ATOMS = ("p0", "e", "v0", "dv", "a0", "da"), ("po", "vo", "ao")
_SEG_FROM_INPUT = np.array([  # the atoms from the inputs (p0, p1, v0, v1, a0, a1)
    [1, 0, 0, 0, 0, 0], [-1, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0],
    [0, 0, -1, 1, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, -1, 1]], dtype=float)
_COMBOS = {"r0": {"p0": 1.0, "po": -1.0}, "u0": {"v0": 1.0, "vo": -1.0}}


class Bilinear:
    """Coefficients that are bilinear forms in the segment and the human atoms.

    A pair column (n_s, n_o) is a segment part (from the segment's own dot products) +
    a cross part (over the atoms' coordinates) + a human part; a segment column (n_s,)
    has the segment part only. ``segment_part`` gives the segment parts, ``pair_part``
    the pair columns."""

    def __init__(self, pair_specs: tuple[str, ...], seg_specs: tuple[str, ...],
                 n_seg: int) -> None:
        seg, hum = _SEG_ATOMS[:n_seg], _HUM_ATOMS
        specs = (*pair_specs, *seg_specs)
        n = len(specs)
        seg_seg = np.zeros((n, n_seg, n_seg))
        cross = np.zeros((n, n_seg, len(hum)))
        hum_hum = np.zeros((n, len(hum), len(hum)))
        for q, spec in enumerate(specs):
            for term in filter(None, spec.replace(" - ", " + -1 ").split(" + ")):
                *factor, dot = term.split()
                x, y = (_COMBOS.get(v, {v: 1.0}) for v in dot.split("."))
                for a, b in ((a, b) for a in x for b in y):
                    c = x[a] * y[b] * (float(factor[0]) if factor else 1.0)
                    a, b = (b, a) if a in hum and b in seg else (a, b)  # segment atom first
                    if a in hum:
                        i, j = sorted((hum.index(a), hum.index(b)))
                        hum_hum[q, i, j] += c
                    elif b in hum:
                        cross[q, seg.index(a), hum.index(b)] += c
                    else:
                        i, j = sorted((seg.index(a), seg.index(b)))
                        seg_seg[q, i, j] += c
        n_pair = len(pair_specs)
        if cross[n_pair:].any() or hum_hum[n_pair:].any():
            raise ValueError("a segment column depends on the human")
        self.n_pair, self.n_seg = n_pair, n_seg
        # products of coordinates (x_a x_b for each used atom pair (a, b) and axis), and
        # a matrix that sums them over the axes with the coefficients
        self.seg_idx, self.seg_coef = self._products(seg_seg, n_seg)
        self.hum_idx, self.hum_coef = self._products(hum_hum[:n_pair], len(hum))
        # (column, segment atom, human atom)
        self.cross3 = cross[:n_pair].reshape(n_pair, -1, len(hum))

    @staticmethod
    def _products(coef: np.ndarray, n_atoms: int) -> tuple[np.ndarray, np.ndarray]:
        used = np.argwhere(coef.any(axis=0))  # atom pairs (a <= b)
        idx = np.concatenate([(3 * used[:, k:k + 1] + np.arange(3)).ravel() for k in (0, 1)])
        mat = np.repeat(coef[:, used[:, 0], used[:, 1]], 3, axis=1)  # (columns, used * 3)
        idx.flags.writeable = mat.flags.writeable = False
        return idx, mat

    def segment_part(self, seg_cols: np.ndarray) -> np.ndarray:
        """seg_cols (n_seg * 3, n_s), the atoms' coordinates a row each -> the segment
        parts of all columns (n, n_s)."""
        half = self.seg_idx.size // 2
        prod = seg_cols.take(self.seg_idx, axis=0)
        return self.seg_coef @ (prod[:half] * prod[half:])

    def pair_part(self, seg_cols: np.ndarray, hum: np.ndarray, seg_part: np.ndarray,
                  extra: int) -> np.ndarray:
        """Pair columns (n_pair, n_s, n_o), followed by ``extra`` uninitialised rows, for
        hum (9, n_o), one coordinate a row, and seg_part from segment_part.

        One matrix product over the segment's coordinates, a 1 and its segment parts
        against, per column, the cross terms, the human part and a unit vector."""
        n_pair, n_o = self.n_pair, hum.shape[1]
        n_a, n_s = seg_cols.shape
        k = np.empty((n_pair, n_a + 1 + n_pair, n_o))
        # k[q, (a, x), j] = sum_b cross[q, a, b] hum[(b, x), j]
        np.matmul(self.cross3, hum.reshape(3, -1),
                  out=k[:, :n_a].reshape(n_pair, n_a // 3, 3 * n_o))
        half = self.hum_idx.size // 2
        prod = hum.take(self.hum_idx, axis=0)
        np.matmul(self.hum_coef, prod[:half] * prod[half:], out=k[:, n_a])
        k[:, n_a + 1:] = _unit_block(n_pair, n_o)
        seg_aug = np.empty((n_a + 1 + n_pair, n_s))
        seg_aug[:n_a] = seg_cols
        seg_aug[n_a] = 1.0
        seg_aug[n_a + 1:] = seg_part[:n_pair]
        out = np.empty((n_pair + extra, n_s, n_o))
        np.matmul(seg_aug.T, k, out=out[:n_pair])
        return out


@lru_cache(maxsize=8)
def _unit_block(n: int, n_o: int) -> np.ndarray:
    """(n, n, n_o): 1 where the first two indices are equal."""
    out = np.zeros((n, n, n_o))
    out[np.arange(n), np.arange(n)] = 1.0
    out.flags.writeable = False
    return out


# Pair columns, in this order: s* (room for it, see _integrate), h (first |p0 - po|^2),
# b (first -(p0 - po).e), the polynomials rho = (p - p_o).(pdot - pdot_o) and
# acc = |pdot - pdot_o|^2 - (p - p_o).pddot_o (+ (p - p_o).pddot for the direct rate).
# Segment columns: |e|^2, the coefficients of |pdot|^2 = vv0 + vv1 s + vv2 s^2 (as vv2,
# vv1, vv0 = v0.v0), then v0.v1, v1.v1, and for the direct rate those of pdot.pddot.
_PAIR = ("", "r0.r0", "-1 r0.e", "r0.u0", "r0.dv + e.u0", "e.dv")
_ACC = ("u0.u0 - r0.ao", "2 u0.dv - e.ao", "dv.dv")
_ACC_DIRECT = ("u0.u0 - r0.ao + r0.a0", "2 u0.dv - e.ao + r0.da + e.a0", "dv.dv + e.da")
_SEG_COLS = ("e.e", "dv.dv", "2 v0.dv", "v0.v0", "v0.v0 + v0.dv", "v0.v0 + 2 v0.dv + dv.dv")
_VA = ("v0.a0", "v0.da + dv.a0", "dv.da")
TABLES = {  # the columns of each mode of shields.field_quadrature._integrate
    "value": Bilinear(_PAIR, _SEG_COLS, 4),
    "affine": Bilinear((*_PAIR, *_ACC), _SEG_COLS, 4),
    "direct": Bilinear((*_PAIR, *_ACC_DIRECT), (*_SEG_COLS, *_VA), 6),
}


@lru_cache(maxsize=4)
def seg_map(k: int, n_atoms: int) -> np.ndarray:
    """(atoms' coordinates, inputs' coordinates): from segment rows (p0, p1, v0, v1[, a0,
    a1] side by side) to the atoms (p0, e, v0, dv[, a0, da]), a coordinate a row."""
    out = np.kron(_SEG_FROM_INPUT[:n_atoms, :k], np.eye(3))
    out.flags.writeable = False
    return out
