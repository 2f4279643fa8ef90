"""CBFParams validation and the hard rows of shields.cbf (eqs. 32-36)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import qpsolvers
from shield_cases import DU_MAX, J, N, random_state

from shields.cbf import (
    POSITION_STEP_LIMIT,
    CBFParams,
    block_diag,
    build_hard_rows,
    identity_basis,
    joint_labels,
    null_space_basis,
)
from shields.errors import ShieldConfigError
from shields.params import ClearanceParams, StopParams


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


@pytest.mark.parametrize(
    "change",
    [
        {"gamma_F": -1.0}, {"gamma_c": 0.0}, {"k0": float("nan")}, {"gamma_v": float("inf")},
        {"delta1": "1"}, {"field_accel_bound": True}, {"torque_rows": "approx"},
        {"k0": 100.0, "k1": 1.0},  # complex roots
        {"max_control_period": 0.0}, {"torque_margin": 1.0}, {"clearance": {"minimum": 1}},
        {"stop": None},
    ],
)
def test_bad_params_raise(change: dict) -> None:
    with pytest.raises(ShieldConfigError):
        CBFParams(**change)


@pytest.mark.parametrize(
    ("kind", "change"),
    [
        (ClearanceParams, {"decel": 0.0}), (ClearanceParams, {"minimum": -0.1}),
        (ClearanceParams, {"max_rows": 0}), (ClearanceParams, {"gamma": float("nan")}),
        (StopParams, {"release_time": -1.0}), (StopParams, {"rest_speed": float("inf")}),
    ],
)
def test_bad_nested_params_raise(kind, change: dict) -> None:
    with pytest.raises(ShieldConfigError, match=next(iter(change))):
        kind(**change)


def test_unknown_solver_lists_installed_ones() -> None:
    with pytest.raises(ShieldConfigError) as err:
        CBFParams(solver="no_such_solver")
    for name in qpsolvers.available_solvers:
        assert name in str(err.value)


def test_defaults_are_paper_weights_and_step_safe() -> None:
    params = CBFParams()
    assert params.delta1 == params.delta2 == 1.0
    assert params.torque_rows == "exact" and params.solver == "daqp"
    assert params.solvers[0] == "daqp" and len(set(params.solvers)) == len(params.solvers)
    for dt in (0.001, 0.01, 0.02):
        params.check_period(dt)
    for dt in (0.025, 0.05, 0.1):  # slower than the certified 50 Hz
        with pytest.raises(ShieldConfigError, match="certifies"):
            params.check_period(dt)
    with pytest.raises(ShieldConfigError, match="gamma_v"):
        dataclasses.replace(params, gamma_v=100.0).check_period(0.02)  # gamma * dt > 1
    with pytest.raises(ShieldConfigError, match="position ECBF"):
        dataclasses.replace(params, k0=1e4, k1=200.0).check_period(0.01)
    assert params.sampling_margin(0.01) == pytest.approx(0.5 * 200.0 * 1e-4)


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
    assert np.all(c_dot + dt * (-c_dot / dt) >= -1e-15)                    # (32), sampled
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
