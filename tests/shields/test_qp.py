"""The QP of shields.qp: solver agreement, reduced vs unreduced form, checks, blocked rows."""

from __future__ import annotations

import math

import numpy as np
import pytest
import qpsolvers
import scipy.linalg
from shield_cases import J, N, random_field, random_state

from shields.barriers import BarrierRow, field_rate, field_rows
from shields.cbf import CBFParams, build_hard_rows, identity_basis, null_space_basis
from shields.qp import AUTHORITY_FLOOR, QpsolversSolve, build_qp, residual

SOLVERS = [s for s in ("piqp", "daqp", "osqp", "proxqp", "clarabel")
           if s in qpsolvers.available_solvers]


def make_qp(rng: np.random.Generator, *, reduced: bool = True, field_value: float = 33.5,
            policy_scale: float = 0.9, **state_kw):
    state = random_state(rng, **state_kw)
    params = CBFParams()
    basis = null_space_basis(state.task_jacobian) if reduced else identity_basis(N, J)
    fields = [field_rate(state, random_field(rng, field_value, scale=0.05)) for _ in range(3)]
    barriers = field_rows(state, *fields, basis, params)
    rows = build_hard_rows(state, params, basis)
    c_ddot = policy_scale * state.c_ddot_max
    delta_u = policy_scale * rng.normal(size=(N, J)) * state.delta_u_max
    equality = None if reduced else scipy.linalg.block_diag(*state.task_jacobian)
    qp = build_qp(rows, barriers, basis, c_ddot, delta_u, params, equality=equality)
    return state, basis, qp


def test_qp_shape_and_names() -> None:
    _, _, qp = make_qp(np.random.default_rng(0))
    m = qp.rows.n_rows
    assert qp.n_vars == 1 + N * (J - 6)
    assert qp.G.shape == (2 * m + 3, qp.n_vars) and qp.h.shape == (2 * m + 3,)
    assert list(qp.row_names[2 * m:]) == ["field", "robot_share", "lower_bound"]
    assert np.allclose(np.linalg.norm(qp.G, axis=1), 1.0)
    assert np.all(np.linalg.eigvalsh(qp.P) > 0.0)


#: Interior-point and active-set backends solve every QP of the batch; the first-order
#: ones (ADMM osqp, proximal proxqp) may stall (the filter then tries the next backend).
ROBUST = {"piqp", "daqp", "clarabel"}


@pytest.mark.parametrize("solver", SOLVERS)
def test_solvers_agree_and_meet_the_tolerance(solver: str) -> None:
    """Every installed backend gives daqp's (active-set, exact) solution, rows to 1e-8."""
    rng = np.random.default_rng(11)
    reference, other = QpsolversSolve("daqp"), QpsolversSolve(solver)
    n_qp, found, compared = 16, 0, 0
    for i in range(n_qp):
        _, _, qp = make_qp(rng, near_limits=i % 2 == 1, field_value=float(rng.uniform(33, 40)))
        x_ref, x = reference(qp), other(qp)
        if x_ref is None:  # infeasible: every robust backend must say so too
            assert x is None or solver not in ROBUST or residual(qp, x) > 1e-8, (solver, i)
            continue
        compared += 1
        assert x is not None or solver not in ROBUST, (solver, i)
        if x is None:
            continue
        found += 1
        assert residual(qp, x) <= 1e-8
        assert np.max(np.abs(x - x_ref) / (1.0 + np.abs(x_ref))) < 1e-6, (solver, i)
    assert compared >= n_qp // 2 and found >= compared // 2


def test_unreduced_form_gives_the_same_action() -> None:
    """25 unknowns + J delta_u = 0 (the paper's form) equals the null-space reduction."""
    solve = QpsolversSolve("piqp")
    compared = 0
    for seed in range(8):
        state, basis, qp_red = make_qp(np.random.default_rng(seed), near_limits=True,
                                       field_value=34.0)
        _, _, qp_full = make_qp(np.random.default_rng(seed), reduced=False, near_limits=True,
                                field_value=34.0)
        x_red, x_full = solve(qp_red), solve(qp_full)
        assert (x_red is None) == (x_full is None)
        if x_red is None:
            continue
        compared += 1
        du_red = np.einsum("njk,nk->nj", basis, x_red[1:].reshape(N, -1))
        du_full = x_full[1:].reshape(N, J)
        assert x_red[0] == pytest.approx(x_full[0], abs=1e-6)
        assert np.allclose(du_red, du_full, atol=1e-6)
    assert compared >= 4


@pytest.mark.parametrize(
    "bad", [None, np.full(7, np.nan), np.zeros(3), "text", np.full(7, np.inf)]
)
def test_residual_rejects_malformed_points(bad) -> None:
    _, _, qp = make_qp(np.random.default_rng(1))
    if bad is None:
        assert math.isinf(residual(qp, [None] * qp.n_vars))
    else:
        assert math.isinf(residual(qp, bad))


def test_residual_measures_distance() -> None:
    _, _, qp = make_qp(np.random.default_rng(2))
    x = np.zeros(qp.n_vars)
    x[0] = qp.rows.c_bounds[1] + 0.25  # c_ddot row has unit norm: distance 0.25
    assert residual(qp, x) >= 0.25 - 1e-12


def test_input_independent_rows_are_decided_not_dropped() -> None:
    """A barrier row with no authority (robots at rest in the gated field) is kept out of G
    when it holds and blocks the QP when it does not (never dropped)."""
    rng = np.random.default_rng(5)
    state = random_state(rng)
    params = CBFParams()
    basis = null_space_basis(state.task_jacobian)
    rows = build_hard_rows(state, params, basis)
    n_x = rows.A.shape[1]
    tiny = np.full(n_x, 0.1 * AUTHORITY_FLOOR / math.sqrt(n_x))
    met = BarrierRow("robot_share", tiny, offset=0.0, bound=-1.0, value=2.0)
    unmet = BarrierRow("robot_share", tiny, offset=0.0, bound=0.5, value=-1.0)
    zero = np.zeros(N * J).reshape(N, J)
    qp_met = build_qp(rows, [met], basis, 0.0, zero, params)
    qp_unmet = build_qp(rows, [unmet], basis, 0.0, zero, params)
    assert qp_met.blocked == () and "robot_share" not in qp_met.row_names
    assert qp_unmet.blocked == ("robot_share",)
    # the same row with authority is kept as a normalised row
    strong = BarrierRow("robot_share", np.eye(n_x)[0], offset=0.0, bound=0.5, value=-1.0)
    qp_strong = build_qp(rows, [strong], basis, 0.0, zero, params)
    assert qp_strong.row_names[-1] == "robot_share" and qp_strong.blocked == ()
