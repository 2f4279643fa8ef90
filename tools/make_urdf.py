"""Generate ``hri_envs/assets/mobile_smart_six.urdf`` from :mod:`hri_envs.robot`.

robot.py is the single source of truth (DH table, masses, limits); this script
only adds the collision / visual primitives, whose sizes follow the DH lengths.
The output is deterministic, and a test checks that the shipped file equals it.

Usage (from the repository root)::

    python tools/make_urdf.py            # rewrite the shipped URDF
    python tools/make_urdf.py --check    # exit 1 if the shipped URDF is stale

Every physical link has exactly one collision primitive; its inertia is that of
the solid primitive with the link's mass (axis-aligned, so the inertia tensor is
diagonal and the inertial frame is not rotated). PyBullet recomputes inertias
from the collision shapes unless loaded with ``flags=p.URDF_USE_INERTIA_FROM_FILE``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))  # run from a checkout without `pip install -e .`

import numpy as np  # noqa: E402

from hri_envs.link_shapes import Shape, link_shapes  # noqa: E402
from hri_envs.robot import (  # noqa: E402
    DEFAULT_GEOMETRY,
    DEFAULT_LIMITS,
    JOINT_NAMES,
    LINK_NAMES,
    URDF_PATH,
    RobotGeometry,
    RobotLimits,
)

ROBOT_NAME = "mobile_smart_six"
MATERIALS = {
    "agv_grey": (0.32, 0.34, 0.38, 1.0),
    "wheel_black": (0.05, 0.05, 0.05, 1.0),
    "arm_blue": (0.05, 0.30, 0.62, 1.0),
    "joint_grey": (0.72, 0.73, 0.76, 1.0),
    "tool_dark": (0.15, 0.15, 0.16, 1.0),
}
VIRTUAL_INERTIA = 1e-3  # kg m^2, the massless-in-spirit carriage
_AXIS_RPY = {"x": (0.0, math.pi / 2, 0.0), "y": (math.pi / 2, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}


def _num(x: float, decimals: int | None = 12) -> str:
    """Deterministic, readable number: rounded to ``decimals`` (None: exact), no -0."""
    value = float(x) if decimals is None else round(float(x), decimals)
    return "0" if value == 0 else repr(value)


def _vec(values: tuple[float, ...] | np.ndarray, decimals: int | None = 12) -> str:
    return " ".join(_num(v, decimals) for v in values)


def _rpy(rot: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw of R = Rz(yaw) Ry(pitch) Rx(roll), yaw = 0 at gimbal lock."""
    sin_pitch = float(np.clip(-rot[2, 0], -1.0, 1.0))
    if abs(sin_pitch) < 1.0 - 1e-12:
        rpy = (math.atan2(rot[2, 1], rot[2, 2]), math.asin(sin_pitch),
               math.atan2(rot[1, 0], rot[0, 0]))
    else:
        rpy = (math.atan2(sin_pitch * rot[0, 1], rot[1, 1]), math.copysign(math.pi / 2, sin_pitch),
               0.0)
    if not np.allclose(_rot_from_rpy(rpy), rot, atol=1e-12):
        raise RuntimeError(f"rpy conversion failed for\n{rot}")
    return rpy


def _rot_from_rpy(rpy: tuple[float, float, float]) -> np.ndarray:
    (cr, sr), (cp, sp), (cy, sy) = ((math.cos(v), math.sin(v)) for v in rpy)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _geometry_xml(shape: Shape) -> str:
    if shape.kind == "box":
        return f'<box size="{_vec(shape.dims)}"/>'
    return f'<cylinder radius="{_num(shape.dims[0])}" length="{_num(shape.dims[1])}"/>'


def _shape_xml(tag: str, shape: Shape, material: str | None = None) -> list[str]:
    rpy = _AXIS_RPY[shape.axis] if shape.kind == "cylinder" else (0.0, 0.0, 0.0)
    lines = [f"    <{tag}>",
             f'      <origin xyz="{_vec(shape.xyz)}" rpy="{_vec(rpy, None)}"/>',
             f"      <geometry>{_geometry_xml(shape)}</geometry>"]
    if material is not None:
        lines.append(f'      <material name="{material}"/>')
    return [*lines, f"    </{tag}>"]


def _inertial_xml(mass: float, xyz: tuple[float, ...], inertia: tuple[float, ...]) -> list[str]:
    ixx, iyy, izz = inertia
    return ["    <inertial>",
            f'      <origin xyz="{_vec(xyz)}" rpy="0 0 0"/>',
            f'      <mass value="{_num(mass)}"/>',
            f'      <inertia ixx="{_num(ixx)}" ixy="0" ixz="0" iyy="{_num(iyy)}" iyz="0" '
            f'izz="{_num(izz)}"/>',
            "    </inertial>"]


def _link_xml(name: str, g: RobotGeometry, shapes: dict) -> list[str]:
    mass = g.link_masses[name]
    lines = [f'  <link name="{name}">']
    if name in shapes:
        collision, visuals = shapes[name]
        lines += _inertial_xml(mass, collision.xyz, collision.inertia(mass))
        for shape, material in visuals:
            lines += _shape_xml("visual", shape, material)
        lines += _shape_xml("collision", collision)
    else:  # anchor (fixed, massless) and the virtual carriage
        inertia = (VIRTUAL_INERTIA if mass > 0 else 0.0,) * 3
        lines += _inertial_xml(mass, (0.0, 0.0, 0.0), inertia)
    return [*lines, "  </link>"]


def _joint_xml(name: str, kind: str, parent: str, child: str, transform: np.ndarray,
               axis: tuple[float, ...] = (0.0, 0.0, 1.0), limits: RobotLimits | None = None,
               index: int = 0) -> list[str]:
    lines = [f'  <joint name="{name}" type="{kind}">',
             f'    <parent link="{parent}"/>',
             f'    <child link="{child}"/>',
             f'    <origin xyz="{_vec(transform[:3, 3])}" '
             f'rpy="{_vec(_rpy(transform[:3, :3]), None)}"/>']
    if limits is not None:
        lines += [f'    <axis xyz="{_vec(axis)}"/>',
                  f'    <limit lower="{_num(limits.q_min[index])}" '
                  f'upper="{_num(limits.q_max[index])}" '
                  f'velocity="{_num(limits.qd_max[index])}" '
                  f'effort="{_num(limits.tau_max[index])}"/>',
                  # Viscous friction is applied by the simulator (RobotDynamicsParams).
                  '    <dynamics damping="0" friction="0"/>']
    return [*lines, "  </joint>"]


def build_urdf(geometry: RobotGeometry = DEFAULT_GEOMETRY,
               limits: RobotLimits = DEFAULT_LIMITS) -> str:
    """The URDF text of one robot (deterministic)."""
    shapes = link_shapes(geometry)
    lines = ['<?xml version="1.0"?>',
             "<!-- Generated by tools/make_urdf.py from hri_envs/robot.py: do not edit. -->",
             f'<robot name="{ROBOT_NAME}">']
    for name, rgba in MATERIALS.items():
        lines.append(f'  <material name="{name}"><color rgba="{_vec(rgba)}"/></material>')
    for name in LINK_NAMES:
        lines += _link_xml(name, geometry, shapes)
    eye = np.eye(4)
    lines += _joint_xml("base_x", "prismatic", "anchor", "carriage", eye, (1.0, 0.0, 0.0),
                        limits, 0)
    lines += _joint_xml("base_y", "prismatic", "carriage", "platform", eye, (0.0, 1.0, 0.0),
                        limits, 1)
    origins = geometry.joint_origins()
    for i in range(6):
        lines += _joint_xml(JOINT_NAMES[2 + i], "revolute", LINK_NAMES[2 + i], LINK_NAMES[3 + i],
                            origins[i], limits=limits, index=2 + i)
    lines += _joint_xml("tool_mount", "fixed", "flange", "tool", geometry.tool_transform())
    return "\n".join([*lines, "</robot>", ""])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if the file is stale")
    parser.add_argument("-o", "--output", type=Path, default=URDF_PATH)
    args = parser.parse_args(argv)
    text = build_urdf()
    if args.check:
        current = args.output.read_text() if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is stale: run python tools/make_urdf.py", file=sys.stderr)
            return 1
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
