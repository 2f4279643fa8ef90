"""The hard rows of the shield QP: joint positions, velocities, torques, scaling (32-36).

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
from dataclasses import dataclass

import numpy as np

from shields.params import POSITION_STEP_LIMIT, TORQUE_MODES, CBFParams, TorqueRows
from shields.state import ShieldState

__all__ = [
    "POSITION_STEP_LIMIT", "TORQUE_MODES", "CBFParams", "HardRows", "TorqueRows",
    "build_hard_rows", "joint_labels", "null_space_basis",
]

ARM_JOINT_NAMES: tuple[str, ...] = ("base_x", "base_y", "j1", "j2", "j3", "j4", "j5", "j6")
#: A coefficient row shorter than this is "input independent": left unscaled.
ROW_NORM_FLOOR = 1e-12

# Row sources of the merged per-joint kinematic row, in stacking order.
_KIN_SOURCES = ("q", "qd", "qdd")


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
    """c_ddot bounds per source (2,): scaling rows (32), action box |c_ddot| <= c_ddot_max.

    The lower side is (32) in sampled form, c_dot + c_ddot dt >= 0: exact for the held
    step, and it lets the plan stop within one tick where the torques allow. The upper
    side keeps the ECBF, gamma_c (1 - c_dot), for a smooth return to the nominal speed.
    """
    lo = np.array([-state.c_dot / state.dt, -state.c_ddot_max])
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
