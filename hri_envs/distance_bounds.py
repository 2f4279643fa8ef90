"""The geometry that orders and prunes the human-robot distance queries (numpy, no PyBullet).

hri_envs.sim asks PyBullet for the true distance of a few (bone, robot link) pairs, in
the order of lower bounds on their distances, until a bound passes the best distance
found (BulletWorld.min_human_robot_distance). This module holds those bounds' shapes
(the capsule, sphere and box around each link's collision primitive, from the URDF),
the bounds themselves, the lazy order in which the pairs are taken and the bones'
capsule poses: the numpy reference forms of hri_envs.sim_kernels, which the tests hold
the compiled ones to.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from hri_envs.dynamics import rpy_matrix
from hri_envs.errors import ConfigurationError
from hri_envs.robot import LINK_NAMES

try:  # the compiled selection of the smallest bounds (numpy is the reference)
    from hri_envs.sim_kernels import smallest as _smallest
except ImportError:  # pragma: no cover - numba missing
    _smallest = None

# Slack (m) of the lower bound on a (bone, link) distance that prunes the distance
# queries: Bullet's collision margins and the rounding of the link frames. The largest
# shortfall of a query below the bound's geometry, over 8000 random near-contact
# configurations (520k pairs, 48k of them within 0.1 m), is 1.0e-3 m, Bullet's 1 mm
# margin on the cylinders and the elbow's box; tests/hri_envs/test_sim.py checks every
# bound against its query and the pruned value against every query.
DISTANCE_BOUND_SLACK = 0.01
# The pruned distance query sorts only this many of the smallest bounds first (it
# typically stops after one or two queries); the rest are sorted if it gets that far.
FIRST_BOUNDS = 16
# Alternating projections (the box's point nearest the bone's, then back) behind the
# nearest-axis part of those bounds: two put it within a few mm of the exact distance
# in the typical case, the human a metre or more away.
NEAREST_AXIS_ROUNDS = 2


def by_bound(flat: np.ndarray):
    """(index, value) of ``flat`` in nondecreasing order of value, sorted lazily."""
    if flat.size <= FIRST_BOUNDS:
        order = np.argsort(flat, kind="stable")
        yield from zip(order.tolist(), flat[order].tolist(), strict=True)
        return
    if _smallest is not None:
        first = _smallest(flat, FIRST_BOUNDS)[0]
    else:
        first = np.argpartition(flat, FIRST_BOUNDS - 1)[:FIRST_BOUNDS]
        first = first[np.argsort(flat[first], kind="stable")]
    yield from zip(first.tolist(), flat[first].tolist(), strict=True)
    rest = np.ones(flat.size, dtype=bool)
    rest[first] = False
    others = np.flatnonzero(rest)
    others = others[np.argsort(flat[others], kind="stable")]
    yield from zip(others.tolist(), flat[others].tolist(), strict=True)


def distance_bounds(link_pos: np.ndarray, link_rot: np.ndarray, hulls: tuple[np.ndarray, ...],
                    bone_axes: tuple[np.ndarray, np.ndarray], bone_half: np.ndarray,
                    bone_radius: np.ndarray, slack: float = DISTANCE_BOUND_SLACK, *,
                    nearest: bool = True) -> np.ndarray:
    """Lower bounds (bones, robots, links) on the (bone, link) surface distances.

    ``link_pos`` (N, 10, 3) and ``link_rot`` (N, 10, 3, 3) are the robots' URDF link
    frames, ``hulls`` what :func:`link_hulls` gives, ``bone_axes`` the capsules'
    (centres, unit axes) (B, 3) each, with their half-lengths and radii. The largest of
    the capsule-axis, bounding-sphere and box-axis gaps, and, unless ``nearest=False``
    (the compiled all-pairs form, sim_kernels.distance_bounds), the gap along the axis
    through the nearest points of bone and box (sim_kernels.tighten), each less the
    bone's radius and ``slack``.
    """
    _, frame, centre, axis, half, radius, box_axes, box_half = hulls
    rot = link_rot[:, frame]
    w = np.einsum("nkab,kb->nka", rot, axis) * half[:, None]
    p2 = (link_pos[:, frame] + np.einsum("nkab,kb->nka", rot, centre) - w)[None]
    d2 = (2.0 * w)[None]
    mid, bone_axis = bone_axes
    hb = (bone_half[:, None] * bone_axis)[:, None, None]
    p1, d1 = mid[:, None, None] - hb, 2.0 * hb
    r = p1 - p2
    dot = lambda x, y: np.einsum("...a,...a->...", x, y)  # noqa: E731
    a, e, f, c, b = dot(d1, d1), dot(d2, d2), dot(d2, r), dot(d1, r), dot(d1, d2)
    a, e, c, b = np.broadcast_arrays(a, e, c, b)
    eps = 1e-18
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = a * e - b * b
        s = np.where(denom > 0.0, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0),
                     np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
        t = np.clip(t, 0.0, 1.0)
        # degenerate segments (points)
        s = np.where(e <= eps, np.clip(-c / a, 0.0, 1.0), s)
        t = np.where(e <= eps, 0.0, t)
        t = np.where(a <= eps, np.clip(f / e, 0.0, 1.0), t)
        s = np.where(a <= eps, 0.0, s)
        both = (a <= eps) & (e <= eps)
        s, t = np.where(both, 0.0, s), np.where(both, 0.0, t)
    gap = np.linalg.norm(r + s[..., None] * d1 - t[..., None] * d2, axis=-1)
    # the bounding sphere (centre, hypot(half, radius)) is tighter off the ends
    rel = p2 + 0.5 * d2 - p1
    along = np.clip(dot(rel, d1) / np.maximum(a, eps), 0.0, 1.0)
    to_centre = np.linalg.norm(rel - along[..., None] * d1, axis=-1)
    bound = np.maximum(gap - radius, to_centre - np.hypot(half, radius))
    # the box holding the primitive, along its own axes (projections onto a unit
    # axis shorten every distance): exact beside a face, where the capsule is loose
    world_axes = np.einsum("nkab,kbc->nkac", rot, box_axes)  # columns: the box axes
    ends = np.stack([p1, p1 + d1], axis=-2) - (p2 + 0.5 * d2)[..., None, :]
    along = np.einsum("bnkea,nkac->bnkec", ends, world_axes)  # (B, N, K, 2, 3)
    lo, hi = along.min(axis=-2), along.max(axis=-2)
    box_gap = np.maximum(lo - box_half, -box_half - hi).max(axis=-1)
    bound = np.maximum(bound, box_gap)
    if not nearest:
        return bound - (bone_radius[:, None, None] + slack)
    # the axis through the nearest points that alternating projections find
    centre = (p2 + 0.5 * d2)[..., None, :]  # (1, N, K, 1, 3)
    axes_t = np.swapaxes(world_axes, -1, -2)[None]  # rows: the box axes

    def on_segment(x):
        t = np.clip(dot(x - p1, d1) / np.where(a > 1e-18, a, np.inf), 0.0, 1.0)
        return p1 + t[..., None] * d1

    y = on_segment(centre[..., 0, :])
    for _ in range(NEAREST_AXIS_ROUNDS):
        along = np.clip(np.einsum("bnkca,bnka->bnkc", axes_t, y - centre[..., 0, :]),
                        -box_half, box_half)
        x = centre[..., 0, :] + np.einsum("bnkc,bnkca->bnka", along, axes_t)
        y = on_segment(x)
    n = y - x
    norm = np.linalg.norm(n, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        n = n / norm[..., None]
    support = (box_half * np.abs(np.einsum("bnka,bnkca->bnkc", n, axes_t))).sum(axis=-1)
    ends = np.einsum("bnkea,bnka->bnke", np.stack([p1, p1 + d1], axis=-2)
                     - centre, n)
    nearest_gap = np.where(norm > 1e-12, ends.min(axis=-1) - support, -np.inf)
    bound = np.maximum(bound, nearest_gap)
    return bound - (bone_radius[:, None, None] + slack)


def link_hulls(urdf, link_index: dict[str, int]) -> tuple[np.ndarray, ...]:
    """Bounding shapes of the robot's collision primitives, from the URDF: PyBullet link
    index, LINK_NAMES index of the link frame, then in that frame the axis centre (K, 3),
    unit axis (K, 3), half-length (K,) and radius (K,) of a capsule holding the
    primitive (a cylinder is its own capsule's core; a box's capsule runs along its
    longest edge), and the axes (K, 3, 3; columns) and half extents (K, 3) of the box
    holding it (the box itself; a cylinder's bounding box), centred on the same centre."""
    pb, frame, centre, axis, half, radius, box_axes, box_half = [], [], [], [], [], [], [], []
    for link in ET.fromstring(urdf.read_text()).iter("link"):
        for col in link.iter("collision"):
            origin = col.find("origin")
            xyz = [0.0, 0.0, 0.0] if origin is None else \
                [float(v) for v in origin.get("xyz", "0 0 0").split()]
            rpy = [0.0, 0.0, 0.0] if origin is None else \
                [float(v) for v in origin.get("rpy", "0 0 0").split()]
            geom = col.find("geometry")
            box, cyl = geom.find("box"), geom.find("cylinder")
            if box is not None:
                size = np.array([float(v) for v in box.get("size").split()])
                k = int(np.argmax(size))
                local_axis = np.eye(3)[k]
                h = 0.5 * size[k]
                r = 0.5 * float(np.linalg.norm(np.delete(size, k)))
                extents = 0.5 * size
            elif cyl is not None:
                local_axis = np.array([0.0, 0.0, 1.0])
                h, r = 0.5 * float(cyl.get("length")), float(cyl.get("radius"))
                extents = np.array([r, r, h])
            else:
                raise ConfigurationError(f"unsupported collision geometry in link "
                                         f"{link.get('name')!r} of the robot URDF")
            rot = rpy_matrix(rpy)
            pb.append(link_index[link.get("name")])
            frame.append(LINK_NAMES.index(link.get("name")))
            centre.append(xyz)
            axis.append(rot @ local_axis)
            half.append(h)
            radius.append(r)
            box_axes.append(rot)
            box_half.append(extents)
    return (np.array(pb, dtype=int), np.array(frame, dtype=int), np.array(centre, dtype=float),
            np.array(axis, dtype=float), np.array(half, dtype=float),
            np.array(radius, dtype=float), np.array(box_axes, dtype=float),
            np.array(box_half, dtype=float))


def robot_reach(urdf, hulls: tuple[np.ndarray, ...]) -> float:
    """An upper bound (m) on the distance from any joint's origin to any point of the
    collision primitives it moves: the lengths of all the URDF's joint offsets plus the
    farthest hull point from its link frame (centre, half-length and radius of
    ``link_hulls``' capsules). A joint turning at w rad/s moves no point faster than
    w times this."""
    offsets = 0.0
    for joint in ET.fromstring(urdf.read_text()).iter("joint"):
        origin = joint.find("origin")
        if origin is not None:
            offsets += float(np.linalg.norm([float(v) for v in origin.get("xyz", "0 0 0").split()]))
    _, _, centre, _, half, radius, _, _ = hulls
    return offsets + float(np.max(np.linalg.norm(centre, axis=1) + half + radius))


def capsule_poses(points: np.ndarray, bone_i: np.ndarray,
                         bone_j: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres, quaternions and z axes of the bones between skeleton ``points`` i and j:
    the reference of hri_envs.sim_kernels.capsule_poses."""
    a, b = points[bone_i], points[bone_j]
    centres, quats = (a + b) / 2, _z_to(b - a)
    x, y, z, w = quats.T  # the capsules' axes: the quaternions' image of z
    axes = np.column_stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    return centres, quats, axes


def _z_to(directions: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w), (K, 4), rotating the z axis onto each of ``directions`` (K, 3).

    q = (z x d, 1 + z.d) normalised is the half-way rotation; it degenerates only for
    d = -z, where any half turn about a horizontal axis does.
    """
    d = directions / np.maximum(np.linalg.norm(directions, axis=1, keepdims=True), 1e-12)
    quat = np.column_stack([-d[:, 1], d[:, 0], np.zeros(len(d)), 1.0 + d[:, 2]])
    flip = quat[:, 3] < 1e-9
    quat[flip] = (1.0, 0.0, 0.0, 0.0)
    return quat / np.linalg.norm(quat, axis=1, keepdims=True)
