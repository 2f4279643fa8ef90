"""CBFParams validation and the constraint rows of shields.cbf (eqs. 31-36)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import qpsolvers
from shield_cases import DU_MAX, J, N, random_field, random_state

from shields.cbf import (
    POSITION_STEP_LIMIT,
    CBFParams,
    block_diag,
    build_hard_rows,
    identity_basis,
    joint_labels,
    null_space_basis,
    safety_row,
)
from shields.errors import ShieldConfigError


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


@pytest.mark.parametrize(
    "change",
    [
        {"gamma_F": -1.0}, {"gamma_c": 0.0}, {"k0": float("nan")}, {"gamma_v": float("inf")},
        {"delta1": "1"}, {"slack_penalty": True}, {"torque_rows": "approx"},
        {"k0": 100.0, "k1": 1.0},  # complex roots
    ],
)
def test_bad_params_raise(change: dict) -> None:
    with pytest.raises(ShieldConfigError):
        CBFParams(**change)


def test_unknown_solver_lists_installed_ones() -> None:
    with pytest.raises(ShieldConfigError) as err:
        CBFParams(solver="no_such_solver")
    for name in qpsolvers.available_solvers:
        assert name in str(err.value)


def test_defaults_are_paper_weights_and_step_safe() -> None:
    params = CBFParams()
    assert params.delta1 == params.delta2 == 1.0
    assert params.torque_rows == "exact" and params.solver == "piqp"
    params.check_period(0.01)
    with pytest.raises(ShieldConfigError):
        params.check_period(0.2)  # gamma * dt > 1
    with pytest.raises(ShieldConfigError):
        dataclasses.replace(params, k0=1e4, k1=200.0).check_period(0.01)


def test_held_step_keeps_joint_and_scaling_bounds(rng: np.random.Generator) -> None:
    """qdd held at a bound of (32)-(34) for dt keeps the next state inside (DESIGN sec. 3)."""
    params, dt = CBFParams(), 0.01
    lam = params.position_roots[0]
    e = rng.uniform(0.0, 1.0, 10_000)                   # distance to q_max
    ed = rng.uniform(0.0, 3.0, e.size) - lam * e        # e' with e' + lam e >= 0
    qdd = -params.k1 * (-ed) + params.k0 * e            # (33) upper bound, qd = -e'
    e_next = e + dt * ed - 0.5 * dt**2 * qdd
    ed_next = ed - dt * qdd
    assert e_next.min() >= 0.0 and (ed_next + lam * e_next).min() >= -1e-12
    qd = rng.uniform(-2.0, 2.0, 1000)
    assert np.all(qd + dt * params.gamma_v * (2.0 - qd) <= 2.0 + 1e-12)  # (34)
    c_dot = rng.uniform(0.0, 1.0, 1000)
    assert np.all(c_dot + dt * -params.gamma_c * c_dot >= 0.0)             # (32)
    assert np.all(c_dot + dt * params.gamma_c * (1 - c_dot) <= 1.0 + 1e-12)
    assert POSITION_STEP_LIMIT == pytest.approx(0.618, abs=1e-3)


def test_null_space_basis_is_orthonormal_and_in_the_kernel(rng: np.random.Generator) -> None:
    jac = rng.normal(size=(N, 6, J))
    basis = null_space_basis(jac)
    assert basis.shape == (N, J, J - 6)
    assert np.allclose(jac @ basis, 0.0, atol=1e-12)
    assert np.allclose(np.swapaxes(basis, 1, 2) @ basis, np.eye(J - 6), atol=1e-12)
    singular = jac.copy()
    singular[0, 5] = singular[0, 4]  # rank 5: still a valid (conservative) basis
    assert np.allclose(singular @ null_space_basis(singular), 0.0, atol=1e-12)


def test_block_diag_matches_scipy(rng: np.random.Generator) -> None:
    import scipy.linalg

    blocks = rng.normal(size=(3, 4, 2))
    assert np.array_equal(block_diag(blocks), scipy.linalg.block_diag(*blocks))


def test_joint_labels() -> None:
    labels = joint_labels(2, 8)
    assert labels[0] == "robot_0.base_x" and labels[9] == "robot_1.base_y"
    assert labels[-1] == "robot_1.j6"


def test_safety_row_matches_the_affine_field_rate(rng: np.random.Generator) -> None:
    """mu1 c_ddot + mu2 . delta_u + mu3 equals dF/dt from the endpoint accelerations."""
    state = random_state(rng)
    field = random_field(rng, 40.0, scale=1.0)
    basis = null_space_basis(state.task_jacobian)
    row = safety_row(state, field.value, field.W0, field.W1, field.w, basis, CBFParams())
    for _ in range(5):
        c_ddot, delta_u = rng.normal(), rng.normal(size=(N, J))
        qdd = state.clik_a + state.clik_b * c_ddot + delta_u
        a0 = np.einsum("nlxj,nj->nlx", state.seg_jac0, qdd) + state.seg_jdqd0
        a1 = np.einsum("nlxj,nj->nlx", state.seg_jac1, qdd) + state.seg_jdqd1
        expected = np.sum(field.W0 * a0) + np.sum(field.W1 * a1) + field.w
        assert row.rate(c_ddot, delta_u) == pytest.approx(expected, rel=1e-12, abs=1e-12)
        w = rng.normal(size=(N, J - 6))
        du = np.einsum("njk,nk->nj", basis, w)
        x = np.concatenate(([c_ddot], w.ravel()))
        assert row.coeff @ x + row.mu3 == pytest.approx(row.rate(c_ddot, du), rel=1e-12)
    assert row.bound == pytest.approx(-CBFParams().gamma_F * (40.0 - state.field_min))


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_hard_rows_are_normalised_and_named(rng: np.random.Generator, mode: str) -> None:
    state = random_state(rng, near_limits=True)
    params = CBFParams(torque_rows=mode)
    rows = build_hard_rows(state, params, null_space_basis(state.task_jacobian))
    assert rows.n_rows == 1 + N * J * (3 if mode == "exact" else 2)
    assert np.allclose(np.linalg.norm(rows.A, axis=1), 1.0)
    assert np.all(rows.lower <= rows.upper)
    assert rows.upper_names[0] in ("c_dot_max", "c_ddot_max")
    assert rows.upper_names[1].endswith("[robot_0.base_x]")
    assert rows.lower_names[-1] == "du_min[robot_2.j6]"
    if mode == "exact":
        assert rows.upper_names[1 + N * J] == "tau_max[robot_0.base_x]"
    else:
        assert any(name.startswith("qdd_") for name in rows.upper_names)


def test_merged_row_is_the_tightest_source(rng: np.random.Generator) -> None:
    """A joint at high speed toward its max gets the velocity row, one near q_max the position."""
    state = random_state(rng)
    qd, q = state.qd.copy(), state.q.copy()
    qd[0, 2] = 0.99 * state.qd_max[2]
    q[1, 3] = state.q_max[3] - 1e-3
    qd[1, 3] = 0.0
    state = dataclasses.replace(state, q=q, qd=qd)
    rows = build_hard_rows(state, CBFParams(), identity_basis(N, J))
    assert rows.upper_names[1 + 2] == "qd_max[robot_0.j1]"
    assert rows.upper_names[1 + J + 3] == "q_max[robot_1.j2]"
    # With the identity basis the row of joint k is [b_k, e_k] / norm: check its bound.
    params = CBFParams()
    k = 1 + J + 3
    norm = np.hypot(state.clik_b[1, 3], 1.0)
    expected = params.k0 * 1e-3 - state.clik_a[1, 3]
    assert rows.upper[k] * norm == pytest.approx(expected, rel=1e-9)
    assert rows.upper[1 + 2 * N * J + 5] * 1.0 == pytest.approx(DU_MAX[5])
