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
(see _pieces), and each chunk gets Gauss-Legendre nodes: a close pair gets about
2 ln(2|e|/h) / chunk_width chunks, a far pair one. The rule moves continuously with the
state, so F-bar has no artificial jumps between control ticks. The default, 6 nodes
per chunk of width 0.7, is the cheapest setting found to match adaptive quadrature to
better than 1e-6 relative (worst case seen: 2e-8 for F, 3e-7 for its rate) for
distances down to 0.05 m, speeds from 0 to 10 m_h and human speeds up to 2 m/s; see
tests/shields/test_field.py. Everything is vectorised over robots x links x human
points x nodes; chunks are flat ragged arrays (a gather), with no Python loop.

Cost (issue #3): a call is a fixed sequence of about 120 numpy calls, most on arrays of
a few hundred to a few thousand numbers, so their fixed overhead (0.4 to 2 us each)
sets most of the time (benchmarks/bench_field.py times it). Hence: the pair
coefficients come from one small matrix product (shields.field_coefficients); one
gather gives every chunk its coefficients; the node arithmetic uses sinh/cosh
directly, and ds = b cosh(tau) dtau, ds/d = dtau/|e| are applied per chunk after the
node sum (a product with the Gauss-Legendre weights); the polynomial parts of the
rate's integrand are integrated through the moments of m sech^2 / d that the affine
form needs anyway; m (eq. 15) is evaluated only on the chunks of pieces slower than
m_h (none when a cheap bound shows every robot point faster), which come first so that
they form a prefix of the chunk arrays; and scalar operands are 0-d arrays, because
numpy converts a Python float on every call.

Backends: ``backend="numba"`` (the default) runs the same rule as one compiled loop
(shields.field_kernel, ~3-4x faster: no array calls at all); ``backend="numpy"`` runs the
vectorised reference above, which the tests hold the kernel to (~1e-13 relative). Without
numba installed the default falls back to numpy. ``evaluate_fields`` evaluates several
human variants (e.g. the human frozen, the ungated field) of one robot state in one call.

Guard: a human point closer than D_EPS to a segment's line counts as D_EPS away from
it, so d >= D_EPS and every term stays finite (never a silent NaN); segments shorter
than D_EPS count as points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from shields.dict_init import dict_init
from shields.errors import ShieldConfigError
from shields.field_quadrature import D_EPS, M_D, _integrate, _pair_sums  # noqa: F401

try:  # the compiled kernel (numba is a runtime dependency; numpy is the reference)
    from shields.field_kernel import field_kernel as _field_kernel
    from shields.field_kernel import rule_tables as _rule_tables
    from shields.field_kernel import twins as _twins
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _field_kernel = None
BACKENDS = ("numba", "numpy")

M_H_DEFAULT = 0.1  # m/s, speed from which a robot point counts as moving (Sec. VI)
F_MIN_DEFAULT = 0.1  # local safety of a still robot point (Sec. VI)
NODES_DEFAULT = 6  # Gauss-Legendre nodes per chunk
CHUNK_WIDTH_DEFAULT = 0.7  # chunk width in tau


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


@dict_init  # built every control tick (shields.dict_init)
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
        names, arrays, shape = ("seg_a0", "seg_a1"), (seg_a0, seg_a1), self.W0.shape
        if getattr(seg_a0, "shape", None) != shape or getattr(seg_a1, "shape", None) != shape:
            _check_shapes(names, arrays, shape)
        try:
            rate = np.vdot(self.W0, seg_a0) + np.vdot(self.W1, seg_a1)
            if isinstance(rate, complex):
                raise TypeError("complex values")
            rate = float(rate) + self.w
        except (TypeError, ValueError) as err:
            raise ShieldConfigError(f"seg_a0, seg_a1 must hold real numbers: {err}") from err
        if not math.isfinite(rate):  # W0, W1 and w are finite: name a bad input
            _check_finite(names, arrays)
        return rate

    def rate_per_robot(self, seg_a0: np.ndarray, seg_a1: np.ndarray) -> np.ndarray:
        """dF-bar_i/dt for every robot, shape (N,)."""
        a = _stacked(("seg_a0", "seg_a1"), (seg_a0, seg_a1), self.W0.shape)
        return (self.W0 * a[0] + self.W1 * a[1]).sum(axis=(1, 2)) + self.w_per_robot



def _check_shapes(names: tuple[str, ...], arrays: tuple[object, ...],
                  shape: tuple[int, ...]) -> None:
    for name, a in zip(names, arrays, strict=True):
        if getattr(a, "shape", None) != shape and np.shape(a) != shape:
            raise ShieldConfigError(f"{name} must have shape {shape}, got {np.shape(a)}")


def _check_finite(names: tuple[str, ...], arrays: tuple[object, ...]) -> None:
    for name, a in zip(names, arrays, strict=True):
        if not np.isfinite(np.asarray(a, dtype=float)).all():
            raise ShieldConfigError(f"{name} contains NaN or inf")


def _stacked(names: tuple[str, ...], arrays: tuple[object, ...], shape: tuple[int, ...],
             side_by_side: bool = False, lead: np.ndarray | None = None) -> np.ndarray:
    """The arrays as one float array, (k, *shape), or side by side along the last axis
    (*shape[:-1], k * shape[-1]), after ``lead`` if given; ShieldConfigError names a
    bad one."""
    _check_shapes(names, arrays, shape)
    parts = arrays if lead is None else (lead, *arrays)
    try:
        if side_by_side:
            out = np.concatenate(parts, axis=-1, dtype=float)
        else:
            out = np.array(parts)
            if out.dtype.kind == "c":  # astype(float) would drop the imaginary parts
                raise TypeError("complex values")
            out = out.astype(float, copy=False)
    except (TypeError, ValueError) as err:
        raise ShieldConfigError(f"{', '.join(names)} must hold real numbers: {err}") from err
    if not math.isfinite(np.vdot(out, out)):  # one pass (inf also on overflow: then
        _check_finite(names, arrays)  # the exact check passes)
    return out


def _inputs(seg: tuple[object, ...], hum: tuple[object, ...],
            seg_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Validated segment rows (N, L, 3 k) (p0, p1, v0, v1[, a0, a1] side by side) and
    human rows (12, n_o): three rows of ones, then p, v, a, one coordinate a row (the
    ones make [1, p] a block, for the moments in evaluate_field)."""
    shape = getattr(seg[0], "shape", None) or np.shape(seg[0])
    if len(shape) != 3 or shape[2] != 3 or 0 in shape:
        raise ShieldConfigError(f"seg_p0 must have shape (N, L, 3), N, L >= 1, got {shape}")
    h_shape = getattr(hum[0], "shape", None) or np.shape(hum[0])
    if len(h_shape) != 2 or h_shape[1] != 3 or h_shape[0] == 0:
        raise ShieldConfigError(f"human_p must have shape (n_o, 3), n_o >= 1, got {h_shape}")
    s = _stacked(seg_names, seg, shape, side_by_side=True)
    h = _stacked(_HUM, hum, h_shape, lead=_ones(h_shape))
    h = h.transpose(0, 2, 1).reshape(12, h_shape[0])
    return s, h


@lru_cache(maxsize=16)
def _ones(shape: int | tuple[int, ...]) -> np.ndarray:
    out = np.ones(shape)
    out.flags.writeable = False
    return out


_SEG = ("seg_p0", "seg_p1", "seg_v0", "seg_v1")
_SEG_ACC = (*_SEG, "seg_a0", "seg_a1")
_HUM = ("human_p", "human_v", "human_a")

def evaluate_field(
    seg_p0: np.ndarray, seg_p1: np.ndarray, seg_v0: np.ndarray, seg_v1: np.ndarray,
    human_p: np.ndarray, human_v: np.ndarray, human_a: np.ndarray, *,
    m_h: float = M_H_DEFAULT, f_min: float = F_MIN_DEFAULT,
    nodes: int = NODES_DEFAULT, chunk_width: float = CHUNK_WIDTH_DEFAULT,
    gated: bool = True, backend: str = "numba",
) -> FieldEvaluation:
    """F-bar (eq. 19), F-bar_i (eq. 18) and the affine form of dF-bar/dt in one pass.

    Since pddot(s) = (1 - s) a0 + s a1, the s-integral of eq. 20 folds into weights on
    the endpoint accelerations: dF-bar/dt = sum(W0 * a0) + sum(W1 * a1) + w.

    ``gated=False`` drops the speed gate (m = 1 at every speed, f = d + tanh(ddot)): the
    ungated field F-hat. Every local f is at least d + tanh(ddot) wherever m < 1 and
    tanh(ddot) <= f_min, so F-hat bounds F-bar from below there, and its rate depends on
    the robots' acceleration even at rest (docs/SHIELD.md).

    ``backend``: "numba" (compiled, the default) or "numpy" (the reference); see the
    module docstring.
    """
    prm = _params(m_h, f_min, nodes, chunk_width)
    if backend == "numba" and _field_kernel is not None:
        seg = _segments(seg_p0, seg_p1, seg_v0, seg_v1)
        hp, hv, ha = _humans(human_p, human_v, human_a)
        return _compiled(seg, hp, hv[None], ha[None], prm, _GATED[bool(gated)], _ONE_TWIN)[0]
    if backend not in BACKENDS:
        raise ShieldConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    seg, hum = _inputs((seg_p0, seg_p1, seg_v0, seg_v1), (human_p, human_v, human_a), _SEG)
    sums, pair, atoms, n_alpha, n_nodes = _integrate(seg, hum[3:], prm, "affine",
                                                     gated=bool(gated))
    n_robots, n_links, n_o = seg.shape[0], seg.shape[1], hum.shape[1]
    n_s, n_p = n_robots * n_links, n_robots * n_links * n_o
    # the last row (the 1/d part of the rate) is in row 1
    per_pair = _pair_sums(sums[:-1], pair, n_p)
    f_w = (per_pair[:2].reshape(2 * n_robots, -1) @ _ones(n_links * n_o)).reshape(2, -1)
    value, w = (math.fsum(row) for row in f_w.tolist())  # F-bar, w
    # the moments summed over the human points j, plain and times po_j (centred by
    # _integrate): hum[2:6] holds 1, po
    moments = per_pair[2:].reshape(-1, n_o) @ hum[2:6].T
    # weights of a0 (a1): the sums over j of the integrals of (1 - s) (of s) times
    # c1 (p - po_j) + c2 pdot, with p - po_j = (p0 - po_j) + e s and pdot = v0 + dv s
    if n_alpha > 2:  # c2 rows first
        coef = (_TO_ATOMS_C2 @ moments.reshape(6, -1)).reshape(2, 4, n_s, 4)
        coef[:, 2:] *= M_D / (m_h * m_h)
    else:
        coef = (_TO_ATOMS_C1 @ moments.reshape(3, -1)).reshape(2, 2, n_s, 4)
    n_atoms = coef.shape[1]
    atom = atoms[: 3 * n_atoms].reshape(n_atoms, 3, n_s).transpose(2, 0, 1)
    weights = np.matmul(coef[:, :, :, 0].transpose(2, 0, 1), atom)  # (n_s, 2, 3)
    weights = weights.transpose(1, 0, 2) - coef[:, 0, :, 1:]
    weights = weights.reshape(2, n_robots, n_links, 3)
    weights.flags.writeable = f_w.flags.writeable = False
    return FieldEvaluation(
        value=value, per_robot=f_w[0], W0=weights[0], W1=weights[1],
        w=w, w_per_robot=f_w[1], params=prm, n_nodes=n_nodes,
    )


def evaluate_fields(
    seg_p0: np.ndarray, seg_p1: np.ndarray, seg_v0: np.ndarray, seg_v1: np.ndarray,
    human_p: np.ndarray, variants: tuple[tuple[np.ndarray, np.ndarray, bool], ...], *,
    m_h: float = M_H_DEFAULT, f_min: float = F_MIN_DEFAULT,
    nodes: int = NODES_DEFAULT, chunk_width: float = CHUNK_WIDTH_DEFAULT,
    backend: str = "numba",
) -> list[FieldEvaluation]:
    """evaluate_field for one robot state and several human variants in one call.

    ``variants``: (human_v, human_a, gated) each, e.g. the real human, the human frozen
    (zero velocity and acceleration) and the ungated field with the human frozen, the
    three fields a shield tick needs. Each result equals evaluate_field's with the same
    arguments, bit for bit. The compiled pass shares between the variants what does not
    depend on them (speed pieces, pair geometry, chunks, sinh and cosh at the nodes), and
    the gated and the ungated field of the same human share every segment that no speed
    piece cuts.
    """
    prm = _params(m_h, f_min, nodes, chunk_width)
    if backend != "numba" or _field_kernel is None:
        return [evaluate_field(seg_p0, seg_p1, seg_v0, seg_v1, human_p, v, a, m_h=m_h,
                               f_min=f_min, nodes=nodes, chunk_width=chunk_width, gated=g,
                               backend=backend) for v, a, g in variants]
    if not variants:
        return []
    seg, unchecked = _kernel_segments(seg_p0, seg_p1, seg_v0, seg_v1)
    try:
        # the common case: every human array already as the kernel takes it
        # (C-contiguous float64 (n_o, 3)); anything else goes through _humans'
        # conversion and messages
        shape = getattr(human_p, "shape", None)
        fast = shape is not None and len(shape) == 2 and shape[1] == 3 and shape[0] > 0 \
            and _contiguous((human_p,), shape)
        if not fast:
            return _fields_converted(seg, human_p, variants, prm)
        vs, accs, flags = [], [], []
        for v, a, g in variants:  # _contiguous((v, a), shape), inlined (once per variant)
            if type(v) is not np.ndarray or type(a) is not np.ndarray or v.dtype != _FLOAT \
                    or a.dtype != _FLOAT or v.shape != shape or a.shape != shape \
                    or not v.flags.c_contiguous or not a.flags.c_contiguous:
                return _fields_converted(seg, human_p, variants, prm)
            vs.append(v)
            accs.append(a)
            flags.append(g)
        gated = tuple(map(bool, flags))
    except Exception:
        if unchecked:  # the segments' message first, as _segments raises it
            _check_finite(_SEG, seg)
        raise
    if len(vs) == 1:
        return _compiled(seg, human_p, vs[0][None], accs[0][None], prm, _GATED[gated[0]],
                         _ONE_TWIN)
    hv, ha = np.array((vs, accs))  # (V, n_o, 3) each, C-contiguous views of one copy
    # twins: the first variant with the same velocities and accelerations (equal arrays;
    # the same objects are equal arrays, or not finite, which the kernel refuses)
    return _compiled(seg, human_p, hv, ha, prm, _gated_flags(gated), _twins(hv, ha))


def _fields_converted(seg: tuple[np.ndarray, ...], human_p: object, variants: tuple,
                      prm: FieldParams) -> list[FieldEvaluation]:
    """evaluate_fields' compiled pass for human arrays that _humans must validate and
    convert first."""
    rows = [_humans(human_p, v, a) for v, a, _ in variants]
    # twins: the first variant with the same velocities and accelerations (the same
    # objects, or equal arrays)
    twin = [next(k for k in range(i + 1) if k == i or (
        variants[k][0] is variants[i][0] and variants[k][1] is variants[i][1]) or (
        np.array_equal(rows[k][1], rows[i][1]) and np.array_equal(rows[k][2], rows[i][2])))
        for i in range(len(rows))]
    hv = np.stack([r[1] for r in rows]) if len(rows) > 1 else rows[0][1][None]
    ha = np.stack([r[2] for r in rows]) if len(rows) > 1 else rows[0][2][None]
    return _compiled(seg, rows[0][0], hv, ha, prm,
                     np.array([bool(g) for _, _, g in variants], dtype=np.bool_),
                     np.array(twin, dtype=np.int64))


@lru_cache(maxsize=64)
def _gated_flags(gated: tuple[bool, ...]) -> np.ndarray:
    out = np.array(gated, dtype=np.bool_)
    out.flags.writeable = False
    return out


def _contiguous(arrays: tuple, shape: tuple[int, ...]) -> bool:
    """Whether every array is a C-contiguous float64 ndarray of the shape (the kernel's
    inputs as they are)."""
    for a in arrays:
        if type(a) is not np.ndarray or a.dtype != _FLOAT or a.shape != shape \
                or not a.flags.c_contiguous:
            return False
    return True


def _float_arrays(arrays: tuple, shape: tuple[int, ...]) -> bool:
    """Whether every array is a float64 ndarray of the shape, in any layout."""
    for a in arrays:
        if type(a) is not np.ndarray or a.dtype != _FLOAT or a.shape != shape:
            return False
    return True


def _kernel_segments(p0, p1, v0, v1) -> tuple[tuple[np.ndarray, ...], bool]:
    """(the segment arrays as field_kernel takes them, whether their finiteness is
    unchecked): float64 (N, L, 3) arrays in another layout as they are (the kernel's
    check finds a NaN or inf; a caller that raises another error before the kernel runs
    first checks them, as _segments would have raised first), anything else as
    _segments gives it."""
    shape = getattr(p0, "shape", None)
    if shape is not None and len(shape) == 3 and shape[2] == 3 and 0 not in shape:
        arrays = (p0, p1, v0, v1)
        contiguous = True  # _float_arrays and _contiguous in one pass
        for a in arrays:
            if type(a) is not np.ndarray or a.dtype != _FLOAT or a.shape != shape:
                return _segments(p0, p1, v0, v1), False
            contiguous = contiguous and a.flags.c_contiguous
        return arrays, not contiguous
    return _segments(p0, p1, v0, v1), False


def _segments(p0, p1, v0, v1) -> tuple[np.ndarray, ...]:
    """p0, p1, v0, v1 as C-contiguous float64 (N, L, 3) arrays, validated as _inputs
    validates them."""
    shape = getattr(p0, "shape", None)
    if shape is not None and len(shape) == 3 and shape[2] == 3 and 0 not in shape:
        arrays = (p0, p1, v0, v1)
        if _contiguous(arrays, shape):
            return arrays
        if _float_arrays(arrays, shape):  # e.g. views into a kinematics' point arrays
            rows = np.array(arrays)  # (4, N, L, 3), C-contiguous
            if not math.isfinite(np.vdot(rows, rows)):  # as _stacked checks them
                _check_finite(_SEG, arrays)
            return rows[0], rows[1], rows[2], rows[3]
    shape = getattr(p0, "shape", None) or np.shape(p0)
    if len(shape) != 3 or shape[2] != 3 or 0 in shape:
        raise ShieldConfigError(f"seg_p0 must have shape (N, L, 3), N, L >= 1, got {shape}")
    rows = _stacked(_SEG, (p0, p1, v0, v1), shape, side_by_side=True)
    return tuple(np.ascontiguousarray(rows[..., 3 * k: 3 * k + 3]) for k in range(4))


def _humans(p, v, a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """human p, v, a as C-contiguous float64 (n_o, 3) arrays, validated as _inputs
    validates them."""
    shape = getattr(p, "shape", None)
    if shape is not None and len(shape) == 2 and shape[1] == 3 and shape[0] \
            and _contiguous((p, v, a), shape):
        return p, v, a
    shape = getattr(p, "shape", None) or np.shape(p)
    if len(shape) != 2 or shape[1] != 3 or shape[0] == 0:
        raise ShieldConfigError(f"human_p must have shape (n_o, 3), n_o >= 1, got {shape}")
    rows = _stacked(_HUM, (p, v, a), shape, side_by_side=True)
    return tuple(np.ascontiguousarray(rows[:, 3 * k: 3 * k + 3]) for k in range(3))


_FLOAT = np.dtype(np.float64)
_GATED = {flag: np.array([flag]) for flag in (True, False)}
_ONE_TWIN = np.zeros(1, dtype=np.int64)
for _a in (*_GATED.values(), _ONE_TWIN):
    _a.flags.writeable = False


@lru_cache(maxsize=16)
def _kernel_rule(nodes: int, width: float) -> tuple[np.ndarray, ...]:
    return _rule_tables(nodes, width)


def _compiled(seg: tuple[np.ndarray, ...], hp: np.ndarray, hv: np.ndarray, ha: np.ndarray,
              prm: FieldParams, gated: np.ndarray, twin: np.ndarray) -> list[FieldEvaluation]:
    """evaluate_field through the compiled kernel, on the arrays of _segments and
    _humans (the variants' velocities and accelerations stacked: hv, ha (V, n_o, 3))."""
    n_v, n_r, n_l = hv.shape[0], seg[0].shape[0], seg[0].shape[1]
    x, w, grading = _kernel_rule(prm.nodes, prm.chunk_width)
    per_robot, w_per_robot = np.empty((n_v, n_r)), np.empty((n_v, n_r))
    weights = np.empty((n_v, 2, n_r, n_l, 3))
    counts = np.zeros((n_v, 2), dtype=np.int64)
    status = _field_kernel(seg[0], seg[1], seg[2], seg[3], hp, hv, ha, twin,
                           float(prm.m_h), float(prm.f_min), gated, x, w,
                           float(prm.chunk_width), grading, per_robot, w_per_robot, weights,
                           counts)
    if status < 0:
        _check_finite(_SEG, seg)
        for k in range(n_v):
            _check_finite(_HUM, (hp, hv[k], ha[k]))
    per_robot.setflags(write=False)  # (cheaper than through .flags)
    w_per_robot.setflags(write=False)
    weights.setflags(write=False)
    sums, w_sums, n_nodes = per_robot.tolist(), w_per_robot.tolist(), counts[:, 0].tolist()
    out = []
    for k in range(n_v):  # FieldEvaluation's fields, without __init__'s per-field setattr
        ev = object.__new__(FieldEvaluation)
        ev.__dict__.update(value=math.fsum(sums[k]), per_robot=per_robot[k],
                           W0=weights[k, 0], W1=weights[k, 1], w=math.fsum(w_sums[k]),
                           w_per_robot=w_per_robot[k], params=prm, n_nodes=n_nodes[k])
        out.append(ev)
    return out


# coef = _TO_ATOMS @ moments of (c2 then) c1 (s^0, s^1, s^2): the weights in W0, then W1,
# of the atoms p0, e (then v0, dv): (1 - s)(r0 + e s) = r0 (1 - s) + e (s - s^2) and
# s (r0 + e s) = r0 s + e s^2, the same for (v0 + dv s) with c2
_TO_ATOMS_C1 = np.array([[1, -1, 0], [0, 1, -1], [0, 1, 0], [0, 0, 1]], dtype=float)
_TO_ATOMS_C2 = np.zeros((8, 6))
_TO_ATOMS_C2[[0, 1, 4, 5], 3:] = _TO_ATOMS_C1
_TO_ATOMS_C2[[2, 3, 6, 7], :3] = _TO_ATOMS_C1


def safety_field(
    seg_p0: np.ndarray, seg_p1: np.ndarray, seg_v0: np.ndarray, seg_v1: np.ndarray,
    human_p: np.ndarray, human_v: np.ndarray, *,
    m_h: float = M_H_DEFAULT, f_min: float = F_MIN_DEFAULT,
    nodes: int = NODES_DEFAULT, chunk_width: float = CHUNK_WIDTH_DEFAULT,
) -> float:
    """F-bar (eq. 19); evaluate_field(...).per_robot holds the F-bar_i of eq. 18."""
    prm = _params(m_h, f_min, nodes, chunk_width)
    if _field_kernel is not None:  # the compiled pass (its rate costs little more)
        seg = _segments(seg_p0, seg_p1, seg_v0, seg_v1)
        hp, hv, ha = _humans(human_p, human_v, np.zeros(np.shape(human_p)))
        return _compiled(seg, hp, hv[None], ha[None], prm, _GATED[True], _ONE_TWIN)[0].value
    seg, hum = _inputs((seg_p0, seg_p1, seg_v0, seg_v1),
                       (human_p, human_v, np.zeros(np.shape(human_p))), _SEG)
    return float(_integrate(seg, hum[3:], prm, "value")[0][0].sum())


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
    seg, hum = _inputs((seg_p0, seg_p1, seg_v0, seg_v1, seg_a0, seg_a1),
                       (human_p, human_v, human_a), _SEG_ACC)
    return float(_integrate(seg, hum[3:], prm, "direct")[0][1].sum())
