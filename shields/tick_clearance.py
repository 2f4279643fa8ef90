"""The capsule clearances of shields.clearance, compiled (numba), with pair pruning.

The same closest-point sequence and rates as shields.clearance (the reference); pairs
that a sphere bound shows cannot matter to any row or test are left out (see
clearance_pairs).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from shields.tick_layout import (
    P_C_DECEL,
    P_C_HORIZON,
    P_C_MIN,
    P_C_RELEASE,
    P_HUMAN_CAP,
    S_CLR_MIN,
)

#: Floor on axis lengths and distances (m), as shields.clearance.GEOMETRY_EPS.
GEOMETRY_EPS = 1e-9


@njit(cache=True, nogil=True, inline="always")
def _clip01(x):
    return min(max(x, 0.0), 1.0)


#: Slack (m) on the sphere bound of a capsule pair's clearance, far above rounding.
BOUND_SLACK = 1e-6


@njit(cache=True, nogil=True)
def human_closure(speed, accel, horizon, cap):
    """shields.clearance.human_closure for one pair, the same operations in the same
    order: how far the human closes within ``horizon`` s."""
    top = max(cap, speed)
    room = top - speed
    if not (accel > 0.0 and room > 0.0):
        return speed * horizon
    t_top = room / accel
    if t_top >= horizon:
        return speed * horizon + 0.5 * accel * horizon * horizon
    return speed * horizon + room * (horizon - 0.5 * t_top)


@njit(cache=True, nogil=True)
def clearance_pairs(seg_p0, seg_p1, seg_v0, seg_v1, human_p, human_v, human_a, used, bones,
                    radius_l, bone_radius, stop, window, prm, pair_f, pair_i, so):
    """The (robot, used segment, bone) pairs of shields.clearance.clearances, in its
    order: pair_f (P, 9) = clearance, robot_rate, human_rate, robot_closing,
    human_closing, s, t, max(axis distance, eps), human_accel, and pair_i (P, 3) =
    robot, segment, bone. Returns the number of pairs written.

    A pair is left out only when a lower bound on its clearance (the axes' bounding
    spheres, less BOUND_SLACK) shows that it cannot matter: the bound is at least the
    row horizon (no row), its approach gap and its barrier, bounded with the segment's
    largest endpoint speed and the human's mean speed, pass the approach test and the
    release margins, and it is not below the least clearance found (written to so as
    S_CLR_MIN, exact). Every pair within the horizon is computed exactly, and every
    test reads the same outcome as over all pairs (shields.filter_reference, _approach)."""
    n = seg_p0.shape[0]
    n_o = human_p.shape[0]
    n_b = bones.shape[0]
    c_min, decel, horizon, release = prm[P_C_MIN], prm[P_C_DECEL], prm[P_C_HORIZON], \
        prm[P_C_RELEASE]
    hmx = hmy = hmz = hax = hay = haz = 0.0  # the mean human velocity and acceleration
    for j in range(n_o):
        hmx += human_v[j, 0]
        hmy += human_v[j, 1]
        hmz += human_v[j, 2]
        hax += human_a[j, 0]
        hay += human_a[j, 1]
        haz += human_a[j, 2]
    hmx, hmy, hmz, hax, hay, haz = hmx / n_o, hmy / n_o, hmz / n_o, hax / n_o, hay / n_o, \
        haz / n_o
    h_speed = math.sqrt(hmx * hmx + hmy * hmy + hmz * hmz)
    # the most any pair's human can close within the window (human_closure grows with
    # the speed and the acceleration along the normal, at most these norms)
    h_reach = human_closure(h_speed, math.sqrt(hax * hax + hay * hay + haz * haz), window,
                            prm[P_HUMAN_CAP])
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
            sl = used[li]
            p0x, p0y, p0z = seg_p0[i, sl, 0], seg_p0[i, sl, 1], seg_p0[i, sl, 2]
            d1x, d1y, d1z = seg_p1[i, sl, 0] - p0x, seg_p1[i, sl, 1] - p0y, seg_p1[i, sl, 2] - p0z
            v0x, v0y, v0z = seg_v0[i, sl, 0], seg_v0[i, sl, 1], seg_v0[i, sl, 2]
            v1x, v1y, v1z = seg_v1[i, sl, 0], seg_v1[i, sl, 1], seg_v1[i, sl, 2]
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
                        - h_reach >= max(release, 0.0):
                    skipped[n_skipped] = (i * used.shape[0] + li) * n_b + bi
                    n_skipped += 1
                    continue
                clr_min = min(clr_min, _pair(
                    p0x, p0y, p0z, d1x, d1y, d1z, v0x, v0y, v0z, v1x, v1y, v1z, a, a_ok,
                    a_safe, bq, bi, radius_l[li] + bone_radius[bi], hmx, hmy, hmz, hax, hay,
                    haz, eps2, eps4, pair_f, k_pair))
                pair_i[k_pair, 0] = i
                pair_i[k_pair, 1] = sl
                pair_i[k_pair, 2] = bi
                k_pair += 1
    # a skipped pair can still hold the least clearance (every pair far): compute those
    # whose bound is below the least found, exactly, for it alone
    scratch = np.empty((1, 9))
    for q in range(n_skipped):
        code = skipped[q]
        bi = code % n_b
        li = (code // n_b) % used.shape[0]
        i = code // (n_b * used.shape[0])
        sl = used[li]
        p0x, p0y, p0z = seg_p0[i, sl, 0], seg_p0[i, sl, 1], seg_p0[i, sl, 2]
        d1x, d1y, d1z = seg_p1[i, sl, 0] - p0x, seg_p1[i, sl, 1] - p0y, seg_p1[i, sl, 2] - p0z
        a = d1x * d1x + d1y * d1y + d1z * d1z
        cx, cy, cz = p0x + 0.5 * d1x, p0y + 0.5 * d1y, p0z + 0.5 * d1z
        gx, gy, gz = cx - bq[bi, 12], cy - bq[bi, 13], cz - bq[bi, 14]
        bound = math.sqrt(gx * gx + gy * gy + gz * gz) - (
            0.5 * math.sqrt(a) + radius_l[li] + BOUND_SLACK) - bq[bi, 15]
        if bound < clr_min:
            clr_min = min(clr_min, _pair(
                p0x, p0y, p0z, d1x, d1y, d1z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, a, a > eps2,
                a if a > eps2 else 1.0, bq, bi, radius_l[li] + bone_radius[bi], 0.0, 0.0,
                0.0, 0.0, 0.0, 0.0, eps2, eps4, scratch, 0))
    so[S_CLR_MIN] = clr_min
    return k_pair


@njit(cache=True, nogil=True, inline="always")
def _pair(p0x, p0y, p0z, d1x, d1y, d1z, v0x, v0y, v0z, v1x, v1y, v1z, a, a_ok, a_safe,
          bq, bi, radius, hmx, hmy, hmz, hax, hay, haz, eps2, eps4, pair_f, k):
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
    pair_f[k, 8] = nx * hax + ny * hay + nz * haz
    return clearance


@njit(cache=True, nogil=True)
def _pair_normal(seg_p0, seg_p1, human_p, bones, pair_f, pair_i, k, normal):
    i, sl, bi = pair_i[k, 0], pair_i[k, 1], pair_i[k, 2]
    s, t, inv = pair_f[k, 5], pair_f[k, 6], pair_f[k, 7]
    p0, p1 = seg_p0[i, sl], seg_p1[i, sl]
    q0, q1 = human_p[bones[bi, 0]], human_p[bones[bi, 1]]
    for a in range(3):
        normal[a] = ((p0[a] + s * (p1[a] - p0[a])) - (q0[a] + t * (q1[a] - q0[a]))) / inv
