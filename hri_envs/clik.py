"""Closed-loop inverse kinematics at the acceleration level (eq. 10).

    u = J^+ [ J_sigma^-1 (sigma_r'' + k_d e_dot + k_p e) - J_dot q_dot ] + delta_u

with e = sigma_r - sigma(x). Because sigma_r'' is affine in c_ddot (eq. 7), so is
u: ``u = a + b c_ddot + delta_u`` (the form the shield's QP uses, eq. 26).
J is block diagonal, so J^+ is the per-robot pseudo-inverse.

At the acceleration level J^+ leaves the self-motion undamped: the null-space
velocity integrates freely (spinning j1 against j6 over a long transport). The
drift term therefore also holds a null-space posture,

    a += (I - J^+ J) (-k_null_d qd - k_null_p (q - q_posture)),

on the arm joints only, which leaves the task untouched (J (I - J^+ J) = 0) and
lets the bases carry the formation; delta_u stays free for the policy.

The law runs compiled (hri_envs.clik_kernel; J^+ = J^T (J J^T)^-1 by Cholesky) unless
``backend="numpy"`` (the reference, J^+ by SVD) or the Jacobian is singular.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hri_envs.errors import ConfigurationError
from hri_envs.robot import N_JOINTS
from hri_envs.task import POSE_DIM, AnalyticPose, Reference
from shields.dict_init import dict_init

try:  # the compiled law (numba is a runtime dependency; numpy is the reference)
    from hri_envs.clik_kernel import clik_kernel as _clik_kernel
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _clik_kernel = None

N_BASE_JOINTS = 2  # x, y prismatic joints of the platform


@dataclass(frozen=True)
class ClikGains:
    """CLIK gains of eq. 10 (paper, Sec. VI: k_sigma_d = 20, k_sigma_p = 100) and the
    null-space posture gains (not in the paper; critically damped at 3 rad/s)."""

    k_d: float = 20.0
    k_p: float = 100.0
    k_null_d: float = 6.0
    k_null_p: float = 9.0

    def __post_init__(self) -> None:
        for name in ("k_d", "k_p", "k_null_d", "k_null_p"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ConfigurationError(f"ClikGains.{name} must be finite and >= 0, got {value}")

    def held_step_radius(self, dt: float) -> float:
        """Spectral radius of the CLIK error loop with qdd held over dt (task and posture).

        The error e obeys e'' = -k_d e' - k_p e in continuous time; with the
        acceleration held for one control period, (e, e') maps through
        [[1 - k_p dt^2 / 2, dt - k_d dt^2 / 2], [-k_p dt, 1 - k_d dt]]. The loop is
        stable iff the radius is below 1 (the paper's gains: 1.0 at 10 Hz, 0.85 at 50 Hz).
        """
        worst = 0.0
        for kp, kd in ((self.k_p, self.k_d), (self.k_null_p, self.k_null_d)):
            step = np.array([[1.0 - 0.5 * kp * dt * dt, dt - 0.5 * kd * dt * dt],
                             [-kp * dt, 1.0 - kd * dt]])
            worst = max(worst, float(np.max(np.abs(np.linalg.eigvals(step)))))
        return worst


@dict_init  # built every control tick (shields.dict_init)
@dataclass(frozen=True)
class ClikTerms:
    """One evaluation of eq. 10.

    Attributes:
        a, b: joint accelerations u = a + b c_ddot (for delta_u = 0), (N, 8).
        sigma: task variables, (N p,).
        error, error_dot: sigma_r - sigma and its rate, (N p,).
    """

    a: np.ndarray
    b: np.ndarray
    sigma: np.ndarray
    error: np.ndarray
    error_dot: np.ndarray


class Clik:
    """The CLIK law for N robots with task Jacobian ``j_sigma`` (invertible, eq. 38-39).

    ``posture`` (N, 8) is the null-space posture; its base entries are ignored.
    """

    def __init__(
        self, j_sigma: np.ndarray, posture: np.ndarray, gains: ClikGains = ClikGains()
    ) -> None:
        j_sigma = np.asarray(j_sigma, dtype=float)
        if j_sigma.ndim != 2 or j_sigma.shape[0] != j_sigma.shape[1]:
            raise ConfigurationError(f"j_sigma must be square, got shape {j_sigma.shape}")
        self.j_sigma = j_sigma
        self.j_sigma_inv = np.linalg.inv(j_sigma)
        self.gains = gains
        self.n_robots = j_sigma.shape[0] // POSE_DIM
        posture = np.asarray(posture, dtype=float)
        if posture.shape != (self.n_robots, N_JOINTS):
            raise ConfigurationError(
                f"posture must have shape ({self.n_robots}, {N_JOINTS}), got {posture.shape}"
            )
        self.posture = posture
        self._arm = np.r_[np.zeros(N_BASE_JOINTS), np.ones(N_JOINTS - N_BASE_JOINTS)]

    def __call__(
        self, pose: AnalyticPose, ref: Reference, q: np.ndarray, qd: np.ndarray,
        *, backend: str = "numba",
    ) -> ClikTerms:
        n = self.n_robots
        g = self.gains
        if backend not in ("numba", "numpy"):
            raise ConfigurationError(f"backend must be 'numba' or 'numpy', got {backend!r}")
        if backend == "numba" and _clik_kernel is not None:
            f = np.ascontiguousarray
            *out, ok = _clik_kernel(
                f(pose.x), f(pose.x_dot), f(pose.jacobian), f(pose.jdqd), f(q, dtype=float),
                f(qd, dtype=float), self.j_sigma, self.j_sigma_inv, f(ref.sigma),
                f(ref.velocity), f(ref.acc_drift), f(ref.acc_gain), float(g.k_d),
                float(g.k_p), float(g.k_null_d), float(g.k_null_p), self.posture, self._arm)
            if ok:
                return ClikTerms(*out)
        sigma = self.j_sigma @ pose.x.reshape(-1)
        error = ref.sigma - sigma
        error_dot = ref.velocity - self.j_sigma @ pose.x_dot.reshape(-1)
        xdd_drift = self.j_sigma_inv @ (ref.acc_drift + g.k_d * error_dot + g.k_p * error)
        xdd_gain = self.j_sigma_inv @ ref.acc_gain
        j_pinv = np.linalg.pinv(pose.jacobian)
        a = np.einsum("nij,nj->ni", j_pinv, xdd_drift.reshape(n, POSE_DIM) - pose.jdqd)
        projector = np.eye(N_JOINTS) - j_pinv @ pose.jacobian
        posture_acc = -self._arm * (g.k_null_d * qd + g.k_null_p * (q - self.posture))
        a = a + np.einsum("nij,nj->ni", projector, posture_acc)
        b = np.einsum("nij,nj->ni", j_pinv, xdd_gain.reshape(n, POSE_DIM))
        return ClikTerms(a, b, sigma, error, error_dot)
