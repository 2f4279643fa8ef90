"""SafetyFilter end to end on synthetic states (no simulator), checked independently."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.optimize
from shield_cases import (
    DU_MAX,
    J,
    N,
    SyntheticField,
    field_rate,
    hard_violations,
    null_basis,
    null_projector,
    random_field,
    random_state,
)

from shields.cbf import CBFParams
from shields.errors import ShieldConfigError
from shields.filter import SafetyFilter
from shields.qp import ShieldQP

TOL = 1e-8


def worst(violations: dict[str, float]) -> float:
    return max(violations.values())


def max_rate(state, field: SyntheticField, params: CBFParams) -> float:
    """max dF/dt over the hard rows, by an LP written from DESIGN.md (scipy, own basis)."""
    basis = null_basis(state)                          # (N*J, n_w)
    b, a = state.clik_b.ravel(), state.clik_a.ravel()
    d_qdd = np.column_stack((b, basis))                # qdd = a + d_qdd @ x
    mass = scipy.linalg.block_diag(*state.mass_matrix)
    k0, k1, gv = params.k0, params.k1, params.gamma_v
    q, qd = state.q.ravel(), state.qd.ravel()
    qmin, qmax = np.tile(state.q_min, N), np.tile(state.q_max, N)
    vmax, tmax = np.tile(state.qd_max, N), np.tile(state.tau_max, N)
    up = np.minimum(-k1 * qd + k0 * (qmax - q), gv * (vmax - qd))
    lo = np.maximum(-k1 * qd - k0 * (q - qmin), -gv * (qd + vmax))
    bias = state.bias.ravel()
    du = np.column_stack((np.zeros(N * J), basis))
    A_ub = np.vstack((d_qdd, -d_qdd, mass @ d_qdd, -(mass @ d_qdd), du, -du))
    b_ub = np.concatenate((up - a, a - lo, tmax - mass @ a - bias, tmax + mass @ a + bias,
                           np.tile(DU_MAX, N), np.tile(DU_MAX, N)))
    c_lo = max(-params.gamma_c * state.c_dot, -state.c_ddot_max)
    c_hi = min(params.gamma_c * (1 - state.c_dot), state.c_ddot_max)
    g = np.einsum("nlx,nlxj->nj", field.W0, state.seg_jac0).ravel() + np.einsum(
        "nlx,nlxj->nj", field.W1, state.seg_jac1).ravel()
    bounds = [(c_lo, c_hi)] + [(None, None)] * basis.shape[1]
    res = scipy.optimize.linprog(-(g @ d_qdd), A_ub=A_ub, b_ub=b_ub, bounds=bounds,
                                 method="highs")
    assert res.status == 0
    return -res.fun + field_rate(state, field, state.clik_a)


def test_far_and_mild_changes_nothing() -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        state = random_state(rng)
        shield = SafetyFilter(field=random_field(rng, 60.0))
        delta_u = (null_basis(state) @ (0.05 * rng.normal(size=N * (J - 6)))).reshape(N, J)
        result = shield.filter(state, 0.1, delta_u)
        assert result.report.status == "optimal"
        assert result.report.correction < 1e-9
        assert result.report.active == ()
        assert isinstance(result.qp, ShieldQP) and result.report.fallback_reason is None


def test_delta_u_outside_the_null_space_is_projected() -> None:
    rng = np.random.default_rng(1)
    state = random_state(rng)
    shield = SafetyFilter(field=random_field(rng, 60.0))
    delta_u = 0.05 * rng.normal(size=(N, J))
    result = shield.filter(state, 0.1, delta_u)
    projected = (null_projector(state) @ delta_u.ravel()).reshape(N, J)
    assert np.allclose(result.delta_u, projected, atol=1e-9)
    removed = (delta_u - projected) / DU_MAX
    assert result.report.correction == pytest.approx(np.linalg.norm(removed), rel=1e-6)


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_filtered_action_keeps_every_hard_row(mode: str) -> None:
    """Random near-limit states, adversarial actions: hard rows hold to 1e-8 (own evaluation)."""
    rng = np.random.default_rng(2)
    params = CBFParams(torque_rows=mode)
    statuses = []
    for i in range(40):
        state = random_state(rng, near_limits=True)
        field = random_field(rng, float(rng.uniform(30.0, 40.0)), scale=0.05)
        shield = SafetyFilter(params, field=field)
        c_ddot = state.c_ddot_max * (1.0 if i % 2 else -1.0)
        delta_u = np.sign(rng.normal(size=(N, J))) * DU_MAX   # corners of the action box
        result = shield.filter(state, c_ddot, delta_u)
        statuses.append(result.report.status)
        viol = hard_violations(state, params, result.c_ddot, result.delta_u)
        if result.report.status == "fallback":
            assert np.all(result.delta_u == 0.0)
        else:
            assert worst(viol) < TOL, viol
            assert result.report.residual < TOL
        if result.report.status == "optimal":
            rate = field_rate(state, field, state.clik_a + state.clik_b * result.c_ddot
                              + result.delta_u)
            assert rate >= -params.gamma_F * (field.value - state.field_min) - 1e-7
    assert statuses.count("fallback") <= 2


def test_exact_mode_keeps_the_torque_limits_exactly() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        state = random_state(rng, near_limits=True)
        result = SafetyFilter(field=random_field(rng, 35.0)).filter(
            state, state.c_ddot_max, DU_MAX * np.sign(rng.normal(size=(N, J))))
        qdd = state.clik_a + state.clik_b * result.c_ddot + result.delta_u
        tau = np.einsum("nij,nj->ni", state.mass_matrix, qdd) + state.bias
        assert np.all(np.abs(tau) <= state.tau_max * (1 + 1e-10) + 1e-8)


def test_unsatisfiable_safety_row_is_relaxed_by_the_least_shortfall() -> None:
    rng = np.random.default_rng(4)
    params = CBFParams()
    for _ in range(5):
        state = random_state(rng)
        field = random_field(rng, 20.0, scale=0.05)       # far below F_min: row infeasible
        bound = -params.gamma_F * (field.value - state.field_min)
        shortfall = bound - max_rate(state, field, params)
        assert shortfall > 1.0
        result = SafetyFilter(params, field=field).filter(state, 0.0, np.zeros((N, J)))
        assert result.report.status == "relaxed"
        assert result.report.slack == pytest.approx(shortfall, rel=1e-6)
        assert "safety" in result.report.active
        assert worst(hard_violations(state, params, result.c_ddot, result.delta_u)) < TOL


def test_input_independent_safety_row() -> None:
    """A human walking into still robots: dF/dt does not depend on the action (mu = 0)."""
    rng = np.random.default_rng(5)
    state = random_state(rng)
    zeros = np.zeros((N, 8, 3))
    field = SyntheticField(value=state.field_min, W0=zeros, W1=zeros, w=-2.0)
    result = SafetyFilter(field=field).filter(state, 0.1, np.zeros((N, J)))
    assert result.report.status == "relaxed"
    assert result.report.slack == pytest.approx(2.0, rel=1e-9)
    assert result.report.correction < 1e-8  # nothing the robots do helps: keep the policy


def test_satisfiable_safety_row_binds_the_action() -> None:
    """At F = F_min with the policy lowering F, the filter keeps dF/dt >= 0 (rel. degree 1)."""
    rng = np.random.default_rng(6)
    state = random_state(rng)
    field = random_field(rng, state.field_min, scale=0.05)
    params = CBFParams()
    basis = null_basis(state)
    g = (np.einsum("nlx,nlxj->nj", field.W0, state.seg_jac0)
         + np.einsum("nlx,nlxj->nj", field.W1, state.seg_jac1)).ravel()
    push = -(basis @ (basis.T @ g)).reshape(N, J)          # steepest descent of F in null space
    delta_u = 0.5 * push / np.max(np.abs(push) / DU_MAX)
    result = SafetyFilter(params, field=field).filter(state, 0.0, delta_u)
    rate = field_rate(state, field, state.clik_a + state.clik_b * result.c_ddot + result.delta_u)
    assert result.report.status == "optimal" and "safety" in result.report.active
    assert rate >= -1e-9 and rate == pytest.approx(0.0, abs=1e-6)
    assert result.report.mu1 + 0.0 == pytest.approx(float(g @ state.clik_b.ravel()), rel=1e-9)


def _raise(qp):
    raise RuntimeError("backend crashed")


@pytest.mark.parametrize(
    "solve",
    [lambda qp: None, _raise, lambda qp: np.full(qp.n_vars, np.nan),
     lambda qp: np.full(qp.n_vars, 1e3), lambda qp: np.zeros(3)],
    ids=["none", "raises", "nan", "infeasible", "wrong_shape"],
)
def test_solver_failure_gives_the_protective_stop(solve) -> None:
    rng = np.random.default_rng(7)
    params = CBFParams()
    shield = SafetyFilter(params, solve=solve, field=random_field(rng, 40.0))
    for k in range(3):
        state = random_state(rng, near_limits=True)
        result = shield.filter(state, state.c_ddot_max, DU_MAX * np.ones((N, J)))
        report = result.report
        assert report.status == "fallback" and report.fallback_reason
        assert np.all(result.delta_u == 0.0)
        assert result.c_ddot >= -params.gamma_c * state.c_dot - 1e-15
        assert worst(hard_violations(state, params, result.c_ddot, result.delta_u)) < TOL
        # the strongest braking: a little harder leaves the hard rows
        harder = hard_violations(state, params, result.c_ddot - 1e-6, result.delta_u)
        assert worst(harder) > 0.0
        assert shield.counts["fallback"] == k + 1
    shield.reset()
    assert dict(shield.counts) == {"optimal": 0, "relaxed": 0, "fallback": 0}


def test_counts_report_and_hook() -> None:
    rng = np.random.default_rng(8)
    state = random_state(rng, c_dot=1.0)
    shield = SafetyFilter(field=random_field(rng, 60.0))
    c_ddot, delta_u = shield.control_hook(state, 2.0, np.zeros((N, J)))
    assert c_ddot == pytest.approx(0.0, abs=1e-9)                # (32): c_dot <= 1
    assert "c_dot_max" in shield.last.report.active
    info = shield.last.report.to_info()
    assert info["status"] == "optimal" and info["solver"] == "piqp"
    assert set(info) >= {"slack", "correction", "solve_time_s", "active", "field_margin"}
    assert shield.counts["optimal"] == 1
    assert not delta_u.flags.writeable


@pytest.mark.parametrize(
    "change",
    [{"q": np.zeros((N, J + 1))}, {"mass_matrix": np.full((N, J, J), np.nan)},
     {"c_dot": float("inf")}, {"dt": 0.5}],
)
def test_bad_state_raises(change) -> None:
    rng = np.random.default_rng(9)
    state = dataclasses.replace(random_state(rng), **change)
    with pytest.raises(ShieldConfigError):
        SafetyFilter(field=random_field(rng, 40.0)).filter(state, 0.0, np.zeros((N, J)))


def test_bad_action_raises() -> None:
    rng = np.random.default_rng(10)
    shield = SafetyFilter(field=random_field(rng, 40.0))
    with pytest.raises(ShieldConfigError):
        shield.filter(random_state(rng), 0.0, np.zeros((N, J - 1)))
    with pytest.raises(ShieldConfigError):
        shield.filter(random_state(rng), float("nan"), np.zeros((N, J)))


def test_default_field_gives_the_affine_rate() -> None:
    """With shields.field, mu1 c_ddot + mu2 . delta_u + mu3 is the field's own rate."""
    field_mod = pytest.importorskip("shields.field")
    rng = np.random.default_rng(12)
    state = random_state(rng, human_p=rng.normal(size=(15, 3)) + 1.0)
    state = dataclasses.replace(state, field_min=0.0)
    result = SafetyFilter().filter(state, 0.3, np.zeros((N, J)))
    fe = field_mod.evaluate_field(state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1,
                                  state.human_p, state.human_v, state.human_a,
                                  m_h=state.m_h, f_min=state.f_min)
    qdd = state.clik_a + state.clik_b * result.c_ddot + result.delta_u
    a0 = np.einsum("nlxj,nj->nlx", state.seg_jac0, qdd) + state.seg_jdqd0
    a1 = np.einsum("nlxj,nj->nlx", state.seg_jac1, qdd) + state.seg_jdqd1
    rep = result.report
    rate = rep.mu1 * result.c_ddot + np.sum(rep.mu2 * result.delta_u) + rep.mu3
    assert rate == pytest.approx(fe.rate(a0, a1), rel=1e-9, abs=1e-9)
    assert rep.field == pytest.approx(fe.value)
