"""The reduced shield QP (eqs. 30-36) and its solve through qpsolvers.

Decision ``x = [c_ddot, w]``: the time-scaling input and the null-space coordinates
(``delta_u = B w``, eq. 36 by construction). Objective (30)::

    delta2/2 (c_ddot - c_ddot_n)^2 + delta1/2 |w - B^T delta_u_n|^2

(equal to (30) up to a constant, B having orthonormal columns), where (c_ddot_n,
delta_u_n) is the policy's action. Constraints ``lower <= C x <= upper``: the hard rows of
:mod:`shields.cbf`, then every safety barrier of :mod:`shields.barriers` as a hard row
too (lower side only). There is no slack: when the barriers cannot
all be met, the filter applies the protective stop instead of a relaxed point
(shields.supervisor), so the QP only has to say feasible or not.

A barrier row whose coefficients vanish (norm below :data:`AUTHORITY_FLOOR`) does not
depend on the inputs: it is not dropped but decided exactly, met or violated whatever
the action, and a violated one makes the QP infeasible (:attr:`ShieldQP.blocked`).
"""

from __future__ import annotations

import functools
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
    """``min 1/2 x'Px + q'x  s.t.  lower <= C x <= upper  (and A x = b)``.

    The compact two-sided form is what daqp takes; ``G x <= h`` (every finite side as
    one row, upper sides first) is built on demand for qpsolvers.

    Attributes:
        P, q: the objective; P is diagonal (``p_diag``).
        C, lower, upper: unit-norm rows: the hard rows, then the barrier rows (their
            upper side +inf); ``lower_names`` / ``upper_names`` name each side.
        A, b: equality rows (only the unreduced benchmark form).
        rows: the hard rows; barriers: the safety rows (for diagnostics).
        blocked: names of input-independent barrier rows that are violated: the QP
            is infeasible, whatever a solver says.
    """

    P: np.ndarray
    q: np.ndarray
    C: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    lower_names: np.ndarray
    upper_names: np.ndarray
    rows: HardRows
    barriers: tuple[BarrierRow, ...]
    blocked: tuple[str, ...] = ()
    A: np.ndarray | None = None
    b: np.ndarray | None = None

    @property
    def n_vars(self) -> int:
        return int(self.q.shape[0])

    @functools.cached_property
    def p_diag(self) -> np.ndarray:
        return np.diag(self.P).copy()

    @functools.cached_property
    def _one_sided(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        up, lo = np.isfinite(self.upper), np.isfinite(self.lower)
        G = np.vstack((self.C[up], -self.C[lo]))
        h = np.concatenate((self.upper[up], -self.lower[lo]))
        names = np.concatenate((self.upper_names[up], self.lower_names[lo]))
        return G, h, names

    @property
    def G(self) -> np.ndarray:
        """``G x <= h`` rows: the finite upper sides, then the negated finite lower sides."""
        return self._one_sided[0]

    @property
    def h(self) -> np.ndarray:
        return self._one_sided[1]

    @property
    def row_names(self) -> np.ndarray:
        """One name per row of G."""
        return self._one_sided[2]

    def unconstrained(self) -> np.ndarray:
        """The objective's minimiser, -q / diag(P) (P is diagonal)."""
        return -self.q / self.p_diag

    def holds(self, x: np.ndarray) -> bool:
        """Whether x meets every row (no tolerance)."""
        cx = self.C @ x
        return bool(np.all(cx <= self.upper) and np.all(cx >= self.lower))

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
        x0 = qp.unconstrained()
        if qp.A is None and qp.holds(x0):
            return x0
        opts = {**SOLVER_OPTIONS.get(self.solver, {}), **self.options}
        with warnings.catch_warnings():
            # backends warn on infeasible problems and dense inputs; the outcome is data
            warnings.simplefilter("ignore")
            solution = qpsolvers.solve_problem(qp.problem(), solver=self.solver, **opts)
        return solution.x if solution.found else None


#: daqp's stand-in for an absent bound.
DAQP_INF = 1e30


@dataclass(frozen=True)
class DaqpSolve:
    """:data:`SolveFn` through daqp's own API (no qpsolvers layer), the default backend.

    The hard rows go in two-sided (``lower <= A x <= upper``, half the rows of G) and
    the barrier rows one-sided; the unconstrained minimiser is returned as is when it
    meets every row, as in :class:`QpsolversSolve`. Forms with equality rows (the
    unreduced benchmark QP) go through qpsolvers.
    """

    primal_tol: float = SOLVER_TOL

    def __call__(self, qp: ShieldQP) -> np.ndarray | None:
        if qp.A is not None:
            return QpsolversSolve("daqp")(qp)
        x0 = qp.unconstrained()
        if qp.holds(x0):
            return x0
        return self.solve_compact(qp.P, qp.q, qp.C, qp.lower, qp.upper)

    def solve_compact(self, P: np.ndarray, q: np.ndarray, C: np.ndarray, lower: np.ndarray,
                      upper: np.ndarray) -> np.ndarray | None:
        """daqp on ``lower <= C x <= upper`` (the compact form of a ShieldQP without
        equality rows), when the unconstrained minimiser does not meet every row."""
        upper = np.minimum(upper, DAQP_INF)
        lower = np.maximum(lower, -DAQP_INF)
        return self.solve_clipped(P, q, np.ascontiguousarray(C), lower, upper)

    def solve_clipped(self, P: np.ndarray, q: np.ndarray, C: np.ndarray, lower: np.ndarray,
                      upper: np.ndarray) -> np.ndarray | None:
        """solve_compact on arrays it would pass to daqp as they are: C C-contiguous,
        lower and upper writeable and within +-DAQP_INF (the compiled tick's
        CompiledQP.daqp_compact gives them so in one pass)."""
        import daqp

        sense = np.zeros(upper.shape, dtype=np.int32)
        # daqp takes writeable buffers only; P is shared read-only across ticks
        x, _, exitflag, _ = daqp.solve(np.array(P), q, C, upper, lower, sense,
                                      primal_tol=self.primal_tol)
        return np.asarray(x, dtype=float) if exitflag == 1 else None


def solve_function(name: str) -> SolveFn:
    """The solve function for a backend name: daqp's own API, qpsolvers for the rest."""
    return DaqpSolve() if name == "daqp" else QpsolversSolve(name)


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
    k = len(kept)
    C = np.empty((m + k, n_x))
    lower = np.empty(m + k)
    upper = np.full(m + k, np.inf)
    C[:m], lower[:m], upper[:m] = rows.A, rows.lower, rows.upper
    for i, (row, norm) in enumerate(kept):
        # coeff . x + offset >= bound  <=>  (coeff / norm) . x >= (bound - offset) / norm
        C[m + i] = row.coeff / norm
        lower[m + i] = (row.bound - row.offset) / norm
    # Every row is unit-norm and |x| stays far below ROW_BOUND_CAP inside the action box,
    # so a larger bound is redundant; capping it keeps interior-point solvers well scaled.
    np.clip(lower, -ROW_BOUND_CAP, ROW_BOUND_CAP, out=lower)
    np.minimum(upper[:m], ROW_BOUND_CAP, out=upper[:m])
    names = np.array([r.name for r, _ in kept], dtype=object)
    lower_names = np.concatenate((rows.lower_names, names))
    upper_names = np.concatenate((rows.upper_names, names))

    A = b = None
    if equality is not None:
        A = np.zeros((equality.shape[0], n_x))
        A[:, 1:] = equality
        b = np.zeros(equality.shape[0])
    return ShieldQP(P=P, q=q, C=C, lower=lower, upper=upper, lower_names=lower_names,
                    upper_names=upper_names, rows=rows, barriers=tuple(barriers),
                    blocked=tuple(blocked), A=A, b=b)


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
    cx = qp.C @ x
    worst = float(max(np.max(cx - qp.upper, initial=0.0), np.max(qp.lower - cx, initial=0.0)))
    if qp.A is not None:
        worst = max(worst, float(np.max(np.abs(qp.A @ x - qp.b), initial=0.0)))
    return worst


def active_rows(qp: ShieldQP, x: np.ndarray, tol: float) -> tuple[str, ...]:
    """Names of the sides of rows within tol of their bound at x (upper sides first)."""
    cx = qp.C @ x
    return tuple(qp.upper_names[qp.upper - cx <= tol]) + tuple(
        qp.lower_names[cx - qp.lower <= tol])
