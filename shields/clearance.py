"""Clearance between the robots' link capsules and the human's bone capsules.

The safety field F-bar (eq. 19) sums over all links and human points, so it can stay
above F-bar_min while one link touches the person (a human touching one robot while
the other two are far away). Contact needs a local measure: the clearance

    c = |P(s*) - Q(t*)| - r_l - r_b

between the axis of robot segment l (capsule radius r_l, enclosing its link's collision
geometry) and human bone b (capsule radius r_b), with (s*, t*) the closest points of
the two axes. It never exceeds the true surface distance, so c > 0 means no contact.

Pure numpy over every (robot, segment, bone) pair at once; segments whose radius is NaN
(their link is enclosed by another segment's capsule) are skipped. The rates are those
of the closest points with s*, t* held (the envelope theorem gives the exact first
derivative of c); the second derivative of the robots' share keeps only n . p_ddot,
dropping the curvature terms (|v_perp|^2 / d, >= 0 for a translating link): a lower
bound, so the barrier built on it never loosens near contact (docs/SHIELD.md, C.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shields.state import ShieldState

try:  # the compiled pairs of the shield tick (numba is a runtime dependency)
    from shields.tick_clearance import clearance_pairs as _clearance_pairs
    from shields.tick_layout import N_PRM, N_SO, P_C_HORIZON, PAIR_F, S_CLR_MIN
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _clearance_pairs = None

#: Floor on axis lengths and distances (m): shorter segments count as points.
GEOMETRY_EPS = 1e-9


@dataclass(frozen=True)
class Clearances:
    """Every capsule pair's clearance and the quantities the shield's rows need.

    Shapes: P pairs, flattened over (robot, used segment, bone); J joints.

    Attributes:
        robot, segment, bone: indices of each pair, (P,) int.
        clearance: c = axis distance - r_l - r_b, (P,) m.
        normal: unit vector from the bone's closest point to the robot's, (P, 3).
        s: the robot closest point's parameter on its segment, (P,).
        robot_rate: d c / dt from the robots' motion alone (human frozen), (P,) m/s.
        human_rate: d c / dt from the human's motion alone, (P,) m/s.
        robot_jacobian: n^T dp/dq of the robot's closest point, (P, J): its row of
            c_ddot over qdd (robot share).
        robot_drift: n^T (Jdot qdot) of the robot's closest point, (P,) m/s^2.
        robot_closing: largest speed at which an endpoint of the robot segment
            closes on the bone along the normal, >= 0, (P,) m/s.
        human_closing: the speed at which the human as a whole (the mean velocity of its
            points) closes on the robot's capsule along the normal, >= 0, (P,) m/s.
            Not a limb's: a swinging foot moves at twice the walking speed and back
            within a stride, so extrapolating it would stop robots for nothing.
        human_accel: the mean acceleration of the human's points along the normal,
            towards the robot positive, (P,) m/s^2 (see human_closure).
    """

    robot: np.ndarray
    segment: np.ndarray
    bone: np.ndarray
    clearance: np.ndarray
    normal: np.ndarray
    s: np.ndarray
    robot_rate: np.ndarray
    human_rate: np.ndarray
    robot_jacobian: np.ndarray
    robot_drift: np.ndarray
    robot_closing: np.ndarray
    human_closing: np.ndarray
    human_accel: np.ndarray

    @property
    def n_pairs(self) -> int:
        return int(self.clearance.shape[0])

    def minimum(self) -> float:
        """The smallest clearance (inf without pairs)."""
        return float(self.clearance.min(initial=np.inf))


def human_closure(speed: np.ndarray, accel: np.ndarray, horizon: float,
                  cap: float) -> np.ndarray:
    """How far the human closes on a capsule within ``horizon`` s (the approach test):
    from the closing speed ``speed`` (>= 0), the acceleration ``accel`` along the normal
    carried on until the speed reaches max(cap, speed), then that speed held:
    the integral of min(speed + max(accel, 0) t, max(cap, speed)) over [0, horizon]. With
    accel <= 0 or cap <= speed exactly speed * horizon, the velocity-only prediction.
    shields.tick_clearance.human_closure is the same sum, number for number."""
    top = np.maximum(cap, speed)
    room = top - speed
    lift = np.where((accel > 0.0) & (room > 0.0), accel, 1.0)
    t_top = room / lift  # when the speed reaches top
    with np.errstate(invalid="ignore"):
        extra = np.where(t_top >= horizon, 0.5 * lift * horizon * horizon,
                         room * (horizon - 0.5 * t_top))
    return speed * horizon + np.where((accel > 0.0) & (room > 0.0), extra, 0.0)


def accelerating(speed: float, accel: float, cap: float) -> str:
    """The clearance approach message's note of the human's acceleration, where
    human_closure counts it."""
    return f", accelerating {accel:.3g} m/s^2" if accel > 0.0 and cap > speed else ""


def closest_axis_points(
    p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (s, t) in [0, 1] of the closest points of segments p0-p1 and q0-q1.

    Broadcasts over leading axes (..., 3). The minimiser of |p(s) - q(t)|^2 on the
    unit square: the unconstrained one clamped, then t re-optimised for that s and s
    for that t (the standard clamping sequence, exact for the convex quadratic).
    """
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("...k,...k->...", d1, d1)
    e = np.einsum("...k,...k->...", d2, d2)
    b = np.einsum("...k,...k->...", d1, d2)
    c = np.einsum("...k,...k->...", d1, r)
    f = np.einsum("...k,...k->...", d2, r)
    a_ok, e_ok = a > GEOMETRY_EPS**2, e > GEOMETRY_EPS**2
    a_safe, e_safe = np.where(a_ok, a, 1.0), np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    parallel = denom <= 1e-12 * np.maximum(a * e, GEOMETRY_EPS**4)
    s = np.where(parallel, 0.0, (b * f - c * e) / np.where(parallel, 1.0, denom))
    s = np.where(a_ok, np.clip(s, 0.0, 1.0), 0.0)
    s = np.where(a_ok & ~e_ok, np.clip(-c / a_safe, 0.0, 1.0), s)  # q is a point
    t = np.where(e_ok, (b * s + f) / e_safe, 0.0)
    t_clamped = np.clip(t, 0.0, 1.0)
    s = np.where(a_ok & (t != t_clamped), np.clip((b * t_clamped - c) / a_safe, 0.0, 1.0), s)
    return s, t_clamped


def clearances(state: ShieldState) -> Clearances | None:
    """The clearances of every (robot segment, human bone) pair of ``state``.

    None when the state carries no capsules or no human.
    """
    if not state.has_bodies or state.human_p.shape[0] == 0:
        return None
    used = np.flatnonzero(~np.isnan(np.asarray(state.seg_radius, dtype=float)))
    bones = np.asarray(state.human_bones)
    if used.size == 0 or bones.shape[0] == 0:
        return None
    n = state.q.shape[0]
    n_l, n_b = used.size, bones.shape[0]
    # (N, L_used, 1, 3) against (1, 1, n_b, 3)
    p0, p1 = state.seg_p0[:, used, None], state.seg_p1[:, used, None]
    v0, v1 = state.seg_v0[:, used, None], state.seg_v1[:, used, None]
    hp, hv = state.human_p, state.human_v
    q0, q1 = hp[bones[:, 0]][None, None], hp[bones[:, 1]][None, None]
    u0, u1 = hv[bones[:, 0]][None, None], hv[bones[:, 1]][None, None]
    s, t = closest_axis_points(p0, p1, q0, q1)
    s3, t3 = s[..., None], t[..., None]
    gap = (p0 + s3 * (p1 - p0)) - (q0 + t3 * (q1 - q0))
    dist = np.linalg.norm(gap, axis=-1)
    normal = gap / np.maximum(dist, GEOMETRY_EPS)[..., None]
    radius = np.asarray(state.seg_radius, dtype=float)[used][None, :, None] + np.asarray(
        state.bone_radius, dtype=float)[None, None, :]
    v_robot = v0 + s3 * (v1 - v0)
    v_human = u0 + t3 * (u1 - u0)
    robot_rate = np.einsum("nlbk,nlbk->nlb", normal, v_robot)
    human_rate = -np.einsum("nlbk,nlbk->nlb", normal, v_human)
    # closing speeds of the endpoints (a rotating link's closest point can move)
    robot_closing = np.maximum(0.0, -np.minimum(
        np.einsum("nlbk,nlk->nlb", normal, state.seg_v0[:, used]),
        np.einsum("nlbk,nlk->nlb", normal, state.seg_v1[:, used])))
    human_closing = np.maximum(0.0, np.einsum("nlbk,k->nlb", normal, hv.mean(axis=0)))
    human_accel = np.einsum("nlbk,k->nlb", normal,
                            np.asarray(state.human_a, dtype=float).mean(axis=0))
    # n^T (J(s) qdd + Jdot qdot(s)), J(s) = (1 - s) J0 + s J1, robot of the pair only
    jac = ((1.0 - s3)[..., None] * state.seg_jac0[:, used, None]
           + s3[..., None] * state.seg_jac1[:, used, None])          # (N, L, n_b, 3, J)
    jdqd = ((1.0 - s3) * state.seg_jdqd0[:, used, None] + s3 * state.seg_jdqd1[:, used, None])
    robot_jacobian = np.einsum("nlbk,nlbkj->nlbj", normal, jac)
    robot_drift = np.einsum("nlbk,nlbk->nlb", normal, jdqd)
    grid = np.meshgrid(np.arange(n), used, np.arange(n_b), indexing="ij")
    flat = n * n_l * n_b
    return Clearances(
        robot=grid[0].ravel(), segment=grid[1].ravel(), bone=grid[2].ravel(),
        clearance=(dist - radius).ravel(), normal=normal.reshape(flat, 3),
        s=s.ravel(), robot_rate=robot_rate.ravel(), human_rate=human_rate.ravel(),
        robot_jacobian=robot_jacobian.reshape(flat, -1), robot_drift=robot_drift.ravel(),
        robot_closing=robot_closing.ravel(), human_closing=human_closing.ravel(),
        human_accel=human_accel.ravel(),
    )


# The compiled pair pass with an infinite row horizon computes every pair exactly.
if _clearance_pairs is not None:
    _ALL_PAIRS = np.zeros(N_PRM)
    _ALL_PAIRS[P_C_HORIZON] = np.inf


def min_clearance(state: ShieldState, *, backend: str = "numba") -> float:
    """``clearances(state).minimum()`` (inf without capsules, a human or pairs).

    ``backend="numba"`` runs the shield tick's compiled pairs (shields.tick_clearance,
    the same closest-point sequence: equal to rounding), ``"numpy"`` the reference.
    """
    if backend != "numba" or _clearance_pairs is None:
        clr = clearances(state)
        return math.inf if clr is None else clr.minimum()
    if not state.has_bodies or state.human_p.shape[0] == 0:
        return math.inf
    radius = np.asarray(state.seg_radius, dtype=float)
    used = np.flatnonzero(~np.isnan(radius))
    bones = np.ascontiguousarray(state.human_bones, dtype=np.int64)
    if used.size == 0 or bones.shape[0] == 0:
        return math.inf
    n_pairs = state.q.shape[0] * used.size * bones.shape[0]
    so = np.zeros(N_SO)
    _clearance_pairs(state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1,
                     state.human_p, state.human_v, state.human_a, used, bones, radius[used],
                     np.asarray(state.bone_radius, dtype=float), 0.0, 0.0, _ALL_PAIRS,
                     np.empty((n_pairs, PAIR_F)), np.empty((n_pairs, 3), dtype=np.int64), so)
    return float(so[S_CLR_MIN])
