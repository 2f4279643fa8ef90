"""The human's 15-point skeleton and its gait kinematics (shared by every human model).

:func:`_pose` turns the pelvis planar motion (position with its first three time
derivatives), the heading with two derivatives and the distance walked into the 15 points
with exact velocities and accelerations, by propagating second-order jets (value, first
and second time derivative) through the gait kinematics: one posing code path for the
scripted and the velocity-driven human (hri_envs.human), and no finite differences.

Gait: the phase advances with distance walked (one cycle per stride) and the swing amplitude is
``w / (1 + w)`` with ``w = (speed / gait_speed)**2``: zero when standing, smooth in the velocity
vector even through rest. Legs, arms and a small pelvis drop are sinusoids of the phase scaled by
that amplitude; limbs are rigid links rotating in the sagittal plane, so bone lengths never change.

One instant (the env's every control tick) runs compiled (hri_envs.skeleton_kernel, the same
jets as tuples); batches of instants and ``_pose(..., backend="numpy")`` run the numpy code
below, the reference the tests hold the kernel to.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from hri_envs.errors import ConfigurationError
from shields.dict_init import dict_init

try:  # the compiled single-instant pose (numba is a runtime dependency)
    from hri_envs.skeleton_kernel import pose_kernel as _pose_kernel
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _pose_kernel = None

__all__ = ["BONES", "N_POINTS", "POINT_NAMES", "HumanBody", "HumanState"]

POINT_NAMES: tuple[str, ...] = (
    "head", "neck", "torso", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_hand",
    "r_hand", "l_hip", "r_hip", "l_knee", "r_knee", "l_foot", "r_foot",
)  # fmt: skip
N_POINTS = len(POINT_NAMES)
_I = {name: i for i, name in enumerate(POINT_NAMES)}

# (point a, point b, HumanBody radius field) of each collision capsule.
_BONE_SPEC: tuple[tuple[str, str, str], ...] = (
    ("head", "neck", "head_radius"),
    ("neck", "torso", "trunk_radius"),
    ("l_shoulder", "r_shoulder", "shoulder_radius"),
    ("l_shoulder", "l_elbow", "upper_arm_radius"),
    ("r_shoulder", "r_elbow", "upper_arm_radius"),
    ("l_elbow", "l_hand", "forearm_radius"),
    ("r_elbow", "r_hand", "forearm_radius"),
    ("torso", "l_hip", "pelvis_radius"),
    ("torso", "r_hip", "pelvis_radius"),
    ("l_hip", "r_hip", "pelvis_radius"),
    ("l_hip", "l_knee", "thigh_radius"),
    ("r_hip", "r_knee", "thigh_radius"),
    ("l_knee", "l_foot", "shin_radius"),
    ("r_knee", "r_foot", "shin_radius"),
)
BONES: tuple[tuple[int, int], ...] = tuple((_I[a], _I[b]) for a, b, _ in _BONE_SPEC)
"""Point-index pairs drawn as capsules; radii from :meth:`HumanBody.bone_radii` (same order)."""


@dataclass(frozen=True)
class HumanBody:
    """Anthropometry and gait of the default adult (1.75 m), lengths in m, angles in rad.

    Vertical chain from the ground: ``foot_height`` (ankle) + ``shin_length`` + ``thigh_length``
    (hip joints) + ``pelvis_to_torso`` + ``torso_to_neck`` + ``neck_to_head`` (head centre) +
    ``head_radius`` = :attr:`height`. Proportions follow Winter's segment table.
    """

    foot_height: float = 0.08
    shin_length: float = 0.43
    thigh_length: float = 0.43
    hip_width: float = 0.18  # between the hip joint centres
    pelvis_to_torso: float = 0.20
    torso_to_neck: float = 0.34
    neck_to_head: float = 0.15
    shoulder_width: float = 0.38  # between the shoulder joint centres
    shoulder_drop: float = 0.05  # shoulders below the neck point
    upper_arm_length: float = 0.30
    forearm_length: float = 0.32  # elbow to hand centre
    # capsule radii
    head_radius: float = 0.12
    trunk_radius: float = 0.16
    shoulder_radius: float = 0.06
    upper_arm_radius: float = 0.055
    forearm_radius: float = 0.045
    pelvis_radius: float = 0.13
    thigh_radius: float = 0.08
    shin_radius: float = 0.06
    # gait
    stride_length: float = 1.4  # distance per gait cycle (two steps)
    gait_speed: float = 0.6  # m/s at which the swing reaches half its full amplitude
    hip_swing: float = 0.40  # thigh swing amplitude
    knee_flex: float = 0.70  # peak knee flexion, at mid-swing
    arm_swing: float = 0.30  # upper-arm swing amplitude, opposite to the same-side leg
    elbow_flex: float = 0.50  # peak elbow flexion, arm forward
    bob_depth: float = 0.03  # pelvis drop at double support (vertical bob)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ConfigurationError(f"HumanBody.{f.name} must be finite and >= 0, got {value}")
        if self.stride_length <= 0 or self.gait_speed <= 0:
            raise ConfigurationError("HumanBody.stride_length and gait_speed must be > 0")
        if self.bob_depth >= self.foot_height:
            raise ConfigurationError("HumanBody.bob_depth must be < foot_height (feet stay up)")

    @property
    def hip_height(self) -> float:
        """Standing height of the hip joints (m)."""
        return self.foot_height + self.shin_length + self.thigh_length

    @property
    def height(self) -> float:
        """Standing height, ground to top of the head (m)."""
        return (
            self.hip_height
            + self.pelvis_to_torso
            + self.torso_to_neck
            + self.neck_to_head
            + self.head_radius
        )

    def bone_radii(self) -> np.ndarray:
        """Capsule radius of each bone in :data:`BONES` (m), shape (len(BONES),)."""
        return np.array([getattr(self, field) for _, _, field in _BONE_SPEC])

    def scaled(self, height: float) -> HumanBody:
        """This body scaled to ``height`` (m): lengths, radii and stride scale, angles do not."""
        if not (np.isfinite(height) and height > 0):
            raise ConfigurationError(f"height must be finite and > 0, got {height}")
        k = height / self.height
        angles = {"hip_swing", "knee_flex", "arm_swing", "elbow_flex"}
        # gait_speed scales with sqrt(length) (Froude similarity), lengths linearly
        return dataclasses.replace(
            self,
            **{
                f.name: getattr(self, f.name) * (np.sqrt(k) if f.name == "gait_speed" else k)
                for f in dataclasses.fields(self)
                if f.name not in angles
            },
        )


@dict_init  # built every control tick (shields.dict_init)
@dataclass(frozen=True)
class HumanState:
    """The skeleton at one instant: world frame, SI units, read-only arrays.

    ``positions``, ``velocities``, ``accelerations``: (15, 3) in :data:`POINT_NAMES` order.
    ``pelvis_xy`` (2,): ground projection of the hip centre; ``pelvis_velocity`` (2,) its rate.
    ``heading`` (rad): the body faces ``(cos, sin)``; unwrapped, so continuous in time.
    :meth:`ScriptedHuman.states` returns the same fields with leading time axes (heading array).
    """

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    pelvis_xy: np.ndarray
    pelvis_velocity: np.ndarray
    heading: float


class _Jet:
    """A quantity with its first and second time derivatives; arithmetic applies the chain rule."""

    __slots__ = ("v", "d", "dd")
    __array_ufunc__ = None  # make ``ndarray * jet`` defer to _Jet.__rmul__

    def __init__(self, v: ArrayLike, d: ArrayLike = 0.0, dd: ArrayLike = 0.0) -> None:
        self.v, self.d, self.dd = v, d, dd

    def __add__(self, o: _Jet | ArrayLike) -> _Jet:
        if isinstance(o, _Jet):
            return _Jet(self.v + o.v, self.d + o.d, self.dd + o.dd)
        return _Jet(self.v + o, self.d, self.dd)

    __radd__ = __add__

    def __neg__(self) -> _Jet:
        return _Jet(-self.v, -self.d, -self.dd)

    def __sub__(self, o: _Jet | ArrayLike) -> _Jet:
        return self + (-o)

    def __rsub__(self, o: ArrayLike) -> _Jet:
        return -self + o

    def __mul__(self, o: _Jet | ArrayLike) -> _Jet:
        if isinstance(o, _Jet):
            return _Jet(
                self.v * o.v,
                self.d * o.v + self.v * o.d,
                self.dd * o.v + 2.0 * self.d * o.d + self.v * o.dd,
            )
        return _Jet(self.v * o, self.d * o, self.dd * o)

    __rmul__ = __mul__

    def apply(self, f: ArrayLike, f1: ArrayLike, f2: ArrayLike) -> _Jet:
        """g(self) given g, g', g'' evaluated at self.v."""
        return _Jet(f, f1 * self.d, f1 * self.dd + f2 * self.d * self.d)

    def sin(self) -> _Jet:
        s, c = np.sin(self.v), np.cos(self.v)
        return self.apply(s, c, -s)

    def cos(self) -> _Jet:
        s, c = np.sin(self.v), np.cos(self.v)
        return self.apply(c, -s, -c)


# Limbs, vectorised as [l_arm, r_arm, l_leg, r_leg]: root (shoulder / hip), middle (elbow / knee)
# and end (hand / foot) points. The right limbs run half a cycle behind the left ones.
_MID = np.array([_I["l_elbow"], _I["r_elbow"], _I["l_knee"], _I["r_knee"]])
_END = np.array([_I["l_hand"], _I["r_hand"], _I["l_foot"], _I["r_foot"]])
_SIDE = np.array([1.0, -1.0, 1.0, -1.0])
_ARM = np.array([1.0, 1.0, 0.0, 0.0])
_LEG = 1.0 - _ARM


def _scatter(base: np.ndarray, mid: _Jet, end: _Jet) -> _Jet:
    """A (..., 15) jet equal to the constant ``base`` except at the limbs' middle and end points."""
    shape = np.shape(mid.v)[:-1] + (N_POINTS,)
    out = [np.array(np.broadcast_to(base, shape)), np.zeros(shape), np.zeros(shape)]
    for arr, m, e in zip(out, (mid.v, mid.d, mid.dd), (end.v, end.d, end.dd), strict=True):
        arr[..., _MID], arr[..., _END] = m, e
    return _Jet(*out)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (..., 2) arrays, keeping a trailing axis: (..., 1)."""
    return np.einsum("...i,...i->...", a, b)[..., None]


_KERNEL_BODIES: dict[int, tuple[HumanBody, tuple]] = {}


def _kernel_body(body: HumanBody) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The body's parameters, y offsets and z offsets as pose_kernel takes them; kept
    per body object (hashing the 30-field dataclass costs more than the pose)."""
    hit = _KERNEL_BODIES.get(id(body))
    if hit is not None and hit[0] is body:
        return hit[1]
    if len(_KERNEL_BODIES) > 16:
        _KERNEL_BODIES.clear()
    out = _kernel_tables(body)
    _KERNEL_BODIES[id(body)] = (body, out)
    return out


def _kernel_tables(body: HumanBody) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    neck = body.pelvis_to_torso + body.torso_to_neck
    shoulder = neck - body.shoulder_drop
    prm = np.array([
        body.gait_speed, body.stride_length, body.hip_swing, body.arm_swing, body.elbow_flex,
        body.knee_flex, body.upper_arm_length, body.forearm_length, body.thigh_length,
        body.shin_length, body.hip_height, body.bob_depth, shoulder])
    z_off = np.zeros(N_POINTS)
    z_off[:5] = [neck + body.neck_to_head, neck, body.pelvis_to_torso, shoulder, shoulder]
    sw, hw = 0.5 * body.shoulder_width, 0.5 * body.hip_width
    ly = np.array([0.0, 0.0, 0.0, sw, -sw, sw, -sw, sw, -sw, hw, -hw, hw, -hw, hw, -hw])
    return prm, ly, z_off


def _pose(
    body: HumanBody,
    xy: np.ndarray,
    vel: np.ndarray,
    acc: np.ndarray,
    jerk: np.ndarray,
    heading: _Jet,
    distance: ArrayLike,
    backend: str = "numba",
) -> HumanState:
    """Skeleton from the pelvis planar motion (position, velocity, acceleration, jerk: (..., 2)),
    the heading jet and the distance walked (...). Shared by both humans; batched over the
    leading axes (per-instant quantities carry a trailing axis of 1 to broadcast over limbs).
    One instant runs compiled unless ``backend="numpy"`` (the reference)."""
    if backend == "numba" and _pose_kernel is not None and np.shape(xy) == (2,) \
            and (isinstance(heading.v, float) or np.ndim(heading.v) == 0):
        prm, ly, z_off = _kernel_body(body)
        arrays = [np.asarray(a, dtype=float) for a in (xy, vel, acc, jerk)]
        psi = np.array([heading.v, heading.d, heading.dd], dtype=float)
        out = _pose_kernel(prm, *arrays, psi, float(distance), ly, z_off)
        for a in out:
            a.flags.writeable = False
        pelvis_xy, pelvis_vel = arrays[0].copy(), arrays[1].copy()
        pelvis_xy.flags.writeable = pelvis_vel.flags.writeable = False
        return HumanState(*out, pelvis_xy, pelvis_vel, float(heading.v))
    speed = np.hypot(vel[..., :1], vel[..., 1:])
    # amplitude from the squared speed: smooth in the velocity vector, zero at rest
    w = _Jet(_dot(vel, vel), 2.0 * _dot(vel, acc), 2.0 * (_dot(acc, acc) + _dot(vel, jerk)))
    w = w * body.gait_speed**-2
    amp = w.apply(w.v / (1.0 + w.v), (1.0 + w.v) ** -2, -2.0 * (1.0 + w.v) ** -3)
    # phase advances with distance walked: dphi/dt = k |v|, d2phi/dt2 = k (v . a) / |v|
    k = 2.0 * np.pi / body.stride_length
    speed_rate = np.divide(_dot(vel, acc), speed, out=np.zeros_like(speed), where=speed > 0)
    phase = _Jet(k * np.asarray(distance, dtype=float)[..., None], k * speed, k * speed_rate)
    s0 = phase.sin()
    s, c = s0 * _SIDE, phase.cos() * _SIDE  # (..., 4) per limb

    # root angle (forward positive): thighs swing with the phase, arms against the same-side leg
    root = amp * s * (body.hip_swing * _LEG - body.arm_swing * _ARM)
    # middle joint, relative: elbow flexes forward (most with the arm forward), knee backward
    # (most at mid-swing, c = 1, for foot clearance)
    half = (1.0 + c) * 0.5
    elbow = (1.0 - s) * (0.5 * body.elbow_flex * _ARM)
    flex = amp * (elbow - half * half * (body.knee_flex * _LEG))
    distal = root + flex
    upper = np.array([body.upper_arm_length] * 2 + [body.thigh_length] * 2)
    lower = np.array([body.forearm_length] * 2 + [body.shin_length] * 2)
    mid_x = upper * root.sin()
    end_x = mid_x + lower * distal.sin()
    mid_dz = -upper * root.cos()
    end_dz = mid_dz - lower * distal.cos()

    # body frame: x forward, y left, z up; vertical offsets from the hip joints
    neck = body.pelvis_to_torso + body.torso_to_neck
    shoulder = neck - body.shoulder_drop
    z_off = np.zeros(N_POINTS)
    z_off[:5] = [neck + body.neck_to_head, neck, body.pelvis_to_torso, shoulder, shoulder]
    root_z = np.array([shoulder, shoulder, 0.0, 0.0])
    z_hip = body.hip_height - amp * body.bob_depth * s0 * s0  # lowest at double support
    lx = _scatter(np.zeros(N_POINTS), mid_x, end_x)
    lz = _scatter(z_off, mid_dz + root_z, end_dz + root_z) + z_hip
    sw, hw = 0.5 * body.shoulder_width, 0.5 * body.hip_width
    ly = np.array([0.0, 0.0, 0.0, sw, -sw, sw, -sw, sw, -sw, hw, -hw, hw, -hw, hw, -hw])

    psi = _Jet(*(np.asarray(x, dtype=float)[..., None] for x in (heading.v, heading.d, heading.dd)))
    ch, sh = psi.cos(), psi.sin()
    wx = ch * lx - sh * ly + _Jet(xy[..., :1], vel[..., :1], acc[..., :1])
    wy = sh * lx + ch * ly + _Jet(xy[..., 1:], vel[..., 1:], acc[..., 1:])

    def stack(attr: str) -> np.ndarray:
        out = np.stack([np.broadcast_to(getattr(j, attr), lz.v.shape) for j in (wx, wy, lz)], -1)
        out.flags.writeable = False
        return out

    pelvis_xy, pelvis_vel = np.array(xy, dtype=float), np.array(vel, dtype=float)
    pelvis_xy.flags.writeable = pelvis_vel.flags.writeable = False
    psi_out = float(heading.v) if np.ndim(heading.v) == 0 else np.array(heading.v, dtype=float)
    return HumanState(stack("v"), stack("d"), stack("dd"), pelvis_xy, pelvis_vel, psi_out)

