"""The robot's collision and visual primitives, and the capsules that enclose them.

The primitives follow the DH lengths of :class:`hri_envs.robot.RobotGeometry`;
``tools/make_urdf.py`` writes them into the shipped URDF, so the simulator and the
shield's clearance capsules (:func:`segment_radii`) see the same solids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hri_envs.robot import DEFAULT_GEOMETRY, SEGMENT_NAMES, RobotGeometry

#: Sides of the polygon circumscribing a cylinder's rims when enclosing it.
RIM_SIDES = 64
#: Added to every capsule radius (m): round-off and the rim polygon's slack.
RADIUS_PAD = 1e-3
#: Segments whose link another segment's capsule already encloses (no clearance row).
SHARED_LINK_SEGMENTS: tuple[str, ...] = ("platform_lat",)

@dataclass(frozen=True)
class Shape:
    """A box (dims = x, y, z sizes) or a cylinder (dims = radius, length along ``axis``)."""

    kind: str
    dims: tuple[float, ...]
    xyz: tuple[float, float, float]
    axis: str = "z"

    def inertia(self, mass: float) -> tuple[float, float, float]:
        """Diagonal inertia (ixx, iyy, izz) of the solid about its centre, link axes."""
        if self.kind == "box":
            sx, sy, sz = self.dims
            return (mass * (sy**2 + sz**2) / 12, mass * (sx**2 + sz**2) / 12,
                    mass * (sx**2 + sy**2) / 12)
        radius, length = self.dims
        axial, transverse = mass * radius**2 / 2, mass * (3 * radius**2 + length**2) / 12
        return tuple(axial if ax == self.axis else transverse for ax in "xyz")  # type: ignore


def link_shapes(g: RobotGeometry) -> dict[str, tuple[Shape, list[tuple[Shape, str]]]]:
    """Collision primitive and decorated visuals per physical link, in its link frame."""
    d, a, tool = g.dh_d, g.dh_a, g.tool_length
    sx, sy, sz = (float(v) for v in g.platform_size)
    body = Shape("box", (sx, sy, sz), (0.0, 0.0, g.platform_clearance + sz / 2))
    wheels = [(Shape("cylinder", (0.09, 0.06), (x, y, 0.09), "y"), "wheel_black")
              for x in (-0.35, 0.35) for y in (-sy / 2 + 0.03, sy / 2 - 0.03)]
    base_cast = Shape("cylinder", (0.21, 0.08), (0.0, 0.0, g.mount_height + 0.04))
    # Turret frame: origin on the j1 axis at shoulder height, z down to the mount.
    turret = Shape("cylinder", (0.19, -d[0] + 0.12), (0.0, 0.0, (-d[0] - 0.12) / 2))
    shoulder = Shape("cylinder", (0.13, 0.36), (a[1], 0.0, 0.0), "y")
    # Upper arm: x along the arm to the elbow, z on the j2 axis.
    upper = Shape("box", (a[2] + 0.24, 0.20, 0.24), (a[2] / 2, 0.0, 0.0))
    # Elbow: x to the j4 axis, the forearm leaves along -y, z on the j3 axis.
    elbow = Shape("box", (a[3] + 0.22, 0.32, 0.26), (a[3] / 2 - 0.01, -0.02, 0.0))
    elbow_joint = Shape("cylinder", (0.12, 0.30), (0.0, 0.0, 0.0))
    # Forearm: origin at the wrist centre, z back along the j4 axis to the elbow.
    forearm = Shape("cylinder", (0.08, -d[3] - 0.20), (0.0, 0.0, -d[3] / 2))
    wrist = Shape("cylinder", (0.075, 0.17), (0.0, 0.0, 0.0))  # about the j5 axis
    flange = Shape("cylinder", (0.05, 0.04), (0.0, 0.0, 0.02))  # z back to the wrist
    # Tool frame = TCP, z outward: the gripper spans z in [-tool, 0].
    gripper = Shape("box", (0.12, 0.10, tool), (0.0, 0.0, -tool / 2))
    palm = Shape("box", (0.12, 0.10, 0.6 * tool), (0.0, 0.0, -0.7 * tool))
    fingers = [(Shape("box", (0.02, 0.05, 0.4 * tool), (x, 0.0, -0.2 * tool)), "tool_dark")
               for x in (-0.04, 0.04)]
    return {
        "platform": (body, [(body, "agv_grey"), *wheels, (base_cast, "joint_grey")]),
        "turret": (turret, [(turret, "arm_blue"), (shoulder, "joint_grey")]),
        "upper_arm": (upper, [(upper, "arm_blue")]),
        "elbow": (elbow, [(elbow, "arm_blue"), (elbow_joint, "joint_grey")]),
        "forearm": (forearm, [(forearm, "arm_blue")]),
        "wrist": (wrist, [(wrist, "joint_grey")]),
        "flange": (flange, [(flange, "joint_grey")]),
        "tool": (gripper, [(palm, "tool_dark"), *fingers]),
    }


def _vertices(shape: Shape) -> np.ndarray:
    """Points whose convex hull contains the solid, in its link frame, (k, 3)."""
    centre = np.asarray(shape.xyz, dtype=float)
    if shape.kind == "box":
        half = 0.5 * np.asarray(shape.dims, dtype=float)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return centre + corners * half
    radius, length = shape.dims
    # a polygon circumscribing each rim circle contains it
    r = radius / math.cos(math.pi / RIM_SIDES)
    angle = 2.0 * math.pi * np.arange(RIM_SIDES) / RIM_SIDES
    ring = np.stack([r * np.cos(angle), r * np.sin(angle)], axis=1)
    axis = "xyz".index(shape.axis)
    others = [k for k in range(3) if k != axis]
    pts = np.zeros((2 * RIM_SIDES, 3))
    for side, z in enumerate((-0.5 * length, 0.5 * length)):
        block = pts[side * RIM_SIDES:(side + 1) * RIM_SIDES]
        block[:, others] = ring
        block[:, axis] = z
    return centre + pts


def _point_segment_distance(points: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    e = p1 - p0
    s = np.clip((points - p0) @ e / max(float(e @ e), 1e-18), 0.0, 1.0)
    return np.linalg.norm(points - (p0 + s[:, None] * e), axis=1)


def segment_radii(geometry: RobotGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """Radius of a capsule around each segment enclosing its link's collision solid, (L,) m.

    Segment ``tool`` also encloses the flange (fixed to the tool). NaN for the segments of
    :data:`SHARED_LINK_SEGMENTS`, whose link another segment's capsule encloses already.
    """
    shapes = link_shapes(geometry)
    tool_from_flange = np.linalg.inv(geometry.tool_transform())
    flange = _vertices(shapes["flange"][0])
    flange_in_tool = (tool_from_flange[:3, :3] @ flange.T).T + tool_from_flange[:3, 3]
    radii = np.full(len(SEGMENT_NAMES), np.nan)
    for k, seg in enumerate(geometry.segments):
        if seg.name in SHARED_LINK_SEGMENTS:
            continue
        points = _vertices(shapes[seg.link][0])
        if seg.link == "tool":
            points = np.vstack([points, flange_in_tool])
        dist = _point_segment_distance(points, np.asarray(seg.p0), np.asarray(seg.p1))
        radii[k] = float(dist.max()) + RADIUS_PAD
    radii.flags.writeable = False
    return radii
