"""The safety barriers of the shield as linear rows over the reduced input x = [c_ddot, w].

Every barrier b(state) is kept by an exponential CBF (eq. 12), ``db/dt >= -gamma b``,
and db/dt is affine in the joint acceleration qdd = clik_a + clik_b c_ddot + B w, so each
is one row ``coeff . x + offset >= bound`` (docs/SHIELD.md has the math):

- ``field`` (31): dF/dt >= -gamma_F (F - F_min - eps), the paper's row (human moving).
- ``robot_share`` (31r): the robots' share of dF/dt (the rate with the human frozen,
  DESIGN.md 5) >= -gamma_F (F - F_min - eps), with the real F: where the human pushes F
  below F_min the robots' own motion must raise it.
- ``lower_bound`` (31b): the same ECBF on F-hat, the field with the speed gate removed
  (m = 1) and the human frozen. F-hat <= F-bar wherever it matters (C.1), and its rate
  depends on qdd at every speed, rest included (sech^2(0) = 1), where the gated field's
  does not (m(0) = m'(0) = 0): keeping F-hat >= F_min + eps is what stops robots from
  creeping towards a person and restarting beside one.
- ``clearance[...]`` (31c): per close capsule pair, the braking barrier
  h_c = c - c_min - v^2 / (2 a), v the robots' closing speed (shields.clearance).

eps = CBFParams.sampling_margin(dt) covers the zero-order hold between ticks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shields.clearance import Clearances
from shields.params import CBFParams
from shields.state import ShieldState


@dataclass(frozen=True)
class BarrierRow:
    """``coeff . x + offset >= bound`` over x = [c_ddot, w]: one barrier's ECBF row.

    Attributes:
        name: "field", "robot_share", "lower_bound" or "clearance[...]".
        coeff: d(rate)/dx, (n_x,).
        offset: the barrier's rate at x = 0.
        bound: -gamma * (value - margin), the least rate the ECBF allows.
        value: the barrier's value (F - F_min for the field rows, h_c in m).
    """

    name: str
    coeff: np.ndarray
    offset: float
    bound: float
    value: float

    def rate(self, x: np.ndarray) -> float:
        return float(self.coeff @ x + self.offset)

    def shortfall(self, x: np.ndarray) -> float:
        """How much rate x lacks, >= 0."""
        return max(0.0, self.bound - self.rate(x))


@dataclass(frozen=True)
class FieldRate:
    """dF/dt = g . qdd + const for one field evaluation (eq. 25 before the reduction).

    ``dF/dt = sum(W0 a0) + sum(W1 a1) + w`` with a_k = seg_jac_k qdd + seg_jdqd_k gives
    g = sum_l W_k^T seg_jac_k (N, J) and const = sum W_k seg_jdqd_k + w.
    """

    value: float
    g: np.ndarray
    const: float

    def at(self, qdd: np.ndarray) -> float:
        """dF/dt for the joint accelerations qdd (N, J)."""
        return float(np.sum(self.g * qdd) + self.const)

    def mu(self, state: ShieldState) -> tuple[float, np.ndarray, float]:
        """(mu1, mu2, mu3) of eq. 25: dF/dt = mu1 c_ddot + mu2 . delta_u + mu3."""
        return (float(np.sum(self.g * state.clik_b)), self.g,
                float(np.sum(self.g * state.clik_a)) + self.const)

    def row(self, name: str, state: ShieldState, basis: np.ndarray, bound: float,
            value: float) -> BarrierRow:
        """This rate as a row over x = [c_ddot, w] (delta_u = B w)."""
        mu1, g, mu3 = self.mu(state)
        coeff = np.concatenate(([mu1], np.einsum("nj,njk->nk", g, basis).ravel()))
        return BarrierRow(name, coeff, mu3, bound, value)


def field_rate(state: ShieldState, fe) -> FieldRate:
    """The :class:`FieldRate` of a field evaluation (``shields.field.FieldEvaluation``)."""
    g = np.einsum("nlx,nlxj->nj", fe.W0, state.seg_jac0) + np.einsum(
        "nlx,nlxj->nj", fe.W1, state.seg_jac1)
    const = float(np.sum(fe.W0 * state.seg_jdqd0) + np.sum(fe.W1 * state.seg_jdqd1) + fe.w)
    return FieldRate(float(fe.value), g, const)


def field_rows(
    state: ShieldState,
    total: FieldRate,
    frozen: FieldRate,
    lower: FieldRate,
    basis: np.ndarray,
    params: CBFParams,
) -> list[BarrierRow]:
    """The rows (31), (31r), (31b) (see the module docstring)."""
    eps = params.sampling_margin(state.dt)
    margin = total.value - state.field_min
    lower_margin = lower.value - state.field_min
    bound = -params.gamma_F * (margin - eps)
    return [
        total.row("field", state, basis, bound, margin),
        frozen.row("robot_share", state, basis, bound, margin),
        lower.row("lower_bound", state, basis, -params.gamma_F * (lower_margin - eps),
                  lower_margin),
    ]


def clearance_barrier(clr: Clearances, params: CBFParams) -> np.ndarray:
    """h_c = c - c_min - v+^2 / (2 a) of every pair, v+ the robots' closing speed."""
    p = params.clearance
    closing = np.maximum(-clr.robot_rate, 0.0)
    return clr.clearance - p.minimum - closing * closing / (2.0 * p.decel)


def clearance_rows(
    state: ShieldState, clr: Clearances | None, basis: np.ndarray, params: CBFParams,
) -> list[BarrierRow]:
    """The rows (31c) of the closest pairs (at most ``ClearanceParams.max_rows``).

    d h_c / dt = c_dot_r + (v+ / a) c_ddot_r with c_ddot_r >= n . p_ddot (curvature
    dropped, see shields.clearance), so the row is linear in qdd through the closest
    point's Jacobian.
    """
    if clr is None:
        return []
    p = params.clearance
    h = clearance_barrier(clr, params)
    candidates = np.flatnonzero(clr.clearance < p.horizon)
    if candidates.size == 0:
        return []
    chosen = candidates[np.argsort(h[candidates], kind="stable")[: p.max_rows]]
    n, j = state.q.shape
    rows = []
    for k in chosen:
        i = int(clr.robot[k])
        gain = max(-float(clr.robot_rate[k]), 0.0) / p.decel
        g = np.zeros((n, j))
        g[i] = gain * clr.robot_jacobian[k]
        const = float(clr.robot_rate[k] + gain * clr.robot_drift[k])
        rate = FieldRate(float(h[k]), g, const)
        name = f"clearance[robot_{i}.seg{int(clr.segment[k])}|bone{int(clr.bone[k])}]"
        rows.append(rate.row(name, state, basis, -p.gamma * float(h[k]), float(h[k])))
    return rows
