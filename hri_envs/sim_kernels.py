"""Compiled geometry of hri_envs.sim's per-tick work (no pybullet here).

The capsule poses of the human's bones (centres, quaternions rotating z onto each bone,
and the resulting axes) and the lower bounds that prune the human-robot distance
queries, as loops: the numpy forms in hri_envs.distance_bounds are the reference the
tests hold these to. The contact test of the paper loop's compiled plant, and that
plant's whole period (``chain_period``: dynamics_kernel.plant_period, then the test).
Compiled on first use (numba, cache=True).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hri_envs.dynamics_kernel import plant_period


@njit(cache=True, nogil=True)
def capsule_poses(points, bone_i, bone_j):
    """Centres (B, 3), quaternions (x, y, z, w) (B, 4) and z axes (B, 3) of the bones."""
    n_b = bone_i.shape[0]
    centres = np.empty((n_b, 3))
    quats = np.empty((n_b, 4))
    axes = np.empty((n_b, 3))
    for k in range(n_b):
        a, b = points[bone_i[k]], points[bone_j[k]]
        dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        for c in range(3):
            centres[k, c] = (a[c] + b[c]) / 2
        norm = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-12)
        dx, dy, dz = dx / norm, dy / norm, dz / norm
        x, y, z, w = -dy, dx, 0.0, 1.0 + dz  # the half-way rotation from z to d
        if w < 1e-9:  # d = -z: a half turn about x
            x, y, z, w = 1.0, 0.0, 0.0, 0.0
        qn = math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / qn, y / qn, z / qn, w / qn
        quats[k, 0], quats[k, 1], quats[k, 2], quats[k, 3] = x, y, z, w
        axes[k, 0] = 2 * (x * z + w * y)
        axes[k, 1] = 2 * (y * z - w * x)
        axes[k, 2] = 1 - 2 * (x * x + y * y)
    return centres, quats, axes


@njit(cache=True, nogil=True)
def smallest(flat, k):
    """Indices and values of the ``k`` smallest entries of ``flat`` (1-D, k <= its size)
    in nondecreasing order of value, ties in index order (an insertion into k slots: the
    pruned query needs the first few of a few hundred bounds)."""
    idx = np.empty(k, dtype=np.int64)
    val = np.empty(k)
    n = 0
    for i in range(flat.size):
        v = flat[i]
        if n == k and not v < val[k - 1]:
            continue
        j = n if n < k else k - 1
        while j > 0 and v < val[j - 1]:
            if j < k:
                idx[j], val[j] = idx[j - 1], val[j - 1]
            j -= 1
        if j < k:
            idx[j], val[j] = i, v
        if n < k:
            n += 1
    return idx, val


@njit(cache=True, nogil=True, inline="always")
def _clamp01(x):
    return min(max(x, 0.0), 1.0)


@njit(cache=True, nogil=True)
def segment_distance(p1x, p1y, p1z, d1x, d1y, d1z, p2x, p2y, p2z, d2x, d2y, d2z):
    """Distance between the segments p1 + s d1 and p2 + t d2, s, t in [0, 1] (Ericson,
    Real-Time Collision Detection, 5.1.9)."""
    rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-18
    if a <= eps and e <= eps:
        s = t = 0.0
    elif a <= eps:
        s, t = 0.0, _clamp01(f / e)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            s, t = _clamp01(-c / a), 0.0
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            s = _clamp01((b * f - c * e) / denom) if denom > 0.0 else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = _clamp01(-c / a), 0.0
            elif t > 1.0:
                s, t = _clamp01((b - c) / a), 1.0
    gx = rx + s * d1x - t * d2x
    gy = ry + s * d1y - t * d2y
    gz = rz + s * d1z - t * d2z
    return math.sqrt(gx * gx + gy * gy + gz * gz)


@njit(cache=True, nogil=True)
def _nearest_axis_gap(p1x, p1y, p1z, d1x, d1y, d1z, c, axes, e, rounds):
    """The segment's gap to the box (centre c, unit axes[a], half extents e) along the
    axis through the nearest points that ``rounds`` alternating projections find (-inf
    when they meet). Any unit axis n bounds the distance from below, min n.y - max n.x
    over the segment's y and the box's x, and this one is the exact distance once the
    projections have converged: tight off the box's faces too."""
    a = d1x * d1x + d1y * d1y + d1z * d1z
    inv = 1.0 / a if a > 1e-18 else 0.0
    # the segment's point nearest the centre
    t = min(max(((c[0] - p1x) * d1x + (c[1] - p1y) * d1y + (c[2] - p1z) * d1z) * inv, 0.0),
            1.0)
    yx, yy, yz = p1x + t * d1x, p1y + t * d1y, p1z + t * d1z
    xx, xy, xz = c[0], c[1], c[2]
    for _ in range(rounds):
        xx, xy, xz = c[0], c[1], c[2]  # the box's point nearest y
        for k in range(3):
            ux, uy, uz = axes[k, 0], axes[k, 1], axes[k, 2]
            along = (yx - c[0]) * ux + (yy - c[1]) * uy + (yz - c[2]) * uz
            along = min(max(along, -e[k]), e[k])
            xx, xy, xz = xx + along * ux, xy + along * uy, xz + along * uz
        t = min(max(((xx - p1x) * d1x + (xy - p1y) * d1y + (xz - p1z) * d1z) * inv, 0.0),
                1.0)  # the segment's point nearest x
        yx, yy, yz = p1x + t * d1x, p1y + t * d1y, p1z + t * d1z
    nx, ny, nz = yx - xx, yy - xy, yz - xz
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    if norm <= 1e-12:
        return -math.inf
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    support = 0.0
    for k in range(3):
        support += e[k] * abs(nx * axes[k, 0] + ny * axes[k, 1] + nz * axes[k, 2])
    t0 = (p1x - c[0]) * nx + (p1y - c[1]) * ny + (p1z - c[2]) * nz
    t1 = t0 + (d1x * nx + d1y * ny + d1z * nz)
    return min(t0, t1) - support


@njit(cache=True, nogil=True)
def distance_bounds(link_pos, link_rot, frame, centre, axis, half, radius, box_axes,
                    box_half, mid, bone_axis, bone_half, bone_radius, slack):
    """Lower bounds (B, R, K) on the (bone, robot link) surface distances: the largest of
    the distance between the capsule's axis and the axis of a capsule that holds the
    link's collision primitive less its radius, the distance to the primitive's bounding
    sphere less its radius, and the gap along any of the axes of the box that holds it,
    less the bone's radius and the slack (``nearest_axis_bounds`` tightens chosen ones)."""
    n_b, n_r, n_k = mid.shape[0], link_pos.shape[0], frame.shape[0]
    out = np.empty((n_b, n_r, n_k))
    start = np.empty((n_r, n_k, 3))  # the link capsules' axes: start + (0..1) * span
    span = np.empty((n_r, n_k, 3))
    centres = np.empty((n_r, n_k, 3))
    axes = np.empty((n_r, n_k, 3, 3))  # [.., c, a]: component a of the box's axis c
    for r in range(n_r):
        for k in range(n_k):
            f = frame[k]
            for c in range(3):
                o = link_pos[r, f, c] + (link_rot[r, f, c, 0] * centre[k, 0]
                                         + link_rot[r, f, c, 1] * centre[k, 1]
                                         + link_rot[r, f, c, 2] * centre[k, 2])
                w = (link_rot[r, f, c, 0] * axis[k, 0] + link_rot[r, f, c, 1] * axis[k, 1]
                     + link_rot[r, f, c, 2] * axis[k, 2]) * half[k]
                start[r, k, c] = o - w
                span[r, k, c] = 2.0 * w
                centres[r, k, c] = o
                for a in range(3):
                    axes[r, k, a, c] = (link_rot[r, f, c, 0] * box_axes[k, 0, a]
                                        + link_rot[r, f, c, 1] * box_axes[k, 1, a]
                                        + link_rot[r, f, c, 2] * box_axes[k, 2, a])
    for b in range(n_b):
        hb = bone_half[b]
        p1x, p1y, p1z = mid[b, 0] - hb * bone_axis[b, 0], mid[b, 1] - hb * bone_axis[b, 1], \
            mid[b, 2] - hb * bone_axis[b, 2]
        d1x, d1y, d1z = 2.0 * hb * bone_axis[b, 0], 2.0 * hb * bone_axis[b, 1], \
            2.0 * hb * bone_axis[b, 2]
        for r in range(n_r):
            for k in range(n_k):
                gap = segment_distance(p1x, p1y, p1z, d1x, d1y, d1z,
                                       start[r, k, 0], start[r, k, 1], start[r, k, 2],
                                       span[r, k, 0], span[r, k, 1], span[r, k, 2])
                # the bounding sphere (centre, hypot(half, radius)) is tighter off the ends
                to_centre = segment_distance(
                    p1x, p1y, p1z, d1x, d1y, d1z, start[r, k, 0] + 0.5 * span[r, k, 0],
                    start[r, k, 1] + 0.5 * span[r, k, 1], start[r, k, 2] + 0.5 * span[r, k, 2],
                    0.0, 0.0, 0.0)
                bound = max(gap - radius[k], to_centre - math.hypot(half[k], radius[k]))
                # the box's axes: exact beside a face, where the capsule is loose
                ex = p1x - centres[r, k, 0]
                ey = p1y - centres[r, k, 1]
                ez = p1z - centres[r, k, 2]
                for a in range(3):
                    ux, uy, uz = axes[r, k, a, 0], axes[r, k, a, 1], axes[r, k, a, 2]
                    t0 = ex * ux + ey * uy + ez * uz
                    t1 = (ex + d1x) * ux + (ey + d1y) * uy + (ez + d1z) * uz
                    e = box_half[k, a]
                    bound = max(bound, min(t0, t1) - e, -e - max(t0, t1))
                out[b, r, k] = bound - (bone_radius[b] + slack)
    return out


@njit(cache=True, nogil=True)
def tighten(flat, low, link_pos, link_rot, frame, centre, box_axes, box_half, mid, bone_axis,
            bone_half, bone_radius, slack, rounds):
    """The pairs ``flat`` (indices into distance_bounds' (bone, robot, link) array) with
    their bounds ``low`` tightened: each raised to the bone's gap to the box holding the
    link's primitive along the axis through their nearest points (_nearest_axis_gap)
    less the bone's radius and the slack, another lower bound on the pair's distance,
    exact off the box's corners and edges too. Returned as (pairs, bounds) in
    nondecreasing order of the tightened bound (stable)."""
    n_r, n_k = link_pos.shape[0], frame.shape[0]
    n = flat.shape[0]
    order = np.empty(n, dtype=np.int64)
    tight = np.empty(n)
    c = np.empty(3)
    axes = np.empty((3, 3))
    for i in range(n):
        b, rest = divmod(flat[i], n_r * n_k)
        r, k = divmod(rest, n_k)
        f = frame[k]
        for a in range(3):
            c[a] = link_pos[r, f, a] + (link_rot[r, f, a, 0] * centre[k, 0]
                                        + link_rot[r, f, a, 1] * centre[k, 1]
                                        + link_rot[r, f, a, 2] * centre[k, 2])
            for e in range(3):  # row e: the box's axis e in the world
                axes[e, a] = (link_rot[r, f, a, 0] * box_axes[k, 0, e]
                              + link_rot[r, f, a, 1] * box_axes[k, 1, e]
                              + link_rot[r, f, a, 2] * box_axes[k, 2, e])
        hb = bone_half[b]
        gap = _nearest_axis_gap(
            mid[b, 0] - hb * bone_axis[b, 0], mid[b, 1] - hb * bone_axis[b, 1],
            mid[b, 2] - hb * bone_axis[b, 2], 2.0 * hb * bone_axis[b, 0],
            2.0 * hb * bone_axis[b, 1], 2.0 * hb * bone_axis[b, 2], c, axes, box_half[k],
            rounds)
        value = max(low[i], gap - (bone_radius[b] + slack))
        j = i  # insertion: after every equal one (stable)
        while j > 0 and tight[j - 1] > value:
            tight[j] = tight[j - 1]
            order[j] = order[j - 1]
            j -= 1
        tight[j] = value
        order[j] = flat[i]
    return order, tight



@njit(cache=True, nogil=True)
def contact_free(link_pos, link_rot, frame, centre, axis, half, radius, box_axes, box_half,
                 still_frame, travel, margin):
    """Whether no robot can come within ``margin`` of another robot or of the floor
    (z = 0) while each robot's points move at most ``travel`` (N,) m: bounds from the
    hulls of the collision primitives (distance_bounds.link_hulls) at the link frames
    ``link_pos`` (N, F, 3), ``link_rot`` (N, F, 3, 3). A pair of hulls is apart by at
    least their capsules' distance and by their boxes' gap along any face normal; a
    hull's lowest point is at least its box's and its capsule's. The hulls of frame
    ``still_frame`` (the platform, moved by the horizontal base joints alone) keep their
    height."""
    n_rob, n_k = link_pos.shape[0], frame.shape[0]
    c = np.empty((n_rob, n_k, 3))
    a = np.empty((n_rob, n_k, 3))
    bx = np.empty((n_rob, n_k, 3, 3))
    for r in range(n_rob):
        for k in range(n_k):
            f = frame[k]
            for i in range(3):
                c[r, k, i] = link_pos[r, f, i] + link_rot[r, f, i, 0] * centre[k, 0] \
                    + link_rot[r, f, i, 1] * centre[k, 1] + link_rot[r, f, i, 2] * centre[k, 2]
                a[r, k, i] = link_rot[r, f, i, 0] * axis[k, 0] \
                    + link_rot[r, f, i, 1] * axis[k, 1] + link_rot[r, f, i, 2] * axis[k, 2]
                for m in range(3):
                    bx[r, k, i, m] = link_rot[r, f, i, 0] * box_axes[k, 0, m] \
                        + link_rot[r, f, i, 1] * box_axes[k, 1, m] \
                        + link_rot[r, f, i, 2] * box_axes[k, 2, m]
            box_low = c[r, k, 2] - (abs(bx[r, k, 2, 0]) * box_half[k, 0]
                                    + abs(bx[r, k, 2, 1]) * box_half[k, 1]
                                    + abs(bx[r, k, 2, 2]) * box_half[k, 2])
            cap_low = c[r, k, 2] - abs(a[r, k, 2]) * half[k] - radius[k]
            need = margin + (0.0 if f == still_frame else travel[r])
            if not max(box_low, cap_low) >= need:  # (a NaN is not clear either)
                return False
    for r1 in range(n_rob):
        for r2 in range(r1 + 1, n_rob):
            need = margin + travel[r1] + travel[r2]
            for k1 in range(n_k):
                for k2 in range(n_k):
                    h1, h2 = half[k1], half[k2]
                    bound = segment_distance(
                        c[r1, k1, 0] - h1 * a[r1, k1, 0], c[r1, k1, 1] - h1 * a[r1, k1, 1],
                        c[r1, k1, 2] - h1 * a[r1, k1, 2], 2.0 * h1 * a[r1, k1, 0],
                        2.0 * h1 * a[r1, k1, 1], 2.0 * h1 * a[r1, k1, 2],
                        c[r2, k2, 0] - h2 * a[r2, k2, 0], c[r2, k2, 1] - h2 * a[r2, k2, 1],
                        c[r2, k2, 2] - h2 * a[r2, k2, 2], 2.0 * h2 * a[r2, k2, 0],
                        2.0 * h2 * a[r2, k2, 1], 2.0 * h2 * a[r2, k2, 2]) \
                        - radius[k1] - radius[k2]
                    if bound >= need:
                        continue
                    d0 = c[r2, k2, 0] - c[r1, k1, 0]
                    d1 = c[r2, k2, 1] - c[r1, k1, 1]
                    d2 = c[r2, k2, 2] - c[r1, k1, 2]
                    for side in range(2):  # the face normals of box 1, then of box 2
                        rs, ks = (r1, k1) if side == 0 else (r2, k2)
                        for m in range(3):
                            n0, n1, n2 = bx[rs, ks, 0, m], bx[rs, ks, 1, m], bx[rs, ks, 2, m]
                            gap = abs(n0 * d0 + n1 * d1 + n2 * d2)
                            for i in range(3):
                                gap -= abs(n0 * bx[r1, k1, 0, i] + n1 * bx[r1, k1, 1, i]
                                           + n2 * bx[r1, k1, 2, i]) * box_half[k1, i]
                                gap -= abs(n0 * bx[r2, k2, 0, i] + n1 * bx[r2, k2, 1, i]
                                           + n2 * bx[r2, k2, 2, i]) * box_half[k2, i]
                            bound = max(bound, gap)
                    if not bound >= need:
                        return False
    return True


@njit(cache=True, nogil=True)
def chain_period(q0, qd0, qdd_ref, friction, tau_max, rot0, pos0, axis, prismatic, mass, com,
                 inertia, gravity, dt, n_steps, q_lo, q_hi, limit_margin, qd_cap, link_pos,
                 link_rot, frame, centre, hull_axis, half, radius, box_axes, box_half,
                 still_frame, reach, margin):
    """The paper loop's period integrated by the compiled chain, in one call: the plant
    from (q0, qd0) (dynamics_kernel.plant_period), then contact_free on how far the
    period's joint speeds can carry any point (the base speeds plus the arm speeds times
    ``reach``). (status, q, qd, torques, saturated, qdd_measured); status 1: a joint near
    a limit or too fast, 2: a contact may start; in both PyBullet must step the period."""
    q, qd = q0.copy(), qd0.copy()
    torques, peak = np.empty(q.shape), np.empty(q.shape)
    saturated = np.zeros(q.shape, dtype=np.int64)
    qdd_measured = np.empty(q.shape)
    if plant_period(q, qd, qdd_ref, friction, tau_max, rot0, pos0, axis, prismatic, mass,
                    com, inertia, gravity, dt, n_steps, q_lo, q_hi, limit_margin, qd_cap,
                    torques, saturated, peak):
        return 1, q, qd, torques, saturated, qdd_measured
    period = n_steps * dt
    n_rob, n = q.shape
    travel = np.empty(n_rob)
    for r in range(n_rob):
        arm = peak[r, 2]  # summed left to right, as numpy sums six numbers
        for j in range(3, n):
            arm += peak[r, j]
        travel[r] = period * (peak[r, 0] + peak[r, 1] + reach * arm)
    if not contact_free(link_pos, link_rot, frame, centre, hull_axis, half, radius, box_axes,
                        box_half, still_frame, travel, margin):
        return 2, q, qd, torques, saturated, qdd_measured
    for r in range(n_rob):
        for j in range(n):
            qdd_measured[r, j] = (qd[r, j] - qd0[r, j]) / period
    return 0, q, qd, torques, saturated, qdd_measured
