"""The reduced shield QP (eqs. 30-36), its solve through qpsolvers, and the protective stop.

Decision ``z = [c_ddot, w, s]``: the time-scaling input, the null-space
coordinates (``delta_u = B w``, eq. 36 by construction) and the safety slack
in units of the normalised safety row. Objective (30)::

    delta2/2 (c_ddot - c_ddot_n)^2 + delta1/2 |w - B^T delta_u_n|^2 + rho s + eps/2 s^2

which equals (30) up to a constant because B has orthonormal columns. The
constraints are ``G z <= h``: the hard rows of :mod:`shields.cbf` (upper
sides, then lower sides), then the safety row (31), then ``s >= 0``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from shields.cbf import CBFParams, HardRows, SafetyRow

#: Below this norm the safety row does not depend on the inputs (e.g. a human
#: walking into still robots); the row is then not normalised, so the slack
#: variable is the physical shortfall instead of a huge normalised one.
SAFETY_ROW_FLOOR = 1e-6
#: Bisection steps of the least-violation fallback (halves the interval each
#: step: 60 steps reach double precision on any interval of width <= 1e6).
FALLBACK_BISECTIONS = 60
#: Tolerance of the solvers, tighter than CBFParams.residual_tol (1e-8) so
#: hard rows hold to it after solver round-off.
SOLVER_TOL = 1e-10
#: Cap on row bounds, above the largest |z| in the action box (|c_ddot| <= c_ddot_max,
#: |w| <= |delta_u_max| ~ 1e2): a row with a larger bound can never be active.
ROW_BOUND_CAP = 1e4

#: Tight settings per qpsolvers backend (names as each backend spells them).
SOLVER_OPTIONS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    "piqp": {"eps_abs": SOLVER_TOL, "eps_rel": SOLVER_TOL,
             "eps_duality_gap_abs": SOLVER_TOL, "eps_duality_gap_rel": SOLVER_TOL},
    "daqp": {"primal_tol": SOLVER_TOL},
    # ADMM cannot reach 1e-10; its polishing step (an exact solve on the
    # detected active set) gives the accuracy once eps is met.
    "osqp": {"eps_abs": 1e-7, "eps_rel": 1e-7, "polishing": True, "max_iter": 100_000},
    "proxqp": {"eps_abs": SOLVER_TOL, "eps_rel": 0.0},
    "clarabel": {"tol_feas": SOLVER_TOL, "tol_gap_abs": SOLVER_TOL, "tol_gap_rel": SOLVER_TOL},
})


@dataclass(frozen=True)
class ShieldQP:
    """``min 1/2 z'Pz + q'z  s.t.  G z <= h  (and A z = b)``, ready for qpsolvers.

    Attributes:
        P, q, G, h, A, b: the QP data (A, b only for the unreduced benchmark form).
        row_names: one name per row of G.
        n_hard: the first n_hard rows of G are hard (checked to residual_tol).
        safety_scale: the safety row was divided by this; the physical slack
            (units of dF/dt) is ``safety_scale * s``.
        rows: the hard rows; safety: the safety row (for diagnostics and fallback).
    """

    P: np.ndarray
    q: np.ndarray
    G: np.ndarray
    h: np.ndarray
    row_names: np.ndarray
    n_hard: int
    safety_scale: float
    rows: HardRows
    safety: SafetyRow
    A: np.ndarray | None = None
    b: np.ndarray | None = None

    @property
    def n_vars(self) -> int:
        return int(self.q.shape[0])

    def problem(self):
        """This QP as a :class:`qpsolvers.Problem` (e.g. to replay it on another solver)."""
        import qpsolvers

        return qpsolvers.Problem(np.array(self.P), self.q, self.G, self.h, self.A, self.b)


#: The one solve injection point: a QP in, a candidate z (or None) out. Any
#: exception it raises is treated as a solver failure by the filter.
SolveFn = Callable[[ShieldQP], "np.ndarray | None"]


@dataclass(frozen=True)
class QpsolversSolve:
    """Default :data:`SolveFn`: ``qpsolvers.solve_problem`` with tight tolerances."""

    solver: str = "piqp"
    options: Mapping[str, Any] = field(default_factory=dict)

    def __call__(self, qp: ShieldQP) -> np.ndarray | None:
        import qpsolvers

        # P is diagonal and positive: the unconstrained minimiser is -q / diag(P) (with
        # zero slack). When it meets every row it IS the solution, exactly: the common
        # case far from the human and the limits, where the shield must change nothing.
        z0 = -qp.q / np.diag(qp.P)
        z0[-1] = 0.0
        if qp.A is None and np.all(qp.G @ z0 <= qp.h):
            return z0
        opts = {**SOLVER_OPTIONS.get(self.solver, {}), **self.options}
        solution = qpsolvers.solve_problem(qp.problem(), solver=self.solver, **opts)
        return solution.x if solution.found else None


def cost_matrix(n_x: int, params: CBFParams) -> np.ndarray:
    """Constant diagonal P over ``[c_ddot, w, s]`` (read-only: cache and share it)."""
    P = np.diag(np.concatenate(([params.delta2], np.full(n_x - 1, params.delta1),
                                [params.slack_regularization])))
    P.flags.writeable = False
    return P


def build_qp(
    rows: HardRows,
    safety: SafetyRow,
    basis: np.ndarray,
    c_ddot: float,
    delta_u: np.ndarray,
    params: CBFParams,
    *,
    P: np.ndarray | None = None,
    equality: np.ndarray | None = None,
    robot_share: SafetyRow | None = None,
) -> ShieldQP:
    """Assemble the QP (30)-(36) for the policy action (c_ddot, delta_u).

    ``equality`` (rows over delta_u, e.g. the stacked task Jacobian) adds
    ``equality @ delta_u = 0``: the paper's unreduced form, with ``basis = I``.
    ``robot_share`` adds the same ECBF on the robots' own share of dF/dt (the
    rate with the human frozen), sharing the slack: while F-bar is near or below
    F-bar_min the robots may not lower it even when the human raises it.
    """
    m, n_x = rows.A.shape
    n_z = n_x + 1
    if P is None:
        P = cost_matrix(n_x, params)
    q = np.empty(n_z)
    q[0] = -params.delta2 * c_ddot
    q[1:n_x] = -params.delta1 * np.einsum("nj,njk->nk", delta_u, basis).ravel()
    q[n_x] = params.slack_penalty

    soft = [safety] if robot_share is None else [safety, robot_share]
    n_soft = len(soft)
    G = np.zeros((2 * m + n_soft + 1, n_z))
    h = np.empty(2 * m + n_soft + 1)
    G[:m, :n_x] = rows.A
    G[m:2 * m, :n_x] = -rows.A
    h[:m], h[m:2 * m] = rows.upper, -rows.lower
    scales = []
    for k, row in enumerate(soft):
        # (31): coeff.x + mu3 + s_phys >= bound <=> -(coeff.x)/scale - s <= (mu3 - bound)/scale
        norm = float(np.linalg.norm(row.coeff))
        scale = norm if norm > SAFETY_ROW_FLOOR else 1.0
        coeff = row.coeff if norm > SAFETY_ROW_FLOOR else np.zeros_like(row.coeff)
        G[2 * m + k, :n_x] = -coeff / scale
        G[2 * m + k, n_x] = -1.0
        h[2 * m + k] = (row.mu3 - row.bound) / scale
        scales.append(scale)
    scale = scales[0]
    G[-1, n_x] = -1.0                                                # s >= 0
    h[-1] = 0.0
    # Every row is unit-norm and |z| stays far below ROW_BOUND_CAP inside the action box,
    # so a larger bound is redundant; capping it keeps interior-point solvers well scaled
    # (a still robot makes the safety row's coefficients tiny and its bound ~1e10).
    np.minimum(h, ROW_BOUND_CAP, out=h)
    soft_names = ["safety", "robot_share"][:n_soft]
    names = np.concatenate((rows.upper_names, rows.lower_names, soft_names, ["slack_min"]))

    A = b = None
    if equality is not None:
        A = np.zeros((equality.shape[0], n_z))
        A[:, 1:n_x] = equality
        b = np.zeros(equality.shape[0])
    return ShieldQP(P=P, q=q, G=G, h=h, row_names=names, n_hard=2 * m,
                    safety_scale=scale, rows=rows, safety=safety, A=A, b=b)


def hard_residual(qp: ShieldQP, z: object) -> float:
    """Worst violation of the hard rows (and equalities) at z; inf if z is not a finite vector.

    Computed from the QP data alone, independently of the solver's status.
    Units: distance in the decision space (rows are normalised).
    """
    try:
        z = np.asarray(z, dtype=float)
    except (TypeError, ValueError):
        return math.inf
    if z.shape != (qp.n_vars,) or not np.all(np.isfinite(z)):
        return math.inf
    worst = float(np.max(qp.G[:qp.n_hard] @ z - qp.h[:qp.n_hard], initial=0.0))
    if qp.A is not None:
        worst = max(worst, float(np.max(np.abs(qp.A @ z - qp.b), initial=0.0)))
    return worst


def active_rows(qp: ShieldQP, z: np.ndarray, tol: float) -> tuple[str, ...]:
    """Names of the rows of G within tol of their bound at z (slack bound excluded)."""
    gap = qp.h[:-1] - qp.G[:-1] @ z
    return tuple(qp.row_names[:-1][gap <= tol])


def _violation(
    a: np.ndarray, lower: np.ndarray, upper: np.ndarray, c: float
) -> tuple[float, float]:
    """Worst violation max(a c - upper, lower - a c, 0) at c, and its subgradient."""
    if a.size == 0:
        return 0.0, 0.0
    over, under = a * c - upper, lower - a * c
    i, k = int(np.argmax(over)), int(np.argmax(under))
    if max(over[i], under[k]) <= 0.0:
        return 0.0, 0.0
    return (float(over[i]), float(a[i])) if over[i] >= under[k] else (float(under[k]), -a[k])


def protective_stop(rows: HardRows) -> tuple[float, float]:
    """Protective stop: delta_u = 0 and the strongest braking c_ddot keeping the hard rows.

    With w = 0 each hard row is an interval of c_ddot; their intersection
    is closed form. Its lower end is the strongest braking and is never below
    the scaling bound -gamma_c c_dot (row 0), so c_dot stays >= 0. If the
    intersection is empty, return the c_ddot minimising the worst violation
    within the scaling/action bounds (convex piecewise linear: bisection on
    its subgradient). Rows that c_ddot does not move cannot be helped and are
    only reported. Returns (c_ddot, worst violation).
    """
    moves = rows.A[1:, 0] != 0.0
    a, lower, upper = rows.A[1:, 0][moves], rows.lower[1:][moves], rows.upper[1:][moves]
    fixed = np.concatenate((rows.lower[1:][~moves], -rows.upper[1:][~moves]))
    fixed_violation = float(np.max(fixed, initial=0.0))
    c_lo, c_hi = rows.c_bounds
    if c_lo > c_hi:
        # c_dot so far outside [0, 1] that (32) misses the action box: take the
        # box end nearest to (32); the action must stay in the action space.
        c = c_hi if c_hi > 0.0 else c_lo
        return c, max(fixed_violation, _violation(a, lower, upper, c)[0])
    lo_k = np.where(a > 0.0, lower, upper) / a
    hi_k = np.where(a > 0.0, upper, lower) / a
    lo = max(c_lo, float(np.max(lo_k, initial=-np.inf)))
    hi = min(c_hi, float(np.min(hi_k, initial=np.inf)))
    if lo <= hi:
        return lo, fixed_violation
    left, right = c_lo, c_hi
    for _ in range(FALLBACK_BISECTIONS):
        mid = 0.5 * (left + right)
        if _violation(a, lower, upper, mid)[1] > 0.0:
            right = mid
        else:
            left = mid
    v_left, v_right = _violation(a, lower, upper, left)[0], _violation(a, lower, upper, right)[0]
    c, v = (left, v_left) if v_left <= v_right else (right, v_right)
    return c, max(fixed_violation, v)
