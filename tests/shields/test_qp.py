"""The QP of shields.qp: solver agreement, reduced vs unreduced form, checks, protective stop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import qpsolvers
import scipy.linalg
from shield_cases import J, N, random_field, random_state

from shields.cbf import (
    CBFParams,
    build_hard_rows,
    identity_basis,
    null_space_basis,
    safety_row,
)
from shields.qp import QpsolversSolve, build_qp, hard_residual, protective_stop

SOLVERS = [s for s in ("piqp", "daqp", "osqp", "proxqp", "clarabel")
           if s in qpsolvers.available_solvers]


def make_qp(rng: np.random.Generator, *, reduced: bool = True, field_value: float = 33.5,
            policy_scale: float = 0.9, **state_kw):
    state = random_state(rng, **state_kw)
    field = random_field(rng, field_value, scale=0.05)
    params = CBFParams()
    basis = null_space_basis(state.task_jacobian) if reduced else identity_basis(N, J)
    rows = build_hard_rows(state, params, basis)
    safety = safety_row(state, field.value, field.W0, field.W1, field.w, basis, params)
    c_ddot = policy_scale * state.c_ddot_max
    delta_u = policy_scale * rng.normal(size=(N, J)) * state.delta_u_max
    equality = None if reduced else scipy.linalg.block_diag(*state.task_jacobian)
    qp = build_qp(rows, safety, basis, c_ddot, delta_u, params, equality=equality)
    return state, basis, qp


def test_qp_shape_and_names() -> None:
    rng = np.random.default_rng(0)
    _, _, qp = make_qp(rng)
    assert qp.n_vars == 1 + N * (J - 6) + 1
    assert qp.G.shape == (qp.n_hard + 2, qp.n_vars) and qp.h.shape == (qp.n_hard + 2,)
    assert qp.row_names[qp.n_hard] == "safety" and qp.row_names[-1] == "slack_min"
    assert np.all(np.linalg.eigvalsh(qp.P) > 0.0)


#: Interior-point and active-set backends solve every QP of the batch; the
#: first-order ones (ADMM osqp, proximal proxqp) stall on some QPs with the
#: large exact slack penalty (the filter then falls back), so they are only
#: held to agree when they report a solution, on most of the batch.
ROBUST = {"piqp", "daqp", "clarabel"}


@pytest.mark.parametrize("solver", SOLVERS)
def test_solvers_agree_and_meet_the_tolerance(solver: str) -> None:
    """Every installed backend gives daqp's (active-set, exact) solution, hard rows to 1e-8."""
    rng = np.random.default_rng(11)
    reference, other = QpsolversSolve("daqp"), QpsolversSolve(solver)
    n_qp, found = 16, 0
    for i in range(n_qp):
        _, _, qp = make_qp(rng, near_limits=i % 2 == 1, field_value=float(rng.uniform(30, 40)))
        z_ref, z = reference(qp), other(qp)
        assert z_ref is not None
        assert z is not None or solver not in ROBUST, (solver, i)
        if z is None:
            continue
        found += 1
        assert hard_residual(qp, z) <= 1e-8
        assert np.max(np.abs(z - z_ref) / (1.0 + np.abs(z_ref))) < 1e-6, (solver, i)
    assert found >= n_qp // 2


def test_unreduced_form_gives_the_same_action() -> None:
    """25 unknowns + J delta_u = 0 (the paper's form) equals the null-space reduction."""
    solve = QpsolversSolve("piqp")
    for seed in range(6):
        sub = np.random.default_rng(seed)
        state, basis, qp_red = make_qp(sub, near_limits=True, field_value=34.0)
        _, _, qp_full = make_qp(np.random.default_rng(seed), reduced=False, near_limits=True,
                                field_value=34.0)
        z_red, z_full = solve(qp_red), solve(qp_full)
        n_x = qp_red.n_vars - 1
        du_red = np.einsum("njk,nk->nj", basis, z_red[1:n_x].reshape(N, -1))
        du_full = z_full[1:1 + N * J].reshape(N, J)
        assert z_red[0] == pytest.approx(z_full[0], abs=1e-6)
        assert np.allclose(du_red, du_full, atol=1e-6)


@pytest.mark.parametrize(
    "bad", [None, np.full(8, np.nan), np.zeros(3), "text", np.full(8, np.inf)]
)
def test_hard_residual_rejects_malformed_points(bad) -> None:
    _, _, qp = make_qp(np.random.default_rng(1))
    assert math.isinf(hard_residual(qp, bad)) if bad is not None else True
    if bad is None:
        assert math.isinf(hard_residual(qp, [None] * qp.n_vars))


def test_hard_residual_measures_distance() -> None:
    _, _, qp = make_qp(np.random.default_rng(2))
    z = np.zeros(qp.n_vars)
    z[0] = qp.rows.c_bounds[1] + 0.25  # c_ddot row has unit norm: distance 0.25
    assert hard_residual(qp, z) == pytest.approx(0.25, rel=1e-12)


def test_protective_stop_brakes_within_the_hard_rows() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        state, _, qp = make_qp(rng, near_limits=True)
        c_ddot, violation = protective_stop(qp.rows)
        z = np.zeros(qp.n_vars)
        z[0] = c_ddot
        assert violation == 0.0 and hard_residual(qp, z) <= 1e-12
        assert c_ddot >= -CBFParams().gamma_c * state.c_dot - 1e-15
        z[0] = c_ddot - 1e-6  # strongest braking: any harder violates a hard row
        assert hard_residual(qp, z) > 0.0


def test_protective_stop_minimises_the_worst_violation_when_empty() -> None:
    rng = np.random.default_rng(4)
    state = random_state(rng)
    q = state.q.copy()
    q[0, 0] = state.q_max[0] + 1.0          # past q_max: (33) wants qdd far below -0.5
    clik_b = state.clik_b.copy()
    clik_b[0, 0] = 0.3                      # ... which c_ddot braking only partly gives
    state = dataclasses.replace(state, q=q, clik_b=clik_b)
    params = CBFParams()
    rows = build_hard_rows(state, params, null_space_basis(state.task_jacobian))
    c_ddot, violation = protective_stop(rows)
    assert violation > 0.0
    c_lo, c_hi = rows.c_bounds
    assert c_lo <= c_ddot <= c_hi
    grid = np.linspace(c_lo, c_hi, 4001)
    worst = np.max(np.maximum(rows.A[:, :1] * grid - rows.upper[:, None],
                              rows.lower[:, None] - rows.A[:, :1] * grid), axis=0)
    assert violation == pytest.approx(max(worst.min(), 0.0), rel=1e-6, abs=1e-9)
