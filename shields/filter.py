"""The safety filter: (ShieldState, policy action) -> (filtered action, ShieldReport).

One call per control tick: field and its affine rate form (eq. 25), the CBF
rows (31)-(36), the reduced QP (30), an independent check of the solver's
candidate and, if the check fails, the protective stop. The unfiltered
action is never passed through.

A policy ``delta_u`` outside the null space of the task Jacobians is
projected onto it (eq. 36 by construction): the filtered ``delta_u`` never
disturbs the cooperative task, and the removed part counts in ``correction``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal, Protocol

import numpy as np

from shields.cbf import CBFParams, build_hard_rows, null_space_basis, safety_row
from shields.errors import ShieldConfigError
from shields.qp import (
    QpsolversSolve,
    ShieldQP,
    SolveFn,
    active_rows,
    build_qp,
    cost_matrix,
    hard_residual,
    protective_stop,
)
from shields.state import ShieldState

Status = Literal["optimal", "relaxed", "fallback"]
STATUSES: tuple[Status, ...] = ("optimal", "relaxed", "fallback")


class FieldLike(Protocol):
    """What the filter reads from a field evaluation (``shields.field.FieldEvaluation``).

    ``dF/dt = sum(W0 * a0) + sum(W1 * a1) + w`` for the segment endpoint
    accelerations a0, a1 (N, L, 3).
    """

    value: float
    W0: np.ndarray
    W1: np.ndarray
    w: float


FieldFn = Callable[[ShieldState], FieldLike]


def frozen_human_field(state: ShieldState) -> FieldLike:
    """The field with the human frozen (zero velocity and acceleration): its rate is
    the robots' own share of dF/dt (DESIGN.md 5, robot-caused violations)."""
    from shields.field import evaluate_field

    still = np.zeros_like(state.human_v)
    return evaluate_field(
        state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1,
        state.human_p, still, still, m_h=state.m_h, f_min=state.f_min,
    )


@dataclass(frozen=True)
class _NoHuman:
    """The field of an empty cell: infinitely safe, insensitive to the robots."""

    value: float
    W0: np.ndarray
    W1: np.ndarray
    w: float


def no_human_field(state: ShieldState) -> FieldLike:
    """:class:`_NoHuman` shaped like the state's segments (a cell with no human)."""
    zeros = np.zeros_like(state.seg_p0)
    return _NoHuman(math.inf, zeros, zeros, 0.0)


def evaluate_state_field(state: ShieldState) -> FieldLike:
    """Default field: the env's evaluation if it attached one, else
    :func:`shields.field.evaluate_field` on the state's arrays."""
    if state.field is not None:
        return state.field
    if state.human_p.shape[0] == 0:
        return no_human_field(state)
    from shields.field import evaluate_field  # local: keeps this module importable alone

    return evaluate_field(
        state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1,
        state.human_p, state.human_v, state.human_a, m_h=state.m_h, f_min=state.f_min,
    )


@dataclass(frozen=True)
class ShieldReport:
    """What the shield did on one control tick (``info["shield"]``).

    Attributes:
        status: "optimal" (QP solved, safety row met), "relaxed" (QP solved,
            safety row needed slack > slack_tol), "fallback" (protective stop).
        slack: shortfall of (31) at the filtered action, units of dF/dt.
        correction: |filtered - policy| in normalised action units
            (c_ddot / c_ddot_max, delta_u / delta_u_max).
        solve_time_s, filter_time_s: the solve call alone; the whole filter call.
        active: names of the rows at their bound, e.g. "safety", "c_dot_min",
            "qd_max[robot_1.base_x]", "tau_min[robot_0.j2]".
        field, field_margin: F-bar and F-bar - F-bar_min.
        mu1, mu2, mu3: dF/dt = mu1 c_ddot + sum(mu2 * delta_u) + mu3 (eq. 25), mu2 (N, J).
        residual: worst hard-row violation of the filtered action (decision-space distance).
        fallback_reason: why the protective stop was applied, else None.
        solver: the backend name (or "injected").
    """

    status: Status
    slack: float
    correction: float
    solve_time_s: float
    filter_time_s: float
    active: tuple[str, ...]
    field: float
    field_margin: float
    mu1: float
    mu2: np.ndarray
    mu3: float
    residual: float
    fallback_reason: str | None
    solver: str

    def to_info(self) -> dict[str, Any]:
        """Plain-dict form for an env's ``info`` (arrays as lists)."""
        return {
            "status": self.status, "slack": self.slack, "correction": self.correction,
            "solve_time_s": self.solve_time_s, "filter_time_s": self.filter_time_s,
            "active": list(self.active), "field": self.field, "field_margin": self.field_margin,
            "mu1": self.mu1, "mu2": self.mu2.tolist(), "mu3": self.mu3,
            "residual": self.residual, "fallback_reason": self.fallback_reason,
            "solver": self.solver,
        }


@dataclass(frozen=True)
class FilterResult:
    """Filtered action (physical units), its report, and the QP that produced it (for logs)."""

    c_ddot: float
    delta_u: np.ndarray
    report: ShieldReport
    qp: ShieldQP


class SafetyFilter:
    """CBF trajectory-scaling safety filter (eqs. 30-37), environment independent.

    Args:
        params: gains and solver settings.
        solve: the one solve injection point, ``ShieldQP -> z | None``; default
            qpsolvers with ``params.solver``. Whatever it returns is checked.
        field: ``ShieldState -> FieldLike``; default :func:`evaluate_state_field`.
        robot_field: the same with the human frozen, for the robot-share row
            (CBFParams.robot_share_band); default :func:`frozen_human_field`, or
            none when ``field`` is injected alone.
    """

    def __init__(
        self,
        params: CBFParams | None = None,
        *,
        solve: SolveFn | None = None,
        field: FieldFn | None = None,
        robot_field: FieldFn | None = None,
    ) -> None:
        self.params = params if params is not None else CBFParams()
        self._solve = solve if solve is not None else QpsolversSolve(self.params.solver)
        self._solver_name = self.params.solver if solve is None else "injected"
        self._field = field if field is not None else evaluate_state_field
        # The robot-share row needs the field with the human frozen; with an injected
        # field and no matching frozen one it is left out.
        self._robot_field = robot_field if robot_field is not None else (
            frozen_human_field if field is None else None)
        self._cost: dict[int, np.ndarray] = {}     # P depends only on the QP size
        self._counts = dict.fromkeys(STATUSES, 0)
        self.last: FilterResult | None = None

    @property
    def counts(self) -> Mapping[str, int]:
        """Filter calls per status since construction or :meth:`reset`."""
        return MappingProxyType(dict(self._counts))

    def reset(self) -> None:
        self._counts = dict.fromkeys(STATUSES, 0)
        self.last = None

    def control_hook(
        self, state: ShieldState, c_ddot: float, delta_u: np.ndarray
    ) -> tuple[float, np.ndarray]:
        """``env.set_control_filter`` signature; the full result is kept in ``self.last``."""
        result = self.filter(state, c_ddot, delta_u)
        return result.c_ddot, result.delta_u

    def filter(self, state: ShieldState, c_ddot: float, delta_u: np.ndarray) -> FilterResult:
        """Filter one policy action; raises ShieldConfigError on a bad state or action."""
        start = time.perf_counter()
        state.validate()
        self.params.check_period(state.dt)
        delta_u = np.asarray(delta_u, dtype=float)
        if delta_u.shape != state.q.shape or not np.all(np.isfinite(delta_u)):
            raise ShieldConfigError(
                f"delta_u must be a finite array of shape {state.q.shape}, got {delta_u.shape}"
            )
        if not math.isfinite(c_ddot):
            raise ShieldConfigError(f"c_ddot must be finite, got {c_ddot}")
        c_ddot = float(c_ddot)

        basis = null_space_basis(state.task_jacobian)
        fe = self._field(state)
        rows = build_hard_rows(state, self.params, basis)
        safety = safety_row(state, fe.value, fe.W0, fe.W1, fe.w, basis, self.params)
        robot = None
        if (self._robot_field is not None and state.human_p.shape[0] > 0
                and safety.margin < self.params.robot_share_band):
            fr = self._robot_field(state)
            robot = safety_row(state, fr.value, fr.W0, fr.W1, fr.w, basis, self.params)
        n_x = rows.A.shape[1]
        if n_x not in self._cost:
            self._cost[n_x] = cost_matrix(n_x, self.params)
        qp = build_qp(rows, safety, basis, c_ddot, delta_u, self.params, P=self._cost[n_x],
                      robot_share=robot)

        reason: str | None = None
        t_solve = time.perf_counter()
        try:
            z = self._solve(qp)
        except Exception as exc:  # noqa: BLE001 - any solver failure is data, not a crash
            z, reason = None, f"solver raised {type(exc).__name__}: {exc}"
        solve_time = time.perf_counter() - t_solve

        residual = math.inf
        if z is None:
            reason = reason or "solver found no solution"
        else:
            residual = hard_residual(qp, z)
            if not residual <= self.params.residual_tol:
                reason = (
                    "solver returned a non-finite or malformed point"
                    if math.isinf(residual)
                    else f"solver point violates a hard row by {residual:.3g}"
                )

        if reason is None:
            z = np.asarray(z, dtype=float)
            c_safe = float(z[0])
            du_safe = np.einsum("njk,nk->nj", basis, z[1:n_x].reshape(basis.shape[0], -1))
        else:
            c_safe, residual = protective_stop(rows)
            du_safe = np.zeros_like(delta_u)
        slack = safety.shortfall(c_safe, du_safe)
        if robot is not None:
            slack = max(slack, robot.shortfall(c_safe, du_safe))
        z_final = np.concatenate(
            ([c_safe], np.einsum("njk,nj->nk", basis, du_safe).ravel(), [slack / qp.safety_scale])
        )
        if reason is not None:
            status: Status = "fallback"
        else:
            status = "relaxed" if slack > self.params.slack_tol else "optimal"
        self._counts[status] += 1

        du_scale = np.asarray(state.delta_u_max, dtype=float)
        correction = math.sqrt(
            ((c_safe - c_ddot) / state.c_ddot_max) ** 2
            + float(np.sum(((du_safe - delta_u) / du_scale) ** 2))
        )
        mu2 = safety.mu2.copy()
        mu2.flags.writeable = False
        du_safe.flags.writeable = False
        report = ShieldReport(
            status=status, slack=slack, correction=correction, solve_time_s=solve_time,
            filter_time_s=time.perf_counter() - start,
            active=active_rows(qp, z_final, self.params.active_tol),
            field=safety.field, field_margin=safety.margin,
            mu1=safety.mu1, mu2=mu2, mu3=safety.mu3, residual=residual,
            fallback_reason=reason, solver=self._solver_name,
        )
        self.last = FilterResult(c_ddot=c_safe, delta_u=du_safe, report=report, qp=qp)
        return self.last
