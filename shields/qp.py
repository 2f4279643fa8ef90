"""The reduced shield QP (eqs. 30-36) and its solve through qpsolvers.

Decision ``x = [c_ddot, w]``: the time-scaling input and the null-space coordinates
(``delta_u = B w``, eq. 36 by construction). Objective (30)::

    delta2/2 (c_ddot - c_ddot_n)^2 + delta1/2 |w - B^T delta_u_n|^2

(equal to (30) up to a constant, B having orthonormal columns), where (c_ddot_n,
delta_u_n) is the policy's action. Constraints ``G x <= h``: the hard rows of
:mod:`shields.cbf` (upper sides, then lower sides), then every safety barrier of
:mod:`shields.barriers` as a hard row too. There is no slack: when the barriers cannot
all be met, the filter applies the protective stop instead of a relaxed point
(shields.supervisor), so the QP only has to say feasible or not.

A barrier row whose coefficients vanish (norm below :data:`AUTHORITY_FLOOR`) does not
depend on the inputs: it is not dropped but decided exactly, met or violated whatever
the action, and a violated one makes the QP infeasible (:attr:`ShieldQP.blocked`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from shields.barriers import BarrierRow
from shields.cbf import CBFParams, HardRows

#: A barrier row shorter than this does not depend on the inputs (decided exactly).
AUTHORITY_FLOOR = 1e-9
#: Tolerance of the solvers, tighter than CBFParams.residual_tol (1e-8) so rows hold
#: to it after solver round-off.
SOLVER_TOL = 1e-10
#: Cap on row bounds, above the largest |x| in the action box (|c_ddot| <= c_ddot_max,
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
    """``min 1/2 x'Px + q'x  s.t.  G x <= h  (and A x = b)``, ready for qpsolvers.

    Attributes:
        P, q, G, h, A, b: the QP data (A, b only for the unreduced benchmark form).
        row_names: one name per row of G.
        rows: the hard rows; barriers: the safety rows (for diagnostics).
        blocked: names of input-independent barrier rows that are violated: the QP
            is infeasible, whatever a solver says.
    """

    P: np.ndarray
    q: np.ndarray
    G: np.ndarray
    h: np.ndarray
    row_names: np.ndarray
    rows: HardRows
    barriers: tuple[BarrierRow, ...]
    blocked: tuple[str, ...] = ()
    A: np.ndarray | None = None
    b: np.ndarray | None = None

    @property
    def n_vars(self) -> int:
        return int(self.q.shape[0])

    def problem(self):
        """This QP as a :class:`qpsolvers.Problem` (e.g. to replay it on another solver)."""
        import qpsolvers

        return qpsolvers.Problem(np.array(self.P), self.q, self.G, self.h, self.A, self.b)


#: The solve injection point: a QP in, a candidate x (or None) out. Any exception it
#: raises is treated as a solver failure by the filter.
SolveFn = Callable[[ShieldQP], "np.ndarray | None"]


@dataclass(frozen=True)
class QpsolversSolve:
    """Default :data:`SolveFn`: ``qpsolvers.solve_problem`` with tight tolerances."""

    solver: str = "daqp"
    options: Mapping[str, Any] = field(default_factory=dict)

    def __call__(self, qp: ShieldQP) -> np.ndarray | None:
        import qpsolvers

        # P is diagonal and positive: the unconstrained minimiser is -q / diag(P). When
        # it meets every row it IS the solution, exactly: the common case far from the
        # human and the limits, where the shield must change nothing.
        x0 = -qp.q / np.diag(qp.P)
        if qp.A is None and np.all(qp.G @ x0 <= qp.h):
            return x0
        opts = {**SOLVER_OPTIONS.get(self.solver, {}), **self.options}
        with warnings.catch_warnings():
            # backends warn on infeasible problems and dense inputs; the outcome is data
            warnings.simplefilter("ignore")
            solution = qpsolvers.solve_problem(qp.problem(), solver=self.solver, **opts)
        return solution.x if solution.found else None


def cost_matrix(n_x: int, params: CBFParams) -> np.ndarray:
    """Constant diagonal P over ``[c_ddot, w]`` (read-only: cache and share it)."""
    P = np.diag(np.concatenate(([params.delta2], np.full(n_x - 1, params.delta1))))
    P.flags.writeable = False
    return P


def build_qp(
    rows: HardRows,
    barriers: Sequence[BarrierRow],
    basis: np.ndarray,
    c_ddot: float,
    delta_u: np.ndarray,
    params: CBFParams,
    *,
    P: np.ndarray | None = None,
    equality: np.ndarray | None = None,
) -> ShieldQP:
    """Assemble the QP (30)-(36) for the policy action (c_ddot, delta_u).

    ``equality`` (rows over delta_u, e.g. the stacked task Jacobian) adds
    ``equality @ delta_u = 0``: the paper's unreduced form, with ``basis = I``.
    """
    m, n_x = rows.A.shape
    if P is None:
        P = cost_matrix(n_x, params)
    q = np.empty(n_x)
    q[0] = -params.delta2 * c_ddot
    q[1:] = -params.delta1 * np.einsum("nj,njk->nk", delta_u, basis).ravel()

    kept, blocked = [], []
    for row in barriers:
        norm = float(np.linalg.norm(row.coeff))
        if norm > AUTHORITY_FLOOR:
            kept.append((row, norm))
        elif row.offset < row.bound:  # no input can raise the rate to the bound
            blocked.append(row.name)
    G = np.empty((2 * m + len(kept), n_x))
    h = np.empty(2 * m + len(kept))
    G[:m], G[m:2 * m] = rows.A, -rows.A
    h[:m], h[m:2 * m] = rows.upper, -rows.lower
    for k, (row, norm) in enumerate(kept):
        # coeff . x + offset >= bound  <=>  -(coeff / norm) . x <= (offset - bound) / norm
        G[2 * m + k] = -row.coeff / norm
        h[2 * m + k] = (row.offset - row.bound) / norm
    # Every row is unit-norm and |x| stays far below ROW_BOUND_CAP inside the action box,
    # so a larger bound is redundant; capping it keeps interior-point solvers well scaled.
    np.minimum(h, ROW_BOUND_CAP, out=h)
    names = np.concatenate((rows.upper_names, rows.lower_names,
                            np.array([r.name for r, _ in kept], dtype=object)))

    A = b = None
    if equality is not None:
        A = np.zeros((equality.shape[0], n_x))
        A[:, 1:] = equality
        b = np.zeros(equality.shape[0])
    return ShieldQP(P=P, q=q, G=G, h=h, row_names=names, rows=rows,
                    barriers=tuple(barriers), blocked=tuple(blocked), A=A, b=b)


def residual(qp: ShieldQP, x: object) -> float:
    """Worst violation of every row (and equality) at x; inf if x is not a finite vector.

    Computed from the QP data alone, independently of the solver's status. Units:
    distance in the decision space (rows are normalised).
    """
    try:
        x = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return math.inf
    if x.shape != (qp.n_vars,) or not np.all(np.isfinite(x)):
        return math.inf
    worst = float(np.max(qp.G @ x - qp.h, initial=0.0))
    if qp.A is not None:
        worst = max(worst, float(np.max(np.abs(qp.A @ x - qp.b), initial=0.0)))
    return worst


def active_rows(qp: ShieldQP, x: np.ndarray, tol: float) -> tuple[str, ...]:
    """Names of the rows of G within tol of their bound at x."""
    gap = qp.h - qp.G @ x
    return tuple(qp.row_names[gap <= tol])
