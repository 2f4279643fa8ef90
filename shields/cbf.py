"""CBF gains and the linear constraint rows of the shield QP (eqs. 12, 31-36).

The env's joint acceleration model is ``qdd = clik_a + clik_b * c_ddot + delta_u``
(eq. 10). The null-space condition (36) is solved by construction,
``delta_u_i = B_i w_i`` with ``B_i`` an orthonormal basis of ``null(J_i)``, so
every row here is linear in the reduced input ``x = [c_ddot, w]``. The same
builders take ``B_i = I`` to produce the paper's unreduced rows over
``[c_ddot, delta_u]`` (used by the benchmark to cross-check the reduction).

Rows are two-sided, ``lower <= A x <= upper``, with unit-norm coefficient rows:
a residual is then a Euclidean distance in the decision space, so one
tolerance fits rows whose physical units differ (rad/s^2, m/s^2, N m).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from shields.errors import ShieldConfigError
from shields.state import ShieldState

TorqueRows = Literal["exact", "paper"]
TORQUE_MODES: tuple[str, ...] = ("exact", "paper")
ARM_JOINT_NAMES: tuple[str, ...] = ("base_x", "base_y", "j1", "j2", "j3", "j4", "j5", "j6")

#: Held-step limit on lambda*dt for the position ECBF (33): for the cascade
#: h1 = e' + lambda e with qdd held over dt, h1 stays >= 0 iff
#: 1 - lambda dt - (lambda dt)^2 >= 0, i.e. lambda dt <= (sqrt(5) - 1) / 2.
POSITION_STEP_LIMIT = (math.sqrt(5.0) - 1.0) / 2.0
#: A coefficient row shorter than this is "input independent": left unscaled.
ROW_NORM_FLOOR = 1e-12

# Row sources of the merged per-joint kinematic row, in stacking order.
_KIN_SOURCES = ("q", "qd", "qdd")


def _available_solvers() -> list[str]:
    import qpsolvers  # local import: qpsolvers probes its backends on import

    return list(qpsolvers.available_solvers)


@dataclass(frozen=True)
class CBFParams:
    """Gains and weights of the shield QP (eqs. 30-35).

    Defaults are the paper's where it gives them (delta1 = delta2 = 1); the
    CBF gains, which the paper does not print, are chosen so that one control
    period dt = 10 ms with qdd held cannot cross a bound (see
    :meth:`check_period`):

    - ``gamma_c = 10`` 1/s, ``gamma_v = 10`` 1/s: the rows (32), (34) are exact
      for a held step iff gamma * dt <= 1 (here 0.1, so a bound is approached
      at no more than 10 % of the remaining margin per step).
    - ``k0 = 25``, ``k1 = 10``: (33) critically damped, double root
      lambda = 5 1/s, lambda dt = 0.05 <= POSITION_STEP_LIMIT.
    - ``gamma_F = 0.5`` 1/s: the robots must start braking while the human is
      still far enough for their torque-limited deceleration (about 0.5 m/s^2
      on the bases) to act. Measured (tests/shields/test_shield_env.py): a human
      charging the moving load at 1.6 m/s gets 45-52 robot-caused violation
      ticks with gamma_F = 1 and none with 0.5; gamma_F = 5 lets F-bar fall to
      26.7 on the default scenario. gamma_F dt = 0.005 also keeps the
      discrete-time margin.
    - ``torque_margin = 0.02``: the torque rows use 98 % of tau_max, a reserve
      for the change of h(q, qd) during one held control period.

    Attributes:
        gamma_F: safety ECBF rate (31), 1/s.
        gamma_c: scaling ECBF rate (32), 1/s.
        k0, k1: position ECBF gains (33), 1/s^2 and 1/s; real roots required.
        gamma_v: velocity ECBF rate (34), 1/s.
        delta1, delta2: weights of delta_u and c_ddot in the objective (30).
        slack_penalty: linear (exact) penalty on the safety slack, per unit of
            the normalised row. The penalty is exact (no slack while (31) is
            satisfiable) iff it exceeds the row's Lagrange multiplier in the
            unrelaxed QP; that multiplier is the weighted distance
            delta |x* - x_policy| projected on the row, at most a few hundred
            for actions inside this action box (358 measured over 266 random
            near-limit QPs), so 1e4 leaves a 30x margin. Much larger values
            make first-order solvers (osqp) stall.
        slack_regularization: quadratic weight on the slack. It only steepens
            the penalty, so it never breaks exactness, and it keeps P well
            conditioned (P = I with the default weights).
        torque_rows: "exact" (tau_min <= M qdd + h <= tau_max) or "paper"
            (eq. 5 componentwise approximation as per-joint qdd bounds).
        torque_margin: fraction of tau_max held back in (35), in [0, 1).
        robot_share_band: while F - F_min is below this, a second ECBF row (same
            gamma_F, same slack) holds the robots' own share of dF/dt, the rate
            with the human frozen: a human who raises F-bar cannot license the
            robots to lower it, so a violation is never robot-caused when the QP
            is feasible. Only near the bound, because it costs a second field
            evaluation. 5.0 (ten control ticks of the fastest F-bar drop seen,
            ~50 /s) was measured to keep a human running inside the formation
            from licensing robot-caused violations with gamma_F = 0.5 (2.0 let 6
            ticks through). 0 disables it.
        solver: qpsolvers backend name.
        residual_tol: accepted violation of a hard row, as a distance in the
            decision space (normalised rows).
        slack_tol: safety shortfall (units of dF/dt) above which a step is
            reported "relaxed".
        active_tol: distance below which a row is reported active.
    """

    gamma_F: float = 0.5
    gamma_c: float = 10.0
    k0: float = 25.0
    k1: float = 10.0
    gamma_v: float = 10.0
    delta1: float = 1.0
    delta2: float = 1.0
    slack_penalty: float = 1e4
    slack_regularization: float = 1.0
    torque_rows: TorqueRows = "exact"
    torque_margin: float = 0.02
    robot_share_band: float = 5.0
    solver: str = "piqp"
    residual_tol: float = 1e-8
    slack_tol: float = 1e-7
    active_tol: float = 1e-7

    def __post_init__(self) -> None:
        for name in (
            "gamma_F", "gamma_c", "k0", "k1", "gamma_v", "delta1", "delta2",
            "slack_penalty", "slack_regularization", "residual_tol", "slack_tol", "active_tol",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ShieldConfigError(f"CBFParams.{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0.0:
                raise ShieldConfigError(f"CBFParams.{name} must be finite and > 0, got {value}")
        if self.k1**2 < 4.0 * self.k0:
            # Complex roots: the cascade of first-order barriers behind (33) does not exist.
            raise ShieldConfigError(
                f"CBFParams needs real position roots, k1^2 >= 4 k0 (k0={self.k0}, k1={self.k1})"
            )
        if not (isinstance(self.robot_share_band, int | float)
                and math.isfinite(self.robot_share_band) and self.robot_share_band >= 0.0):
            raise ShieldConfigError(
                f"CBFParams.robot_share_band must be finite and >= 0, got {self.robot_share_band!r}"
            )
        if not (isinstance(self.torque_margin, int | float) and 0.0 <= self.torque_margin < 1.0):
            raise ShieldConfigError(
                f"CBFParams.torque_margin must be in [0, 1), got {self.torque_margin!r}"
            )
        if self.torque_rows not in TORQUE_MODES:
            raise ShieldConfigError(
                f"CBFParams.torque_rows must be one of {TORQUE_MODES}, got {self.torque_rows!r}"
            )
        available = _available_solvers()
        if self.solver not in available:
            raise ShieldConfigError(
                f"CBFParams.solver {self.solver!r} is not an installed qpsolvers backend; "
                f"available: {available}"
            )

    @property
    def position_roots(self) -> tuple[float, float]:
        """Rates lambda_1 <= lambda_2 with s^2 + k1 s + k0 = (s + l1)(s + l2)."""
        disc = math.sqrt(self.k1**2 - 4.0 * self.k0)
        return (0.5 * (self.k1 - disc), 0.5 * (self.k1 + disc))

    def check_period(self, dt: float) -> None:
        """Raise ShieldConfigError unless one held step of length dt keeps (32)-(34).

        With qdd held over dt, qd and c_dot move linearly, so (32) and (34)
        hold at the end of the step iff gamma dt <= 1; (33) keeps its
        two-barrier cascade iff lambda_max dt <= POSITION_STEP_LIMIT. The
        safety row (31) needs gamma_F dt <= 1 to first order in dt.
        """
        if not dt > 0.0:
            raise ShieldConfigError(f"control period dt must be > 0, got {dt}")
        for name in ("gamma_F", "gamma_c", "gamma_v"):
            if getattr(self, name) * dt > 1.0:
                raise ShieldConfigError(
                    f"CBFParams.{name} * dt = {getattr(self, name) * dt:.3g} > 1: one held "
                    "step can cross the bound; lower the gain or the control period"
                )
        if self.position_roots[1] * dt > POSITION_STEP_LIMIT:
            raise ShieldConfigError(
                f"position ECBF root {self.position_roots[1]:.3g} 1/s times dt = {dt} exceeds "
                f"{POSITION_STEP_LIMIT:.3f}: lower k0, k1 or the control period"
            )


def joint_labels(n_robots: int, n_joints: int) -> tuple[str, ...]:
    """``robot_i.base_x`` ... labels of the collective joint vector (row-major)."""
    names = ARM_JOINT_NAMES if n_joints == len(ARM_JOINT_NAMES) else tuple(
        f"q{k}" for k in range(n_joints)
    )
    return tuple(f"robot_{i}.{name}" for i in range(n_robots) for name in names)


def null_space_basis(task_jacobian: np.ndarray) -> np.ndarray:
    """Orthonormal bases of null(J_i), shape (N, J, J - 6), from one batched SVD (eq. 36).

    The trailing J - 6 right singular vectors span a subspace of null(J_i)
    for any rank, so the size is fixed; at a task singularity the extra null
    directions are simply not used (conservative).
    """
    n_task = task_jacobian.shape[1]
    _, _, vt = np.linalg.svd(task_jacobian, full_matrices=True)
    return np.swapaxes(vt[:, n_task:, :], 1, 2)


def identity_basis(n_robots: int, n_joints: int) -> np.ndarray:
    """Basis ``B_i = I`` giving the paper's unreduced rows over delta_u."""
    return np.broadcast_to(np.eye(n_joints), (n_robots, n_joints, n_joints))


def block_diag(blocks: np.ndarray) -> np.ndarray:
    """Block-diagonal (N*r, N*k) matrix of (N, r, k) blocks, without a loop."""
    n, r, k = blocks.shape
    out = np.zeros((n, r, n, k))
    idx = np.arange(n)
    out[idx, :, idx, :] = blocks
    return out.reshape(n * r, n * k)


@dataclass(frozen=True)
class HardRows:
    """Hard rows ``lower <= A x <= upper`` over ``x = [c_ddot, w]`` (unit-norm rows).

    Row 0 is the c_ddot row (scaling (32) merged with the action box), then
    N*J merged joint rows ((33), (34), and (35) in "paper" mode), then N*J
    torque rows (35, "exact" mode only), then N*J delta_u action-box rows.
    ``lower_names`` / ``upper_names`` (object arrays) name the binding source
    of each side, e.g. ``q_max[robot_0.j2]`` (position row binds) or
    ``qd_min[robot_1.base_x]`` (velocity row binds).
    """

    A: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    lower_names: np.ndarray
    upper_names: np.ndarray
    c_bounds: tuple[float, float]

    @property
    def n_rows(self) -> int:
        return int(self.A.shape[0])


@functools.lru_cache(maxsize=8)
def _name_tables(n_robots: int, n_joints: int, torque: bool) -> tuple[np.ndarray, np.ndarray]:
    """Row names (S, m) per side: entry [s, r] names row r when source s binds it."""
    labels = joint_labels(n_robots, n_joints)
    tables = []
    for side in ("min", "max"):
        c_row = [f"c_dot_{side}", f"c_ddot_{side}", f"c_ddot_{side}"]
        kin = [[f"{src}_{side}[{lab}]" for lab in labels] for src in _KIN_SOURCES]
        rest = ([f"tau_{side}[{lab}]" for lab in labels] if torque else []) + [
            f"du_{side}[{lab}]" for lab in labels
        ]
        table = np.array(
            [[c_row[s], *kin[s], *rest] for s in range(len(_KIN_SOURCES))], dtype=object
        )
        table.flags.writeable = False
        tables.append(table)
    return tables[0], tables[1]


def kinematic_bounds(state: ShieldState, params: CBFParams) -> tuple[np.ndarray, np.ndarray]:
    """Per-source qdd bounds (S, N, J) from (33), (34) and, in paper mode, (35)."""
    q, qd = state.q, state.qd
    lo = [-params.k1 * qd - params.k0 * (q - state.q_min),           # (33)
          -params.gamma_v * (qd + state.qd_max)]                     # (34)
    hi = [-params.k1 * qd + params.k0 * (state.q_max - q),
          params.gamma_v * (state.qd_max - qd)]
    if params.torque_rows == "paper":
        # eq. (5): componentwise M^-1(+-tau_max - h); M^-1 mixes joints, so
        # this is an approximation, kept for reproducing the paper.
        tau = (1.0 - params.torque_margin) * state.tau_max
        rhs = np.stack([tau - state.bias, -tau - state.bias], axis=-1)
        acc = np.linalg.solve(state.mass_matrix, rhs)                # (N, J, 2)
        lo.append(acc.min(axis=-1))
        hi.append(acc.max(axis=-1))
    return np.stack(lo), np.stack(hi)


def c_ddot_bounds(state: ShieldState, params: CBFParams) -> tuple[np.ndarray, np.ndarray]:
    """c_ddot bounds per source (2,): scaling ECBF (32), action box |c_ddot| <= c_ddot_max."""
    lo = np.array([-params.gamma_c * state.c_dot, -state.c_ddot_max])
    hi = np.array([params.gamma_c * (1.0 - state.c_dot), state.c_ddot_max])
    return lo, hi


def build_hard_rows(state: ShieldState, params: CBFParams, basis: np.ndarray) -> HardRows:
    """Assemble every hard row (32)-(35) and the action box over ``[c_ddot, w]``."""
    n, j = state.q.shape
    nj = n * j
    bd = block_diag(basis)                                           # d delta_u / d w
    torque = params.torque_rows == "exact"
    m = 1 + nj * (3 if torque else 2)
    A = np.zeros((m, 1 + bd.shape[1]))
    lower = np.empty(m)
    upper = np.empty(m)
    lo_src = np.zeros(m, dtype=np.intp)   # which source binds each side (see _name_tables)
    hi_src = np.zeros(m, dtype=np.intp)

    c_lo, c_hi = c_ddot_bounds(state, params)
    A[0, 0] = 1.0
    lo_src[0], hi_src[0] = np.argmax(c_lo), np.argmin(c_hi)
    lower[0], upper[0] = c_lo[lo_src[0]], c_hi[hi_src[0]]

    # Merged qdd rows (max of lowers, min of uppers): qdd = a + b c_ddot + B w.
    kin_lo, kin_hi = kinematic_bounds(state, params)
    kin_lo, kin_hi = kin_lo.reshape(-1, nj), kin_hi.reshape(-1, nj)
    rows = slice(1, 1 + nj)
    lo_src[rows], hi_src[rows] = np.argmax(kin_lo, axis=0), np.argmin(kin_hi, axis=0)
    a = state.clik_a.ravel()
    A[rows, 0] = state.clik_b.ravel()
    A[rows, 1:] = bd
    lower[rows], upper[rows] = kin_lo.max(axis=0) - a, kin_hi.min(axis=0) - a

    start = 1 + nj
    if torque:
        # (35) exact: tau = M qdd + h = M a + h + (M b) c_ddot + (M B) w.
        mass = state.mass_matrix
        offset = (np.einsum("nij,nj->ni", mass, state.clik_a) + state.bias).ravel()
        rows = slice(start, start + nj)
        A[rows, 0] = np.einsum("nij,nj->ni", mass, state.clik_b).ravel()
        A[rows, 1:] = block_diag(mass @ basis)
        tau = np.tile((1.0 - params.torque_margin) * state.tau_max, n)
        lower[rows], upper[rows] = -tau - offset, tau - offset
        start += nj

    # Action box on delta_u = B w (the env's action space).
    rows = slice(start, start + nj)
    A[rows, 1:] = bd
    du_max = np.tile(state.delta_u_max, n)
    lower[rows], upper[rows] = -du_max, du_max

    norm = np.linalg.norm(A, axis=1)
    scale = 1.0 / np.where(norm > ROW_NORM_FLOOR, norm, 1.0)
    lo_table, hi_table = _name_tables(n, j, torque)
    cols = np.arange(m)
    return HardRows(
        A=A * scale[:, None],
        lower=lower * scale,
        upper=upper * scale,
        lower_names=lo_table[lo_src, cols],
        upper_names=hi_table[hi_src, cols],
        c_bounds=(float(c_lo.max()), float(c_hi.min())),
    )


@dataclass(frozen=True)
class SafetyRow:
    """Safety ECBF (31): ``mu1 c_ddot + mu2 . delta_u + mu3 + s >= bound``, s >= 0.

    ``mu2`` is the paper's (N, J) gradient with respect to delta_u (eq. 25);
    ``coeff = [mu1, B^T mu2]`` is the same row over ``[c_ddot, w]``.
    ``bound = -gamma_F (F - F_min)``.
    """

    mu1: float
    mu2: np.ndarray
    mu3: float
    coeff: np.ndarray
    bound: float
    field: float
    margin: float

    def rate(self, c_ddot: float, delta_u: np.ndarray) -> float:
        """dF/dt for an action, by the affine form (25)."""
        return float(self.mu1 * c_ddot + np.sum(self.mu2 * delta_u) + self.mu3)

    def shortfall(self, c_ddot: float, delta_u: np.ndarray) -> float:
        """Slack the action needs in (31), >= 0."""
        return max(0.0, self.bound - self.rate(c_ddot, delta_u))


def safety_row(
    state: ShieldState,
    field: float,
    W0: np.ndarray,
    W1: np.ndarray,
    w: float,
    basis: np.ndarray,
    params: CBFParams,
) -> SafetyRow:
    """Coefficients mu1, mu2, mu3 of (25) from the field's endpoint-acceleration form.

    ``dF/dt = sum(W0 a0) + sum(W1 a1) + w`` with ``a_k = seg_jac_k qdd +
    seg_jdqd_k``, so ``dF/dt = g . qdd + const`` with g = sum_l W_k^T seg_jac_k.
    """
    g = np.einsum("nlx,nlxj->nj", W0, state.seg_jac0) + np.einsum(
        "nlx,nlxj->nj", W1, state.seg_jac1
    )
    const = float(np.sum(W0 * state.seg_jdqd0) + np.sum(W1 * state.seg_jdqd1) + w)
    mu1 = float(np.sum(g * state.clik_b))
    mu3 = float(np.sum(g * state.clik_a)) + const
    coeff = np.concatenate(([mu1], np.einsum("nj,njk->nk", g, basis).ravel()))
    margin = float(field - state.field_min)
    return SafetyRow(
        mu1=mu1, mu2=g, mu3=mu3, coeff=coeff, bound=-params.gamma_F * margin,
        field=float(field), margin=margin,
    )
