"""Model of one mobile manipulator: a two-axis base carrying a Comau Smart Six-like arm.

Joints ``q = [base_x, base_y, j1..j6]`` (m, m, rad x 6). The three robots of the
cell are identical; this module holds the parameters that the kinematics
(:mod:`hri_envs.kinematics`), the URDF generator (``tools/make_urdf.py``) and the
simulator all read, so it is the single source of truth.

Kinematic chain (URDF links, parent to child)::

    anchor --base_x (prismatic, world x)--> carriage --base_y (prismatic, world y)--> platform
    platform --j1--> turret --j2--> upper_arm --j3--> elbow --j4--> forearm
             --j5--> wrist --j6--> flange --tool_mount (fixed)--> tool

``anchor`` sits at the world origin (PyBullet loads every body there with a
fixed base); ``carriage`` is virtual; the platform frame lies on the ground under
the platform centre, so (q_x, q_y) are the world x, y of the platform centre.

DH convention. The published Smart Six table (DQ Robotics' ComauSmartSixRobot,
DESIGN.md sec. 2) is labelled standard DH, but read as standard DH it makes
z1 = -z0, i.e. joints 1 and 2 parallel, which is not the robot. Read in the
MODIFIED (Craig) convention, with each column holding (theta_i, d_i, a_{i-1},
alpha_{i-1}),

    T_{i-1,i} = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i + q_i) Tz(d_i),

it is the anthropomorphic Smart Six: shoulder 0.45 m above the mount, 0.15 m
shoulder offset, 0.59 m upper arm, 0.13 m elbow offset, 0.647 m forearm,
0.095 m flange, spherical wrist. It equals the textbook standard table
d = [0.45, 0, 0, 0.64707, 0, 0.095], a = [0.15, 0.59, 0.13, 0, 0, 0],
alpha = [pi/2, 0, pi/2, -pi/2, pi/2, 0] with q_std = [-q1, pi/2 - q2, pi/2 + q3,
-q4, -q5, pi/2 - q6] (same base frame, flange frames differ by a constant
rotation), as tests/hri_envs/test_robot_model.py checks. URDF link frame i IS
the modified-DH frame i, so joint i turns about the local z axis of link i. At
q = 0 the arm stands upright ("candle") and z1 points down, so positive j1 turns
clockwise seen from above; at j1 = j4 = 0, j2, j3 and j5 all turn about the
platform y axis and the tool tilts from vertical towards +x by j2 - j3 + j5
(e.g. j2 = 0.4, j3 = -1.0, j5 = 1.74: forearm forward, tool pointing down).

The tool (gripper, ``tool_length`` long) extends the flange away from the wrist
centre, i.e. along -z6. The ``tool`` link frame is the TCP: at the tool tip, its
z axis along the approach direction (-z6) and its x axis along -x6
(T_tcp = T6 Tz(-tool_length) Ry(pi)), so at q = 0 it is aligned with the world.

Link segments (eq. 16) and the link carrying both endpoints, so that every
segment is rigid::

    platform_long  platform   (-0.5, 0, 0.30) -> (0.5, 0, 0.30)
    platform_lat   platform   (0, -0.4, 0.30) -> (0, 0.4, 0.30)
    column         turret     mount point (on the j1 axis) -> j2 origin
    upper_arm      upper_arm  j2 origin -> j3 origin
    elbow          elbow      j3 origin -> point a3 along x3 (on the j4 axis)
    forearm        forearm    that point -> wrist centre (both on the j4 axis)
    wrist          wrist      wrist centre -> flange (j6 origin)
    tool           tool       flange -> TCP
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from hri_envs.errors import ConfigurationError

URDF_PATH = Path(__file__).resolve().parent / "assets" / "mobile_smart_six.urdf"
JOINT_NAMES: tuple[str, ...] = ("base_x", "base_y", "j1", "j2", "j3", "j4", "j5", "j6")
SEGMENT_NAMES: tuple[str, ...] = (
    "platform_long", "platform_lat", "column", "upper_arm", "elbow", "forearm", "wrist", "tool",
)
# URDF links in chain order. PyBullet numbers links from the first child, so the
# PyBullet link index of LINK_NAMES[k] is k - 1 (anchor is the base, index -1) and
# the movable joint JOINT_NAMES[k] has PyBullet joint index k.
LINK_NAMES: tuple[str, ...] = (
    "anchor", "carriage", "platform", "turret", "upper_arm", "elbow", "forearm", "wrist",
    "flange", "tool",
)
VIRTUAL_LINKS: tuple[str, ...] = ("anchor", "carriage")  # no geometry, not physical
TCP_LINK = "tool"
N_JOINTS = 8
N_SEGMENTS = 8
N_ARM_JOINTS = 6

# Paper limits (DESIGN.md sec. 2; base x, y first; m, rad, m/s, rad/s, N, N m).
PAPER_Q_MIN = (-30.0, -30.0, -2.97, -3.00, -1.57, -3.70, -2.27, -44.0)
PAPER_Q_MAX = (30.0, 30.0, 2.97, 1.13, 1.40, 3.70, 2.27, 50.0)
PAPER_QD_MAX = (2.0, 2.0, 2.4, 2.8, 3.0, 7.85, 6.5, 9.5)
PAPER_TAU_MAX = (500.0, 500.0, 877.0, 1460.0, 558.0, 46.0, 58.0, 46.0)

# Public Smart Six table (DQ Robotics), read as modified DH (see module docstring).
SMART_SIX_THETA = (0.0, -np.pi / 2, np.pi / 2, 0.0, 0.0, 0.0)
SMART_SIX_D = (-0.45, 0.0, 0.0, -0.64707, 0.0, -0.095)
SMART_SIX_A = (0.0, 0.15, 0.59, 0.13, 0.0, 0.0)
SMART_SIX_ALPHA = (np.pi, np.pi / 2, np.pi, -np.pi / 2, -np.pi / 2, np.pi / 2)

# Masses are not public. The arm totals 170 kg with the 8 kg gripper (the real
# Smart Six 6-1.4 weighs about 165 kg); 800 kg of platform makes the base, which
# moves 971 kg, accelerate at about 0.5 m/s^2 under its 500 N limit, the binding
# joint in the paper's Fig. 4.
ARM_LINK_MASSES = (60.0, 42.0, 32.0, 18.0, 8.0, 2.0)  # turret .. flange, kg

# Viscous friction (not public): N s/m for the base, N m s/rad for the arm; at
# the velocity limits it takes at most ~35 % of a joint's torque limit.
VISCOUS_FRICTION = (20.0, 20.0, 5.0, 5.0, 4.0, 2.0, 2.0, 1.0)


def _vector(value: Any, length: int, name: str) -> np.ndarray:
    """Copy ``value`` into a read-only float array of shape (length,)."""
    arr = np.array(value, dtype=float)
    if arr.shape != (length,):
        raise ConfigurationError(f"{name} must have shape ({length},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError(f"{name} contains NaN or inf: {arr}")
    arr.flags.writeable = False
    return arr


def _array_field(values: tuple[float, ...]) -> Any:
    return field(default_factory=lambda: np.array(values, dtype=float))


class _ArrayParams:
    """Value semantics (==, hash) for frozen dataclasses holding read-only arrays."""

    def _key(self) -> tuple:
        values = (np.asarray(getattr(self, f.name)) for f in fields(self))  # type: ignore[arg-type]
        return tuple((v.shape, v.tobytes()) for v in values)

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and self._key() == other._key()  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash(self._key())


@dataclass(frozen=True, eq=False)
class RobotLimits(_ArrayParams):
    """Joint limits of one robot (eq. 5, 33-35), ordered as JOINT_NAMES; paper defaults.

    Attributes (read-only arrays of shape (8,)):
        q_min, q_max: position limits (m, rad).
        qd_max: symmetric velocity limit, |qd| <= qd_max (m/s, rad/s).
        tau_max: symmetric force/torque limit, |tau| <= tau_max (N, N m).
    """

    q_min: np.ndarray = _array_field(PAPER_Q_MIN)
    q_max: np.ndarray = _array_field(PAPER_Q_MAX)
    qd_max: np.ndarray = _array_field(PAPER_QD_MAX)
    tau_max: np.ndarray = _array_field(PAPER_TAU_MAX)

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _vector(getattr(self, f.name), N_JOINTS, f.name))
        if np.any(self.q_min >= self.q_max):
            raise ConfigurationError(f"q_min must be < q_max, got {self.q_min} and {self.q_max}")
        if np.any(self.qd_max <= 0) or np.any(self.tau_max <= 0):
            raise ConfigurationError("qd_max and tau_max must be positive")


@dataclass(frozen=True)
class LinkSegment:
    """A rigid segment of eq. 16: endpoints ``p0``, ``p1`` fixed in the frame of ``link``."""

    name: str
    link: str
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class RobotGeometry(_ArrayParams):
    """Kinematic and inertial parameters of one robot; defaults are the Smart Six model.

    Attributes:
        dh_theta, dh_d, dh_a, dh_alpha: modified-DH columns (6,), column i holding
            theta_i, d_i, a_{i-1}, alpha_{i-1} (rad, m) -- see the module docstring.
        platform_size: AGV box (length x, width y, height z) in m.
        platform_clearance: height of the box bottom above the ground, m.
        platform_segment_height: height of the two platform segments, m.
        tool_length: flange to TCP along the flange axis, m.
        carriage_mass, platform_mass, tool_mass: kg.
        arm_masses: turret, upper_arm, elbow, forearm, wrist, flange (6,), kg.
    """

    dh_theta: np.ndarray = _array_field(SMART_SIX_THETA)
    dh_d: np.ndarray = _array_field(SMART_SIX_D)
    dh_a: np.ndarray = _array_field(SMART_SIX_A)
    dh_alpha: np.ndarray = _array_field(SMART_SIX_ALPHA)
    platform_size: np.ndarray = _array_field((1.0, 0.8, 0.45))
    platform_clearance: float = 0.05
    platform_segment_height: float = 0.30
    tool_length: float = 0.20
    carriage_mass: float = 1.0
    platform_mass: float = 800.0
    arm_masses: np.ndarray = _array_field(ARM_LINK_MASSES)
    tool_mass: float = 8.0

    def __post_init__(self) -> None:
        for name in ("dh_theta", "dh_d", "dh_a", "dh_alpha", "arm_masses"):
            object.__setattr__(self, name, _vector(getattr(self, name), N_ARM_JOINTS, name))
        object.__setattr__(self, "platform_size", _vector(self.platform_size, 3, "platform_size"))
        scalars = ("platform_clearance", "platform_segment_height", "tool_length",
                   "carriage_mass", "platform_mass", "tool_mass")
        for name in scalars:
            value = float(getattr(self, name))
            if not np.isfinite(value) or value < 0:
                raise ConfigurationError(f"{name} must be finite and >= 0, got {value}")
            object.__setattr__(self, name, value)
        if np.any(self.platform_size <= 0) or np.any(self.arm_masses <= 0):
            raise ConfigurationError("platform_size and arm_masses must be positive")

    @property
    def mount_height(self) -> float:
        """Height of the arm mount (platform top centre) above the ground, m."""
        return self.platform_clearance + float(self.platform_size[2])

    @property
    def arm_mass(self) -> float:
        """Total arm mass including the gripper, kg."""
        return float(self.arm_masses.sum()) + self.tool_mass

    @property
    def link_masses(self) -> dict[str, float]:
        """Mass of every URDF link, kg (the fixed anchor has none)."""
        arm = dict(zip(LINK_NAMES[3:9], (float(m) for m in self.arm_masses), strict=True))
        return {"anchor": 0.0, "carriage": self.carriage_mass,
                "platform": self.platform_mass, **arm, "tool": self.tool_mass}

    def joint_origins(self) -> np.ndarray:
        """Fixed transforms parent link -> child link at q_i = 0 for j1..j6, (6, 4, 4).

        Joint i contributes Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i); the
        joint rotation Rz(q_i) follows it (Rz and Tz commute). The parent of j1 is
        the platform frame, so its transform includes the mount height.
        """
        out = np.empty((N_ARM_JOINTS, 4, 4))
        for i in range(N_ARM_JOINTS):
            out[i] = (_rot_x(self.dh_alpha[i]) @ _trans(self.dh_a[i], 0.0, 0.0)
                      @ _rot_z(self.dh_theta[i]) @ _trans(0.0, 0.0, self.dh_d[i]))
        out[0] = _trans(0.0, 0.0, self.mount_height) @ out[0]
        return out

    def tool_transform(self) -> np.ndarray:
        """Flange (link 6) frame -> TCP frame, (4, 4): Tz(-tool_length) Ry(pi)."""
        return _trans(0.0, 0.0, -self.tool_length) @ np.diag((-1.0, 1.0, -1.0, 1.0))

    @property
    def segments(self) -> tuple[LinkSegment, ...]:
        """The 8 segments of eq. 16 in SEGMENT_NAMES order, derived from the DH table."""
        origins = self.joint_origins()
        length, width, _ = (float(v) for v in self.platform_size)
        h = self.platform_segment_height

        def joint_origin(i: int) -> tuple[float, ...]:  # origin of joint i+1, parent frame
            return tuple(float(v) for v in origins[i, :3, 3])

        # The j1 axis meets the mount plane at (0, 0, -d_1) in the turret frame.
        mount = (0.0, 0.0, -float(self.dh_d[0]))
        # Rx(alpha_3) leaves the x axis alone, so the j4 axis passes (a_3, 0, 0) of frame 3;
        # in frame 4 that same point is (0, 0, -d_4).
        elbow_tip = (float(self.dh_a[3]), 0.0, 0.0)
        forearm_root = (0.0, 0.0, -float(self.dh_d[3]))
        zero = (0.0, 0.0, 0.0)
        return (
            LinkSegment("platform_long", "platform", (-length / 2, 0.0, h), (length / 2, 0.0, h)),
            LinkSegment("platform_lat", "platform", (0.0, -width / 2, h), (0.0, width / 2, h)),
            LinkSegment("column", "turret", mount, joint_origin(1)),
            LinkSegment("upper_arm", "upper_arm", zero, joint_origin(2)),
            LinkSegment("elbow", "elbow", zero, elbow_tip),
            LinkSegment("forearm", "forearm", forearm_root, joint_origin(4)),
            LinkSegment("wrist", "wrist", zero, joint_origin(5)),
            LinkSegment("tool", "tool", (0.0, 0.0, -self.tool_length), zero),
        )


@dataclass(frozen=True, eq=False)
class RobotDynamicsParams(_ArrayParams):
    """Joint friction modelled by the simulator (the URDF has damping = friction = 0).

    Attributes:
        viscous_friction: diagonal of F in tau_f = F qd (8,), N s/m (base) and
            N m s/rad (arm).
    """

    viscous_friction: np.ndarray = _array_field(VISCOUS_FRICTION)

    def __post_init__(self) -> None:
        friction = _vector(self.viscous_friction, N_JOINTS, "viscous_friction")
        if np.any(friction < 0):
            raise ConfigurationError(f"viscous_friction must be >= 0, got {friction}")
        object.__setattr__(self, "viscous_friction", friction)

    @property
    def friction_matrix(self) -> np.ndarray:
        """F = diag(viscous_friction), (8, 8)."""
        return np.diag(self.viscous_friction)


DEFAULT_LIMITS = RobotLimits()
DEFAULT_GEOMETRY = RobotGeometry()
DEFAULT_DYNAMICS = RobotDynamicsParams()


_SNAP = 1e-15


def _trans(x: float, y: float, z: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = (x, y, z)
    return out


def _cos_sin(angle: float) -> tuple[float, float]:
    """cos and sin with round-off below 1e-15 snapped to zero, so that the DH
    transforms at multiples of pi/2 are exact (a clean URDF, exact segment ends)."""
    c, s = float(np.cos(angle)), float(np.sin(angle))
    return (0.0 if abs(c) < _SNAP else c), (0.0 if abs(s) < _SNAP else s)


def _rot_x(angle: float) -> np.ndarray:
    c, s = _cos_sin(angle)
    out = np.eye(4)
    out[1:3, 1:3] = ((c, -s), (s, c))
    return out


def _rot_z(angle: float) -> np.ndarray:
    c, s = _cos_sin(angle)
    out = np.eye(4)
    out[:2, :2] = ((c, -s), (s, c))
    return out
