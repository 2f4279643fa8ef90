"""The one interface between an environment and the shield.

An environment that can build a :class:`ShieldState` every control tick can be
shielded; the shield imports nothing from the simulator. Shapes use
N robots, J joints per robot (8 here), L link segments per robot and n_o
human points. Units are SI (m, rad, s, N, N m).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from shields.dict_init import dict_init
from shields.errors import ShieldConfigError


@dict_init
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
        frozen_field, lower_field: optionally, beside ``field``, the field of these
            arrays with the human frozen (human_v = human_a = 0), gated and ungated
            (``gated=False``, docs/SHIELD.md C.1), from the same
            ``shields.field.evaluate_fields`` pass as ``field`` (it shares their
            geometry, and each result equals a call of its own bit for bit); ``None``
            makes the shield evaluate them.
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
    frozen_field: Any = None
    lower_field: Any = None

    @property
    def n_robots(self) -> int:
        return int(self.q.shape[0])

    @property
    def n_joints(self) -> int:
        return int(self.q.shape[1])

    def validate(self) -> ShieldState:
        """Check shapes and finiteness; raise ShieldConfigError naming the field.

        The common case costs one shape pass and one finiteness reduction over every
        array (:meth:`checked_shapes`, :func:`_all_finite`); the per-field checks, and
        their messages, run only when that fails.
        """
        if self.checked_shapes() is None or not _all_finite(self._arrays()):
            self._validate_fields()
        return self

    def checked_shapes(self) -> tuple[int, int, int, int] | None:
        """(N, J, L, n_o) when every array field has its shape, the scalars are finite
        numbers and the body fields are valid; None when the per-field checks must decide
        (:meth:`validate`). Neither the arrays' finiteness nor their dtype is checked."""
        try:
            n, j = self.q.shape
            _, n_seg, _ = self.seg_p0.shape
            n_o, _ = self.human_p.shape
            shapes = tuple([a.shape for a in self._arrays()])
        except (AttributeError, ValueError):  # a non-array field, or a wrong ndim
            return None
        if shapes != _expected_shapes(n, j, n_seg, n_o):
            return None
        for x in (self.c, self.c_dot, self.field_min, self.dt, self.c_ddot_max, self.m_h,
                  self.f_min):
            if not (type(x) is float or isinstance(x, float | int) and not isinstance(
                    x, bool)) or not math.isfinite(x):
                return None
        if not self._bodies_valid(n_seg, n_o):
            return None
        return n, j, n_seg, n_o

    def _arrays(self) -> tuple:
        return (self.q, self.qd, self.clik_a, self.clik_b, self.task_jacobian, self.seg_p0,
                self.seg_p1, self.seg_v0, self.seg_v1, self.seg_jac0, self.seg_jac1,
                self.seg_jdqd0, self.seg_jdqd1, self.human_p, self.human_v, self.human_a,
                self.mass_matrix, self.bias, self.q_min, self.q_max, self.qd_max,
                self.tau_max, self.delta_u_max)

    def _bodies_valid(self, n_seg: int, n_o: int) -> bool:
        """Whether the body fields pass _validate_bodies (the last answer is kept, with
        a copy of what it was given for)."""
        bodies = (self.seg_radius, self.human_bones, self.bone_radius)
        if bodies[0] is None and bodies[1] is None and bodies[2] is None:
            return True
        if not (type(bodies[0]) is np.ndarray and type(bodies[1]) is np.ndarray
                and type(bodies[2]) is np.ndarray):
            return False
        key = (n_seg, n_o, bodies[1].dtype, bodies[0].shape, bodies[1].shape,
               bodies[2].shape)
        content = b"".join([b.tobytes() for b in bodies])
        last = _BODY_CHECK[0]
        if last is not None and last[0] == key and last[1] == content:
            return last[2]
        try:
            self._validate_bodies(n_seg, n_o)
            ok = True
        except ShieldConfigError:
            ok = False
        _BODY_CHECK[0] = (key, content, ok)
        return ok

    def _validate_fields(self) -> None:
        """The per-field checks of :meth:`validate`, each with its own message."""
        if self.q.ndim != 2:
            raise ShieldConfigError(f"ShieldState.q must have shape (N, J), got {self.q.shape}")
        n, j = self.q.shape
        if self.seg_p0.ndim != 3:
            raise ShieldConfigError(
                f"ShieldState.seg_p0 must have shape (N, L, 3), got {self.seg_p0.shape}"
            )
        n_seg = self.seg_p0.shape[1]
        n_o = self.human_p.shape[0] if self.human_p.ndim == 2 else -1
        expected = dict(zip(_ARRAY_FIELDS, _expected_shapes(n, j, n_seg, n_o), strict=True))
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
            elif f.name in _FIELD_FIELDS:
                continue
            elif not np.isfinite(value):
                raise ShieldConfigError(f"ShieldState.{f.name} is not finite: {value}")
        self._validate_bodies(n_seg, n_o)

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
_FIELD_FIELDS = ("field", "frozen_field", "lower_field")
_ARRAY_FIELDS = (
    "q", "qd", "clik_a", "clik_b", "task_jacobian", "seg_p0", "seg_p1", "seg_v0", "seg_v1",
    "seg_jac0", "seg_jac1", "seg_jdqd0", "seg_jdqd1", "human_p", "human_v", "human_a",
    "mass_matrix", "bias", "q_min", "q_max", "qd_max", "tau_max", "delta_u_max",
)
_BODY_CHECK: list = [None]  # (shapes, content, valid) of the last body fields checked


@functools.lru_cache(maxsize=32)
def _expected_shapes(n: int, j: int, n_seg: int, n_o: int) -> tuple[tuple[int, ...], ...]:
    """The shape of every array field, in _ARRAY_FIELDS order."""
    nj, seg, hum = (n, j), (n, n_seg, 3), (n_o, 3)
    return (nj, nj, nj, nj, (n, 6, j), seg, seg, seg, seg, (n, n_seg, 3, j),
            (n, n_seg, 3, j), seg, seg, hum, hum, hum, (n, j, j), nj,
            (j,), (j,), (j,), (j,), (j,))


def _all_finite(arrays: tuple) -> bool:
    """Whether every element of every array is finite: one compiled pass (numba), else
    numpy over the arrays laid end to end (also for a dtype the kernel does not take)."""
    if _finite_kernel is not None:
        try:
            return bool(_finite_kernel(arrays))
        except Exception:  # noqa: BLE001 - e.g. an object array: numpy decides (or raises)
            pass
    return bool(np.isfinite(np.concatenate([np.ravel(a) for a in arrays])).all())


try:
    from shields.tick_checks import all_finite as _finite_kernel
except ImportError:  # pragma: no cover - numba missing: numpy
    _finite_kernel = None


@dict_init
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
