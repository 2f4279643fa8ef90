"""The env's kinematic state of a control tick: FK, analytic pose, reference, CLIK.

``TickKinematics(trajectory, clik, rot_ref)(q, qd, c, c_dot)`` gives what
``forward_kinematics``, ``analytic_pose``, ``scaled_reference`` and ``Clik.__call__``
give one after the other (eq. 2, 7, 10), from one compiled call
(hri_envs.tick_state_kernel) and equal to them bit for bit. It returns None where those
calls would do something else than their compiled path (q or qd not finite: they raise
the error; a singular Jacobian: CLIK falls back to numpy), and the caller makes them.
"""

from __future__ import annotations

import math

import numpy as np

from hri_envs.clik import Clik, ClikTerms
from hri_envs.kinematics import (
    DEFAULT_GEOMETRY,
    KinematicsResult,
    RobotGeometry,
    _tables,
    kernel_result,
)
from hri_envs.robot import N_JOINTS
from hri_envs.task import AnalyticPose, NominalTrajectory

try:  # the compiled chain (numba is a runtime dependency; the separate calls otherwise)
    from hri_envs.tick_state_kernel import OK as _OK
    from hri_envs.tick_state_kernel import tick_state as _tick_state
except ImportError:  # pragma: no cover - numba missing
    _tick_state = None

__all__ = ["TickKinematics", "TickKinematicsResult"]

# (kin, pose, clik terms, |qd|_inf, max |error| over position / orientation entries)
TickKinematicsResult = tuple[KinematicsResult, AnalyticPose, ClikTerms, float, float, float]


class TickKinematics:
    """The compiled FK -> pose -> reference -> CLIK chain for one plan and CLIK law."""

    def __init__(self, trajectory: NominalTrajectory, clik: Clik, rot_ref: np.ndarray,
                 geometry: RobotGeometry = DEFAULT_GEOMETRY) -> None:
        self.trajectory, self.clik, self.rot_ref = trajectory, clik, rot_ref
        g = clik.gains
        # what the law reads on every call, by identity: a law given new gains, posture
        # or task Jacobian gets a new chain (matches)
        self._law = (g, clik.posture, clik.j_sigma, clik.j_sigma_inv)
        self._head = (*_tables(geometry).kernel_args, np.ascontiguousarray(rot_ref, dtype=float),
                      *trajectory.kernel_tables)
        self._shape = (clik.n_robots, N_JOINTS)
        self._tail = (clik.j_sigma, clik.j_sigma_inv, float(g.k_d), float(g.k_p),
                      float(g.k_null_d), float(g.k_null_p),
                      np.ascontiguousarray(clik.posture, dtype=float), clik._arm)

    def matches(self, trajectory: NominalTrajectory, clik: Clik, rot_ref: np.ndarray) -> bool:
        """Whether this chain computes for this plan, law and reference orientation."""
        law = self._law
        return trajectory is self.trajectory and clik is self.clik and rot_ref is self.rot_ref \
            and clik.gains is law[0] and clik.posture is law[1] and clik.j_sigma is law[2] \
            and clik.j_sigma_inv is law[3]

    def __call__(self, q: np.ndarray, qd: np.ndarray, c: float, c_dot: float
                 ) -> TickKinematicsResult | None:
        c, c_dot = float(c), float(c_dot)
        q = np.ascontiguousarray(q, dtype=float)
        qd = np.ascontiguousarray(qd, dtype=float)
        # the kernels index without bounds checks: other shapes (and a c or c_dot that
        # is not finite) go to the separate calls, which check them
        if _tick_state is None or q.shape != self._shape or qd.shape != self._shape \
                or not (math.isfinite(c) and math.isfinite(c_dot)):
            return None
        status, fk, pose, terms, speed, e_pos, e_rot = _tick_state(
            q, qd, *self._head, c, c_dot, c_dot**2, *self._tail)
        if status != _OK:
            return None
        return (kernel_result(*fk), AnalyticPose(*pose), ClikTerms(*terms), speed, e_pos,
                e_rot)
