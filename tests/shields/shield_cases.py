"""Synthetic ShieldStates and an independent evaluation of the shield's rows.

Nothing here reuses the row builders of shields.cbf: the checks below are
written from DESIGN.md section 3 directly, so they can catch builder bugs.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from shields.params import CBFParams
from shields.state import ShieldState

N, J, L, N_O = 3, 8, 8, 15
Q_MIN = np.array([-30, -30, -2.97, -3.00, -1.57, -3.70, -2.27, -44.0])
Q_MAX = np.array([30, 30, 2.97, 1.13, 1.40, 3.70, 2.27, 50.0])
QD_MAX = np.array([2, 2, 2.4, 2.8, 3.0, 7.85, 6.5, 9.5])
TAU_MAX = np.array([500, 500, 877, 1460, 558, 46, 58, 46.0])
DU_MAX = np.array([0.5, 0.5, 20, 20, 20, 35, 45, 45.0])
LINK_MASS = np.array([600.0, 600.0, 60.0, 40.0, 20.0, 5.0, 3.0, 1.0])
C_DDOT_MAX = 5.0
BRAKE_RATE = 1.5  # 1/s, |qd| <= BRAKE_RATE * distance to the limit
FIELD_MIN = 33.0


@dataclass(frozen=True)
class SyntheticField:
    """A field evaluation in the affine form dF/dt = sum(W0 a0) + sum(W1 a1) + w."""

    value: float
    W0: np.ndarray
    W1: np.ndarray
    w: float

    def __call__(self, state: ShieldState) -> SyntheticField:
        return self


def random_state(
    rng: np.random.Generator, *, near_limits: bool = False, **overrides
) -> ShieldState:
    """A plausible random state: SPD mass matrices, full-rank task Jacobians, mild drift."""
    span = Q_MAX - Q_MIN
    lo, hi, v = (0.02, 0.98, 0.9) if near_limits else (0.3, 0.7, 0.1)
    q = Q_MIN + span * rng.uniform(lo, hi, (N, J))
    # Velocities that the position ECBF (rate ~5 1/s) and the torque limits can still brake.
    toward_max = np.minimum(v * QD_MAX, BRAKE_RATE * (Q_MAX - q))
    toward_min = np.minimum(v * QD_MAX, BRAKE_RATE * (q - Q_MIN))
    qd = rng.uniform(-toward_min, toward_max)
    coupling = rng.normal(size=(N, J, J)) * np.sqrt(LINK_MASS)[None, :, None] * 0.1
    mass = coupling @ np.swapaxes(coupling, 1, 2) + np.diag(LINK_MASS)
    state = ShieldState(
        q=q, qd=qd, c=float(rng.uniform(0, 10)), c_dot=float(rng.uniform(0.2, 1.0)),
        clik_a=0.02 * rng.normal(size=(N, J)) * DU_MAX / DU_MAX.max(),
        clik_b=0.02 * rng.normal(size=(N, J)),
        task_jacobian=rng.normal(size=(N, 6, J)),
        seg_p0=rng.normal(size=(N, L, 3)), seg_p1=rng.normal(size=(N, L, 3)),
        seg_v0=0.1 * rng.normal(size=(N, L, 3)), seg_v1=0.1 * rng.normal(size=(N, L, 3)),
        seg_jac0=rng.normal(size=(N, L, 3, J)), seg_jac1=rng.normal(size=(N, L, 3, J)),
        seg_jdqd0=0.1 * rng.normal(size=(N, L, 3)), seg_jdqd1=0.1 * rng.normal(size=(N, L, 3)),
        human_p=rng.normal(size=(N_O, 3)) + 10.0, human_v=np.zeros((N_O, 3)),
        human_a=np.zeros((N_O, 3)),
        mass_matrix=mass, bias=0.05 * TAU_MAX * rng.normal(size=(N, J)),
        q_min=Q_MIN, q_max=Q_MAX, qd_max=QD_MAX, tau_max=TAU_MAX,
        field_min=FIELD_MIN, dt=0.01, c_ddot_max=C_DDOT_MAX, delta_u_max=DU_MAX,
    )
    return replace(state, **overrides)


def random_field(rng: np.random.Generator, value: float, scale: float = 1e-3) -> SyntheticField:
    return SyntheticField(value=value, W0=scale * rng.normal(size=(N, L, 3)),
                          W1=scale * rng.normal(size=(N, L, 3)), w=float(scale * rng.normal()))


def null_projector(state: ShieldState) -> np.ndarray:
    """Block-diagonal projector onto null(J_i), (N*J, N*J), via the pseudo-inverse."""
    blocks = [np.eye(J) - np.linalg.pinv(jac) @ jac for jac in state.task_jacobian]
    return scipy.linalg.block_diag(*blocks)


def null_basis(state: ShieldState) -> np.ndarray:
    """An orthonormal null basis from scipy (not the shield's SVD), (N*J, N*(J-6))."""
    return scipy.linalg.block_diag(*[scipy.linalg.null_space(jac) for jac in state.task_jacobian])


def field_rate(state: ShieldState, field: SyntheticField, qdd: np.ndarray) -> float:
    """dF/dt by the affine form, from endpoint accelerations a_k = J_k qdd + Jdot_k qd."""
    a0 = np.einsum("nlxj,nj->nlx", state.seg_jac0, qdd) + state.seg_jdqd0
    a1 = np.einsum("nlxj,nj->nlx", state.seg_jac1, qdd) + state.seg_jdqd1
    return float(np.sum(field.W0 * a0) + np.sum(field.W1 * a1) + field.w)


def hard_violations(
    state: ShieldState, params: CBFParams, c_ddot: float, delta_u: np.ndarray
) -> dict[str, float]:
    """Worst violation per hard-row family, each divided by its row norm in (c_ddot, w).

    The row norm of a quantity y = y_c c_ddot + Y delta_u (delta_u in the null
    space, projector Pn) is sqrt(y_c^2 + diag(Y Pn Y^T)); "null_space" is the
    plain |J delta_u|.
    """
    proj = null_projector(state)
    qdd = state.clik_a + state.clik_b * c_ddot + delta_u
    b = state.clik_b.ravel()
    kin_norm = np.sqrt(b**2 + np.diag(proj)).reshape(N, J)
    k0, k1, gv = params.k0, params.k1, params.gamma_v
    upper = [-k1 * state.qd + k0 * (state.q_max - state.q)]
    lower = [-k1 * state.qd - k0 * (state.q - state.q_min)]
    upper.append(gv * (state.qd_max - state.qd))
    lower.append(-gv * (state.qd + state.qd_max))
    if params.torque_rows == "paper":
        minv = np.linalg.inv(state.mass_matrix)
        acc_p = np.einsum("nij,nj->ni", minv, state.tau_max - state.bias)
        acc_m = np.einsum("nij,nj->ni", minv, -state.tau_max - state.bias)
        upper.append(np.maximum(acc_p, acc_m))
        lower.append(np.minimum(acc_p, acc_m))
    out = {
        "qdd": float(np.max([np.max((qdd - u) / kin_norm) for u in upper]
                            + [np.max((lo - qdd) / kin_norm) for lo in lower])),
        "c_ddot": max(-state.c_dot / state.dt - c_ddot,
                      c_ddot - params.gamma_c * (1 - state.c_dot),
                      abs(c_ddot) - state.c_ddot_max),
        "delta_u": float(np.max((np.abs(delta_u) - state.delta_u_max)
                                / np.sqrt(np.diag(proj)).reshape(N, J))),
        "null_space": float(np.max(np.abs(np.einsum("nij,nj->ni", state.task_jacobian, delta_u)))),
    }
    if params.torque_rows == "exact":
        tau = np.einsum("nij,nj->ni", state.mass_matrix, qdd) + state.bias
        mass = scipy.linalg.block_diag(*state.mass_matrix)
        tau_c = mass @ b
        tau_norm = np.sqrt(tau_c**2 + np.diag(mass @ proj @ mass.T)).reshape(N, J)
        out["tau"] = float(np.max((np.abs(tau) - state.tau_max) / tau_norm))
    return out
