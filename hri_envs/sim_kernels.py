"""Compiled geometry of hri_envs.sim's per-tick work (no pybullet here).

The capsule poses of the human's bones (centres, quaternions rotating z onto each bone,
and the resulting axes) and the lower bounds that prune the human-robot distance
queries, as loops: the numpy forms in hri_envs.sim (``_z_to``, ``_distance_bounds``)
are the reference the tests hold these to. Compiled on first use (numba, cache=True).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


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
def distance_bounds(link_pos, link_rot, frame, local, radius, mid, axis, half, bone_radius,
                    slack):
    """Lower bounds (B, R, K) on the (bone, robot link) surface distances: the capsule
    axis to the link's bounding sphere, less both radii and the slack."""
    n_b, n_r, n_k = mid.shape[0], link_pos.shape[0], frame.shape[0]
    out = np.empty((n_b, n_r, n_k))
    centre = np.empty((n_r, n_k, 3))
    for r in range(n_r):
        for k in range(n_k):
            f = frame[k]
            for c in range(3):
                centre[r, k, c] = link_pos[r, f, c] + (
                    link_rot[r, f, c, 0] * local[k, 0] + link_rot[r, f, c, 1] * local[k, 1]
                    + link_rot[r, f, c, 2] * local[k, 2])
    for b in range(n_b):
        for r in range(n_r):
            for k in range(n_k):
                rx = centre[r, k, 0] - mid[b, 0]
                ry = centre[r, k, 1] - mid[b, 1]
                rz = centre[r, k, 2] - mid[b, 2]
                along = rx * axis[b, 0] + ry * axis[b, 1] + rz * axis[b, 2]
                along = min(max(along, -half[b]), half[b])
                gx, gy, gz = rx - along * axis[b, 0], ry - along * axis[b, 1], \
                    rz - along * axis[b, 2]
                out[b, r, k] = math.sqrt(gx * gx + gy * gy + gz * gz) - (
                    bone_radius[b] + radius[k] + slack)
    return out
