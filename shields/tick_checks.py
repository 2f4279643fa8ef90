"""Finiteness and shape checks of the compiled tick's inputs (numba): what
ShieldState.validate checks, so that the compiled tick runs only where the reference
would not raise."""

from __future__ import annotations

import math

from numba import literal_unroll, njit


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
