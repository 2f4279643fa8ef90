"""The cooperative transport task: task function, nominal trajectory, time scaling.

* ``sigma = J_sigma x`` (eqs. 6, 38, 39): the centroid pose of the N end
  effectors and their relative poses ``[x_N - x_{N-1}; ...; x_2 - x_1]``.
* ``x_i = [p_i; phi_i]`` with ``phi_i`` the ZYX Euler angles of
  ``R_ref_i^T R_i``: ``R_ref_i`` is robot i's grasp orientation, so phi stays
  near 0, far from the Euler singularity at pitch = +-pi/2.
* The nominal trajectory ``sigma_n(t)`` is a chain of rest-to-rest quintic
  moves of the load centroid (C2, zero velocity and acceleration at every
  station) with the grasp offsets held constant.
* Time scaling (eq. 7): ``sigma_r = sigma_n(c)``,
  ``sigma_r' = sigma_n'(c) c_dot``, ``sigma_r'' = sigma_n''(c) c_dot^2 + sigma_n'(c) c_ddot``.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hri_envs.errors import ConfigurationError
from shields.dict_init import dict_init

try:  # the compiled pose (numba is a runtime dependency; numpy is the reference)
    from hri_envs.clik_kernel import pose_kernel as _pose_kernel
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _pose_kernel = None

POSE_DIM = 6
# Quintic rest-to-rest profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and its derivatives.


def task_jacobian(n_robots: int) -> np.ndarray:
    """J_sigma (eq. 38, 39), shape (N p, N p): centroid rows, then relative rows."""
    p = POSE_DIM
    absolute = np.kron(np.ones((1, n_robots)) / n_robots, np.eye(p))
    relative = np.zeros(((n_robots - 1) * p, n_robots * p))
    for k in range(n_robots - 1):
        # Row block k is x_{N-k} - x_{N-k-1} (eq. 39 lists the last pair first).
        hi = n_robots - 1 - k
        relative[k * p:(k + 1) * p, hi * p:(hi + 1) * p] = np.eye(p)
        relative[k * p:(k + 1) * p, (hi - 1) * p:hi * p] = -np.eye(p)
    return np.vstack([absolute, relative])


def euler_zyx(rot: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (yaw, pitch, roll) of rotation matrices (..., 3, 3)."""
    yaw = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    pitch = -np.arcsin(np.clip(rot[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
    return np.stack([yaw, pitch, roll], axis=-1)


def euler_rate_map(phi: np.ndarray) -> np.ndarray:
    """T(phi) with omega = T(phi) phi_dot for ZYX angles, (..., 3, 3)."""
    a, b = phi[..., 0], phi[..., 1]
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    zero, one = np.zeros_like(a), np.ones_like(a)
    return np.stack(
        [
            np.stack([zero, -sa, ca * cb], axis=-1),
            np.stack([zero, ca, sa * cb], axis=-1),
            np.stack([one, zero, -sb], axis=-1),
        ],
        axis=-2,
    )


def euler_rate_map_dot(phi: np.ndarray, phi_dot: np.ndarray) -> np.ndarray:
    """dT/dt for ZYX angles, (..., 3, 3)."""
    a, b = phi[..., 0], phi[..., 1]
    ad, bd = phi_dot[..., 0], phi_dot[..., 1]
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    zero = np.zeros_like(a)
    return np.stack(
        [
            np.stack([zero, -ca * ad, -sa * cb * ad - ca * sb * bd], axis=-1),
            np.stack([zero, -sa * ad, ca * cb * ad - sa * sb * bd], axis=-1),
            np.stack([zero, zero, -cb * bd], axis=-1),
        ],
        axis=-2,
    )


@dict_init  # built every control tick (shields.dict_init)
@dataclass(frozen=True)
class AnalyticPose:
    """End-effector poses in the task's minimal coordinates, per robot.

    Attributes:
        x: poses [p; phi], (N, 6).
        x_dot: their rates, (N, 6).
        jacobian: analytic Jacobians J_A, (N, 6, 8).
        jdqd: J_A-dot q-dot, (N, 6).
    """

    x: np.ndarray
    x_dot: np.ndarray
    jacobian: np.ndarray
    jdqd: np.ndarray


def analytic_pose(
    ee_pos: np.ndarray,
    ee_rot: np.ndarray,
    ee_jacobian: np.ndarray,
    ee_jdqd: np.ndarray,
    qd: np.ndarray,
    rot_ref: np.ndarray,
    *,
    backend: str = "numba",
) -> AnalyticPose:
    """Map geometric EE kinematics to x = [p; phi] (the analytic Jacobian, eq. 2).

    phi_dot = T^-1 R_ref^T omega and phi_ddot = T^-1 (R_ref^T omega_dot - T_dot phi_dot).
    ``backend="numba"`` (the default) runs hri_envs.clik_kernel.pose_kernel, "numpy" the
    array code below (the reference).
    """
    if backend == "numba" and _pose_kernel is not None:
        args = (np.ascontiguousarray(a, dtype=float)
                for a in (ee_pos, ee_rot, ee_jacobian, ee_jdqd, qd, rot_ref))
        return AnalyticPose(*_pose_kernel(*args))
    if backend not in ("numba", "numpy"):
        raise ConfigurationError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    rel = np.einsum("nji,njk->nik", rot_ref, ee_rot)
    phi = euler_zyx(rel)
    t_inv = np.linalg.inv(euler_rate_map(phi))
    to_phi = t_inv @ np.swapaxes(rot_ref, -1, -2)
    jac = np.concatenate([ee_jacobian[:, :3], to_phi @ ee_jacobian[:, 3:]], axis=1)
    x_dot = np.einsum("nij,nj->ni", jac, qd)
    t_dot = euler_rate_map_dot(phi, x_dot[:, 3:])
    ang = np.einsum("nij,nj->ni", to_phi, ee_jdqd[:, 3:]) - np.einsum(
        "nij,njk,nk->ni", t_inv, t_dot, x_dot[:, 3:]
    )
    jdqd = np.concatenate([ee_jdqd[:, :3], ang], axis=1)
    return AnalyticPose(np.concatenate([ee_pos, phi], axis=1), x_dot, jac, jdqd)


@dataclass(frozen=True)
class Move:
    """One leg of the nominal plan: the load centroid goes to ``target`` in ``duration`` s,
    then rests ``rest`` s. ``carrying`` says whether the load is held on the way."""

    target: tuple[float, float, float]
    duration: float
    rest: float
    carrying: bool
    label: str = ""


class NominalTrajectory:
    """sigma_n(t) for t in [0, T]: rest-to-rest quintic moves of the centroid (C2).

    Args:
        sigma_start: sigma at t = 0, (N p,): the centroid pose and the grasp offsets.
        moves: the legs of the plan; the first leg starts after ``initial_rest`` s.
    """

    def __init__(
        self, sigma_start: np.ndarray, moves: Sequence[Move], *, initial_rest: float = 0.0
    ) -> None:
        sigma_start = np.asarray(sigma_start, dtype=float)
        if sigma_start.ndim != 1 or sigma_start.size % POSE_DIM:
            raise ConfigurationError(
                f"sigma_start must be a flat vector of length N*{POSE_DIM}, "
                f"got shape {sigma_start.shape}"
            )
        if not np.all(np.isfinite(sigma_start)):
            raise ConfigurationError("sigma_start contains NaN or inf")
        if initial_rest < 0:
            raise ConfigurationError(f"initial_rest must be >= 0, got {initial_rest}")
        if not moves:
            raise ConfigurationError("the plan needs at least one move")
        self.sigma_start = sigma_start
        self.moves = tuple(moves)
        starts, ends, origins, targets = [], [], [], []
        t, here = float(initial_rest), sigma_start[:3].copy()
        for k, move in enumerate(self.moves):
            if move.duration <= 0 or move.rest < 0:
                raise ConfigurationError(
                    f"move {k} ({move.label!r}) needs duration > 0 and rest >= 0, "
                    f"got {move.duration}, {move.rest}"
                )
            target = np.asarray(move.target, dtype=float)
            starts.append(t)
            ends.append(t + move.duration)
            origins.append(here)
            targets.append(target)
            t += move.duration + move.rest
            here = target
        self._start = np.array(starts)
        self._end = np.array(ends)
        self._start_list, self._end_list = list(map(float, starts)), list(map(float, ends))
        self._origin = np.array(origins)
        self._delta = np.array(targets) - self._origin
        self.duration = t
        # the legs as hri_envs.tick_state_kernel takes them; dur**2 by Python's pow, as
        # centroid() computes it (numba's would not repeat it to the last bit)
        durations = [end - start for start, end in zip(self._start_list, self._end_list)]
        self.kernel_tables = tuple(np.ascontiguousarray(a, dtype=float) for a in (
            self._start, durations, [d**2 for d in durations], self._origin, self._delta,
            self.sigma_start))

    def leg_at(self, t: float) -> int:
        """Index of the move under way or last finished at time t (-1 before the first)."""
        return bisect_right(self._start_list, float(t)) - 1

    def carrying(self, t: float) -> bool:
        k = self.leg_at(t)
        return k >= 0 and self.moves[k].carrying and t <= self._end[k]

    def centroid(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centroid position, velocity and acceleration at nominal time t."""
        k = self.leg_at(t)
        if k < 0:
            zero = np.zeros(3)
            return self.sigma_start[:3].copy(), zero, zero.copy()
        start, end = self._start_list[k], self._end_list[k]
        dur = end - start
        tau = min(max((t - start) / dur, 0.0), 1.0)
        # the quintic 10 tau^3 - 15 tau^4 + 6 tau^5 and its derivatives, in plain floats
        # (a dozen numpy calls on 0-d arrays cost more than the arithmetic)
        t2 = tau * tau
        t3 = t2 * tau
        s = t3 * (10.0 + tau * (-15.0 + 6.0 * tau))
        ds = t2 * (30.0 + tau * (-60.0 + 30.0 * tau)) / dur
        dds = tau * (60.0 + tau * (-180.0 + 120.0 * tau)) / dur**2
        if tau >= 1.0:
            ds = dds = 0.0
        d = self._delta[k]
        return self._origin[k] + s * d, ds * d, dds * d

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """sigma_n(t), sigma_n'(t), sigma_n''(t), each (N p,)."""
        pos, vel, acc = self.centroid(t)
        sigma = self.sigma_start.copy()
        d_sigma = np.zeros(sigma.shape)
        dd_sigma = np.zeros(sigma.shape)
        sigma[:3], d_sigma[:3], dd_sigma[:3] = pos, vel, acc
        return sigma, d_sigma, dd_sigma


@dict_init  # built every control tick (shields.dict_init)
@dataclass(frozen=True)
class Reference:
    """sigma_r and its first two derivatives (eq. 7), split in the c_ddot-affine form:
    sigma_r'' = acc_drift + acc_gain * c_ddot."""

    sigma: np.ndarray
    velocity: np.ndarray
    acc_drift: np.ndarray
    acc_gain: np.ndarray


def scaled_reference(trajectory: NominalTrajectory, c: float, c_dot: float) -> Reference:
    """The time-scaled reference of eq. 7 at scaling state (c, c_dot)."""
    sigma, d_sigma, dd_sigma = trajectory(c)
    return Reference(sigma, d_sigma * c_dot, dd_sigma * c_dot**2, d_sigma)
