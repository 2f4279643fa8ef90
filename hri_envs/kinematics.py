"""Vectorised kinematics of N mobile manipulators: TCP pose, Jacobians, Jdot*qdot, segments.

This runs every control tick, so it is closed-form numpy over stacked arrays:
the six-joint chain product is a loop of batched 3x3 products, everything per
point and per Jacobian column is one array expression (no loop over robots or
points).

For a point p on a link moved by the revolute joints k (world axis z_k through
o_k), the geometric Jacobian column is z_k x (p - o_k) = z_k x p + m_k with the
moment m_k = o_k x z_k; the prismatic base columns are the constant world x and
y axes. Jdot qdot is the acceleration of p at qdd = 0,

    Jdot qdot = sum_k qd_k [ (omega_{k-1} x z_k) x (p - o_k) + z_k x (pdot - odot_k) ],

evaluated per link b (not per point and joint) through the link's affine
velocity field v(p) = V_b + omega_b x p, whose rate at qdd = 0 is the field
a(p) = A_b + (S(alpha_b) + S(omega_b)^2) p. omega_b, V_b, alpha_b and A_b are
cumulative sums over the chain (Featherstone's spatial-vector recursion); the
angular part of Jdot qdot is alpha_6. Tests check both forms against finite
differences and PyBullet.
Segment points (eq. 16) are rigid in one link, so the velocity / acceleration of
p^s is the interpolation of the endpoint values (DESIGN.md sec. 2).

Backends: ``backend="numba"`` (the default) runs the same recursion compiled
(hri_envs.kinematics_kernel); ``backend="numpy"`` runs the array code below, the
reference the tests hold the kernel to. Without numba the default falls back to numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hri_envs.errors import ConfigurationError
from hri_envs.robot import (
    DEFAULT_GEOMETRY,
    DEFAULT_LIMITS,
    LINK_NAMES,
    N_ARM_JOINTS,
    N_JOINTS,
    N_SEGMENTS,
    TCP_LINK,
    RobotGeometry,
    RobotLimits,
)
from shields.dict_init import dict_init

try:  # the compiled kernel (numba is a runtime dependency; numpy is the reference)
    from hri_envs.kinematics_kernel import fk_kernel as _fk_kernel
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _fk_kernel = None

BACKENDS = ("numba", "numpy")
N_LINKS = len(LINK_NAMES)
_ARM0 = LINK_NAMES.index("turret")  # link index of the first arm link
_TCP = LINK_NAMES.index(TCP_LINK)
_PLATFORM = LINK_NAMES.index("platform")


@dict_init  # built every control tick (shields.dict_init)
@dataclass(frozen=True)
class KinematicsResult:
    """Kinematics of N robots (world frame, SI units); 6-vectors are [linear; angular].

    Attributes:
        ee_pos (N, 3), ee_rot (N, 3, 3): TCP position and orientation.
        ee_vel (N, 6): TCP twist J qd.
        ee_jacobian (N, 6, 8): geometric Jacobian of the TCP.
        ee_jdqd (N, 6): Jdot qdot of the TCP.
        seg_p0, seg_p1 (N, 8, 3): segment endpoints (eq. 16), SEGMENT_NAMES order.
        seg_v0, seg_v1 (N, 8, 3): their velocities.
        seg_jac0, seg_jac1 (N, 8, 3, 8): their positional Jacobians.
        seg_jdqd0, seg_jdqd1 (N, 8, 3): their Jdot qdot.
        link_pos (N, 10, 3), link_rot (N, 10, 3, 3): URDF link frames, LINK_NAMES order.
    """

    ee_pos: np.ndarray
    ee_rot: np.ndarray
    ee_vel: np.ndarray
    ee_jacobian: np.ndarray
    ee_jdqd: np.ndarray
    seg_p0: np.ndarray
    seg_p1: np.ndarray
    seg_v0: np.ndarray
    seg_v1: np.ndarray
    seg_jac0: np.ndarray
    seg_jac1: np.ndarray
    seg_jdqd0: np.ndarray
    seg_jdqd1: np.ndarray
    link_pos: np.ndarray
    link_rot: np.ndarray


@dataclass(frozen=True)
class _Tables:
    """Constant arrays derived once per geometry."""

    rot_cos: np.ndarray  # (6, 3, 3) joint_rot Rz(q) = rot_cos cos q + rot_sin sin q + rot_fixed
    rot_sin: np.ndarray
    rot_fixed: np.ndarray
    joint_pos: np.ndarray  # (6, 3) joint origin in the parent frame
    child_pos: np.ndarray  # (6, 3) joint_pos[1:] and the TCP in the flange frame
    tool_rot: np.ndarray  # (3, 3) flange -> TCP
    point_link: np.ndarray  # (P,) link index of each tracked point
    point_body: np.ndarray  # (P,) number of arm joints moving it (0 = platform, 6 = wrist on)
    point_local: np.ndarray  # (P, 3, 1) its coordinates in that link frame
    point_mask: np.ndarray  # (6, 1, P) 1 where arm joint k moves the point
    kernel_args: tuple  # the tables as the compiled kernel takes them


_CACHE: dict[int, tuple[RobotGeometry, _Tables]] = {}
_LEVI_CIVITA = np.zeros((3, 3, 3))  # [j, i, k] = eps_ijk, so that S(a) = a @ it (reshaped)
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[1, 0, 2] = _LEVI_CIVITA[2, 1, 0] = 1.0
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = -1.0
_LEVI_CIVITA = _LEVI_CIVITA.reshape(3, 9)


def _tables(geometry: RobotGeometry) -> _Tables:
    # Keyed by identity (geometries are immutable); holding the object keeps its id unique.
    hit = _CACHE.get(id(geometry))
    if hit is not None and hit[0] is geometry:
        return hit[1]
    origins, tool = geometry.joint_origins(), geometry.tool_transform()
    segments = geometry.segments
    # Tracked points: the 8 segment starts, the 8 segment ends, then the TCP.
    links = np.array([LINK_NAMES.index(s.link) for s in segments] * 2 + [_TCP])
    local = [s.p0 for s in segments] + [s.p1 for s in segments] + [(0.0, 0.0, 0.0)]
    body = np.clip(links - _PLATFORM, 0, N_ARM_JOINTS)
    mask = (np.arange(N_ARM_JOINTS)[:, None] < body[None, :]).astype(float)[:, None]
    rot, pos = origins[:, :3, :3], origins[:, :3, 3]
    tab = dict(
        rot_cos=rot * (1.0, 1.0, 0.0), rot_sin=rot[..., (1, 0, 2)] * (1.0, -1.0, 0.0),
        rot_fixed=rot * (0.0, 0.0, 1.0), joint_pos=pos.copy(),
        child_pos=np.concatenate((pos[1:], tool[None, :3, 3])), tool_rot=tool[:3, :3].copy(),
        point_link=links, point_body=body, point_local=np.array(local, dtype=float)[..., None],
        point_mask=mask)
    kernel_args = tuple(np.ascontiguousarray(a) for a in (
        tab["rot_cos"], tab["rot_sin"], tab["rot_fixed"], tab["joint_pos"], tab["child_pos"],
        tab["tool_rot"], links.astype(np.int64), body.astype(np.int64),
        tab["point_local"][..., 0], mask[:, 0]))
    tables = _Tables(**tab, kernel_args=kernel_args)
    if len(_CACHE) > 8:
        _CACHE.clear()
    _CACHE[id(geometry)] = (geometry, tables)
    return tables


def _skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrices S(a) (..., 3, 3), S(a) b = a x b."""
    return (a @ _LEVI_CIVITA).reshape(a.shape[:-1] + (3, 3))


def _batch(x: np.ndarray, name: str, width: int = N_JOINTS) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ConfigurationError(f"{name} must have shape (N, {width}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ConfigurationError(f"{name} contains NaN or inf")
    return arr


def kernel_result(p, v, a, jac, link_pos, link_rot, ee_vel, ee_jac, ee_jdqd
                  ) -> KinematicsResult:
    """The KinematicsResult of the compiled kernel's outputs (views into its arrays)."""
    s0, s1 = _SEG0, _SEG1
    return KinematicsResult(
        ee_pos=p[:, -1], ee_rot=link_rot[:, _TCP], ee_vel=ee_vel, ee_jacobian=ee_jac,
        ee_jdqd=ee_jdqd, seg_p0=p[:, s0], seg_p1=p[:, s1], seg_v0=v[:, s0],
        seg_v1=v[:, s1], seg_jac0=jac[:, s0], seg_jac1=jac[:, s1], seg_jdqd0=a[:, s0],
        seg_jdqd1=a[:, s1], link_pos=link_pos, link_rot=link_rot,
    )


_SEG0, _SEG1 = slice(0, N_SEGMENTS), slice(N_SEGMENTS, 2 * N_SEGMENTS)


def forward_kinematics(
    q: np.ndarray, qd: np.ndarray | None = None, geometry: RobotGeometry = DEFAULT_GEOMETRY,
    *, backend: str = "numba",
) -> KinematicsResult:
    """Kinematics of N robots at joint positions ``q`` and velocities ``qd`` (both (N, 8)).

    ``qd = None`` means zero velocity. ``backend``: "numba" (compiled, the default) or
    "numpy" (the reference). Raises ConfigurationError on a bad shape, NaN or an unknown
    backend.
    """
    q = _batch(q, "q")
    qd = np.zeros_like(q) if qd is None else _batch(qd, "qd")
    if qd.shape != q.shape:
        raise ConfigurationError(f"qd must have shape {q.shape} like q, got {qd.shape}")
    t = _tables(geometry)
    if backend == "numba" and _fk_kernel is not None:
        return kernel_result(*_fk_kernel(
            np.ascontiguousarray(q), np.ascontiguousarray(qd), *t.kernel_args))
    if backend not in BACKENDS:
        raise ConfigurationError(f"backend must be one of {BACKENDS}, got {backend!r}")
    n = q.shape[0]

    # Link frames in LINK_NAMES order. The base only translates, so anchor, carriage and
    # platform are world-aligned; arm link k: R_k = R_{k-1} joint_rot_k Rz(q_k) and
    # o_k = o_{k-1} + R_{k-1} joint_pos_k. Preallocated outputs keep the op count low.
    c, s = np.cos(q[:, 2:, None, None]), np.sin(q[:, 2:, None, None])
    local_rot = c * t.rot_cos + s * t.rot_sin + t.rot_fixed  # joint_rot_k Rz(q_k), (N, 6, 3, 3)
    link_rot = np.empty((n, N_LINKS, 3, 3))
    link_rot[:, :_ARM0] = np.eye(3)
    link_rot[:, _ARM0] = local_rot[:, 0]
    for k in range(1, N_ARM_JOINTS):
        np.matmul(link_rot[:, _ARM0 + k - 1], local_rot[:, k], out=link_rot[:, _ARM0 + k])
    np.matmul(link_rot[:, _TCP - 1], t.tool_rot, out=link_rot[:, _TCP])
    link_pos = np.zeros((n, N_LINKS, 3))
    link_pos[:, 1, 0] = q[:, 0]
    link_pos[:, _PLATFORM, :2] = q[:, :2]
    steps = np.empty((n, N_ARM_JOINTS + 1, 3))
    steps[:, 0] = link_pos[:, _PLATFORM] + t.joint_pos[0]
    steps[:, 1:] = np.einsum("nkab,kb->nka", link_rot[:, _ARM0:_TCP], t.child_pos)
    np.cumsum(steps, axis=1, out=link_pos[:, _ARM0:])

    # Velocity field of body b (0 = platform, 1..6 = arm links): v(p) = V_b + omega_b x p,
    # omega_b = sum_{k<=b} qd_k z_k, V_b = v_base + sum_{k<=b} qd_k m_k, m_k = o_k x z_k.
    # Its rate at qdd = 0 is the field a(p) = A_b + (S(alpha_b) + S(omega_b)^2) p with
    # alpha_b = sum qd_k omega_{k-1} x z_k and A_b = sum qd_k mdot_k + omega_b x V_b, where
    # mdot_k = V_{k-1} x z_k + omega_{k-1} x m_k (Jacobi identity). S(.) = cross matrix.
    z = link_rot[:, _ARM0:_TCP, :, 2]  # joint axes (N, 6, 3)
    s_z = _skew(z)
    moment = -np.einsum("nkab,nkb->nka", s_z, link_pos[:, _ARM0:_TCP])  # o_k x z_k
    qd_arm = qd[:, 2:, None]
    omega = np.zeros((n, N_ARM_JOINTS + 1, 3))
    np.cumsum(qd_arm * z, axis=1, out=omega[:, 1:])
    vel = np.zeros((n, N_ARM_JOINTS + 1, 3))
    np.cumsum(qd_arm * moment, axis=1, out=vel[:, 1:])
    vel[..., :2] += qd[:, None, :2]
    s_omega = _skew(omega)
    # One batched product: omega_{k-1} x z_k, omega_{k-1} x m_k and omega_b x V_b.
    rhs = np.zeros((n, N_ARM_JOINTS + 1, 3, 3))
    rhs[:, :-1, :, 0], rhs[:, :-1, :, 1], rhs[..., 2] = z, moment, vel
    prod = s_omega @ rhs
    m_dot = prod[:, :-1, :, 1] - np.einsum("nkab,nkb->nka", s_z, vel[:, :-1])
    alpha = np.zeros((n, N_ARM_JOINTS + 1, 3))
    np.cumsum(qd_arm * prod[:, :-1, :, 0], axis=1, out=alpha[:, 1:])
    acc = prod[..., 2].copy()
    acc[:, 1:] += np.cumsum(qd_arm * m_dot, axis=1)
    fields = np.empty((n, N_ARM_JOINTS + 1, 6, 4))  # [S(omega) V; S(alpha) + S(omega)^2 A]
    fields[..., :3, :3], fields[..., :3, 3] = s_omega, vel
    fields[..., 3:, :3], fields[..., 3:, 3] = _skew(alpha) + s_omega @ s_omega, acc

    # Tracked points (segment endpoints + TCP): position, velocity, Jdot qdot, Jacobian.
    p = (link_rot[:, t.point_link] @ t.point_local)[..., 0] + link_pos[:, t.point_link]
    f = fields[:, t.point_body]  # (N, P, 6, 4)
    va = (f[..., :3] @ p[..., None])[..., 0] + f[..., 3]
    v, a = va[..., :3], va[..., 3:]
    # Column k: z_k x (p - o_k) = S(z_k) p + m_k, masked where joint k does not move p.
    n_pts = p.shape[1]
    jac_rev = (s_z.reshape(n, 3 * N_ARM_JOINTS, 3) @ p.transpose(0, 2, 1))
    jac_rev = (jac_rev.reshape(n, N_ARM_JOINTS, 3, n_pts) + moment[..., None]) * t.point_mask
    jac = np.zeros((n, n_pts, 3, N_JOINTS))
    jac[:, :, 0, 0] = 1.0
    jac[:, :, 1, 1] = 1.0
    jac[..., 2:] = jac_rev.transpose(0, 3, 2, 1)

    # TCP: every arm joint moves it; the angular rows are the joint axes.
    ee_jac = np.zeros((n, 6, N_JOINTS))
    ee_jac[:, :3] = jac[:, -1]
    ee_jac[:, 3:, 2:] = z.transpose(0, 2, 1)
    s0, s1 = slice(0, N_SEGMENTS), slice(N_SEGMENTS, 2 * N_SEGMENTS)
    return KinematicsResult(
        ee_pos=p[:, -1], ee_rot=link_rot[:, _TCP],
        ee_vel=np.concatenate((v[:, -1], omega[:, -1]), axis=1), ee_jacobian=ee_jac,
        ee_jdqd=np.concatenate((a[:, -1], alpha[:, -1]), axis=1),
        seg_p0=p[:, s0], seg_p1=p[:, s1], seg_v0=v[:, s0], seg_v1=v[:, s1],
        seg_jac0=jac[:, s0], seg_jac1=jac[:, s1], seg_jdqd0=a[:, s0], seg_jdqd1=a[:, s1],
        link_pos=link_pos, link_rot=link_rot,
    )


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of rotation matrices (..., 3, 3)."""
    rot = np.asarray(rot, dtype=float)
    w = 0.5 * np.stack((rot[..., 2, 1] - rot[..., 1, 2], rot[..., 0, 2] - rot[..., 2, 0],
                        rot[..., 1, 0] - rot[..., 0, 1]), axis=-1)  # sin(angle) * axis
    sin = np.linalg.norm(w, axis=-1)
    cos = 0.5 * (np.trace(rot, axis1=-2, axis2=-1) - 1.0)
    angle = np.arctan2(sin, cos)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where((sin > 1e-12)[..., None], w * (angle / sin)[..., None], w)
    # Near pi the skew part vanishes: take the axis from the symmetric part, R + I = 2 a a^T,
    # using its largest column (sign is immaterial at pi).
    near_pi = (cos < 0) & (sin < 1e-6)
    if np.any(near_pi):
        sym = 0.5 * (rot[near_pi] + np.eye(3))
        col = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
        axis = np.take_along_axis(sym, col[:, None, None], axis=-1)[..., 0]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        out[near_pi] = axis * angle[near_pi][:, None]
    return out


def inverse_kinematics(
    target_pos: np.ndarray,
    target_rot: np.ndarray | None,
    q_init: np.ndarray,
    *,
    base_fixed: bool = True,
    geometry: RobotGeometry = DEFAULT_GEOMETRY,
    limits: RobotLimits = DEFAULT_LIMITS,
    tol: float = 1e-10,
    max_iter: int = 500,
    damping: float = 1e-2,
    max_step: float = 0.3,
) -> np.ndarray:
    """Joint positions (N, 8) putting the TCP at ``target_pos`` (N, 3), ``target_rot`` (N, 3, 3).

    Damped least squares on the geometric Jacobian from ``q_init`` (N, 8), with the
    orientation error as a world-frame rotation vector; ``target_rot = None`` solves
    for position only. The arm joints move, and the base joints too unless
    ``base_fixed``. Iterates stay within ``limits``; steps are capped at ``max_step``
    (rad or m). Converged when the position error (m) and the rotation error (rad)
    are below ``tol``. For setting initial configurations, not for control.

    Raises:
        ConfigurationError: bad shapes / NaN, or no convergence in ``max_iter`` steps.
    """
    q = _batch(q_init, "q_init").copy()
    n = q.shape[0]
    target_pos = _batch(target_pos, "target_pos", 3)
    if target_pos.shape[0] != n:
        raise ConfigurationError(f"target_pos must have shape ({n}, 3), got {target_pos.shape}")
    if target_rot is not None:
        target_rot = np.asarray(target_rot, dtype=float)
        if target_rot.shape != (n, 3, 3) or not np.all(np.isfinite(target_rot)):
            raise ConfigurationError(
                f"target_rot must be a finite array of shape ({n}, 3, 3), got {target_rot.shape}")
    cols = slice(2, N_JOINTS) if base_fixed else slice(0, N_JOINTS)
    rows = 3 if target_rot is None else 6
    q = np.clip(q, limits.q_min, limits.q_max)
    err = np.full(n, np.inf)
    for _ in range(max_iter):
        # the numpy reference: a setup-time solve, and the start poses stay bit for bit
        # those of the numpy code (the reproduction's numbers depend on them)
        kin = forward_kinematics(q, None, geometry, backend="numpy")
        e = target_pos - kin.ee_pos
        if target_rot is not None:
            e = np.concatenate((e, rotation_vector(target_rot @ kin.ee_rot.transpose(0, 2, 1))), 1)
        err = np.max(np.abs(e), axis=1)
        active = err > tol
        if not np.any(active):
            return q
        jac = kin.ee_jacobian[:, :rows, cols]
        jjt = jac @ jac.transpose(0, 2, 1) + damping**2 * np.eye(rows)
        dq = np.einsum("nji,nj->ni", jac, np.linalg.solve(jjt, e[..., None])[..., 0])
        scale = np.minimum(1.0, max_step / np.maximum(np.max(np.abs(dq), axis=1), 1e-300))
        q[:, cols] += (active * scale)[:, None] * dq
        q = np.clip(q, limits.q_min, limits.q_max)
    raise ConfigurationError(
        f"inverse_kinematics did not converge in {max_iter} iterations: max residual per "
        f"robot {np.array2string(err, precision=3)} (tol {tol}); target out of reach or "
        "q_init too far")
