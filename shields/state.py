"""The one interface between an environment and the shield.

An environment that can build a :class:`ShieldState` every control tick can be
shielded; the shield imports nothing from the simulator. Shapes use
N robots, J joints per robot (8 here), L link segments per robot and n_o
human points. Units are SI (m, rad, s, N, N m).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from shields.errors import ShieldConfigError


@dataclass(frozen=True)
class ShieldState:
    """Everything the CBF shield needs at one control tick.

    Joint acceleration model (eq. 10 with the reference of eq. 7)::

        qdd = clik_a + clik_b * c_ddot + delta_u       (N, J)

    Attributes:
        q, qd: joint positions and velocities, (N, J).
        c, c_dot: time-scaling state (eq. 7), nominal seconds and its rate.
        clik_a, clik_b: CLIK drift and c_ddot gain, (N, J).
        task_jacobian: per-robot task Jacobian (N, 6, J); delta_u must lie in
            its null space (eq. 36).
        seg_p0, seg_p1: segment endpoints (N, L, 3).
        seg_v0, seg_v1: their velocities (N, L, 3).
        seg_jac0, seg_jac1: positional Jacobians of the endpoints (N, L, 3, J).
        seg_jdqd0, seg_jdqd1: Jdot*qdot of the endpoints (N, L, 3).
        human_p, human_v, human_a: human points (n_o, 3).
        mass_matrix: M(q) per robot (N, J, J).
        bias: h(q, qd) = C qd + F qd + g per robot (N, J).
        q_min, q_max, qd_max, tau_max: joint limits (J,), |qd| <= qd_max,
            |tau| <= tau_max.
        field_min: F-bar_min of eq. 31.
        dt: control period in s.
        c_ddot_max: action bound |c_ddot| <= c_ddot_max.
        delta_u_max: action bound |delta_u| <= delta_u_max, (J,).
        m_h, f_min: safety-field parameters (eq. 15).
        field: optionally, the env's own ``shields.field.evaluate_field`` result for
            exactly these arrays, so the shield does not compute it twice; ``None``
            makes the shield evaluate it.
        seg_radius: radius of a capsule around each segment that encloses its link's
            collision geometry, (L,) in m; NaN for a segment that takes no part in the
            clearance (its link is enclosed by another segment's capsule). ``None``
            turns the clearance barrier off (an env without body geometry).
        human_bones: the human's bones as pairs of point indices, (n_b, 2) int.
        bone_radius: radius of each bone's capsule, (n_b,) in m.
    """

    q: np.ndarray
    qd: np.ndarray
    c: float
    c_dot: float
    clik_a: np.ndarray
    clik_b: np.ndarray
    task_jacobian: np.ndarray
    seg_p0: np.ndarray
    seg_p1: np.ndarray
    seg_v0: np.ndarray
    seg_v1: np.ndarray
    seg_jac0: np.ndarray
    seg_jac1: np.ndarray
    seg_jdqd0: np.ndarray
    seg_jdqd1: np.ndarray
    human_p: np.ndarray
    human_v: np.ndarray
    human_a: np.ndarray
    mass_matrix: np.ndarray
    bias: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    tau_max: np.ndarray
    field_min: float
    dt: float
    c_ddot_max: float
    delta_u_max: np.ndarray
    m_h: float = 0.1
    f_min: float = 0.1
    field: Any = None
    seg_radius: np.ndarray | None = None
    human_bones: np.ndarray | None = None
    bone_radius: np.ndarray | None = None

    @property
    def n_robots(self) -> int:
        return int(self.q.shape[0])

    @property
    def n_joints(self) -> int:
        return int(self.q.shape[1])

    def validate(self) -> ShieldState:
        """Check shapes and finiteness; raise ShieldConfigError naming the field."""
        if self.q.ndim != 2:
            raise ShieldConfigError(f"ShieldState.q must have shape (N, J), got {self.q.shape}")
        n, j = self.q.shape
        if self.seg_p0.ndim != 3:
            raise ShieldConfigError(
                f"ShieldState.seg_p0 must have shape (N, L, 3), got {self.seg_p0.shape}"
            )
        n_seg = self.seg_p0.shape[1]
        n_o = self.human_p.shape[0] if self.human_p.ndim == 2 else -1
        expected = {
            "q": (n, j), "qd": (n, j), "clik_a": (n, j), "clik_b": (n, j),
            "task_jacobian": (n, 6, j),
            "seg_p0": (n, n_seg, 3), "seg_p1": (n, n_seg, 3),
            "seg_v0": (n, n_seg, 3), "seg_v1": (n, n_seg, 3),
            "seg_jac0": (n, n_seg, 3, j), "seg_jac1": (n, n_seg, 3, j),
            "seg_jdqd0": (n, n_seg, 3), "seg_jdqd1": (n, n_seg, 3),
            "human_p": (n_o, 3), "human_v": (n_o, 3), "human_a": (n_o, 3),
            "mass_matrix": (n, j, j), "bias": (n, j),
            "q_min": (j,), "q_max": (j,), "qd_max": (j,), "tau_max": (j,),
            "delta_u_max": (j,),
        }
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _BODY_FIELDS:
                continue
            if f.name in expected:
                arr = np.asarray(value)
                if arr.shape != expected[f.name]:
                    raise ShieldConfigError(
                        f"ShieldState.{f.name} must have shape {expected[f.name]}, "
                        f"got {arr.shape}"
                    )
                if not np.isfinite(arr).all():
                    raise ShieldConfigError(f"ShieldState.{f.name} contains NaN or inf")
            elif f.name == "field":
                continue
            elif not np.isfinite(value):
                raise ShieldConfigError(f"ShieldState.{f.name} is not finite: {value}")
        self._validate_bodies(n_seg, n_o)
        return self

    @property
    def has_bodies(self) -> bool:
        """Whether the state carries the capsules of the clearance barrier."""
        return self.seg_radius is not None and self.human_bones is not None

    def _validate_bodies(self, n_seg: int, n_o: int) -> None:
        given = [getattr(self, name) is not None for name in _BODY_FIELDS]
        if any(given) and not all(given):
            raise ShieldConfigError(
                f"ShieldState needs all of {_BODY_FIELDS} or none of them"
            )
        if not all(given):
            return
        r = np.asarray(self.seg_radius, dtype=float)
        if r.shape != (n_seg,) or np.isinf(r).any() or np.any(r[~np.isnan(r)] < 0):
            raise ShieldConfigError(
                f"ShieldState.seg_radius must hold ({n_seg},) radii >= 0 (NaN: unused), "
                f"got {r.shape}"
            )
        bones = np.asarray(self.human_bones)
        if bones.ndim != 2 or bones.shape[1] != 2 or bones.dtype.kind not in "iu" or (
                bones.size and (bones.min() < 0 or bones.max() >= n_o)):
            raise ShieldConfigError(
                f"ShieldState.human_bones must be (n_b, 2) indices below n_o = {n_o}, "
                f"got {bones.shape} {bones.dtype}"
            )
        radius = np.asarray(self.bone_radius, dtype=float)
        if radius.shape != (bones.shape[0],) or not np.all(np.isfinite(radius)) or np.any(
                radius < 0):
            raise ShieldConfigError(
                f"ShieldState.bone_radius must hold ({bones.shape[0]},) finite radii >= 0, "
                f"got {radius.shape}"
            )


_BODY_FIELDS = ("seg_radius", "human_bones", "bone_radius")


@dataclass(frozen=True)
class ControlCommand:
    """What a control filter returns for one tick: the env applies
    ``qdd = clik_a + clik_b * c_ddot + delta_u``.

    Attributes:
        c_ddot: time-scaling acceleration (s/s^2).
        delta_u: joint acceleration added to the CLIK law, (N, J). In the QP it lies in
            the null space of the task Jacobians (eq. 36); during a protective stop it
            cancels the CLIK terms (``delta_u = qdd_brake - clik_a - clik_b c_ddot``), so
            it is neither in the null space nor in the action box.
        protective_stop: the shield is braking or holding the robots (ISO 10218 stop
            category 2), not applying a QP solution.
        unavoidable: the protective stop was engaged on the first tick the shield's
            conditions could not be met, after a tick that met them all: from then on
            the robots do what the braking oracle of DESIGN.md 5 does, so a robot-caused
            violation of such a tick is counted as unavoidable.
        onset: the first tick of such a stop (informational).
    """

    c_ddot: float
    delta_u: np.ndarray
    protective_stop: bool = False
    unavoidable: bool = False
    onset: bool = False
