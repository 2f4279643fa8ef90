"""SafetyFilter end to end on synthetic states (no simulator), checked independently."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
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

from shields.errors import ShieldConfigError
from shields.filter import FieldSet, SafetyFilter
from shields.params import CBFParams
from shields.qp import QpsolversSolve, ShieldQP

TOL = 1e-8


def worst(violations: dict[str, float]) -> float:
    return max(violations.values())


def same(field: SyntheticField):
    """fields= injection: the same synthetic field for the real, frozen and ungated ones."""
    return lambda state: FieldSet(field, field, field)


def barrier_rates_hold(state, field, params, c_ddot, delta_u) -> bool:
    """The field barriers (31), (31r), (31b) at the action, written from docs/SHIELD.md."""
    eps = params.sampling_margin(state.dt)
    rate = field_rate(state, field, state.clik_a + state.clik_b * c_ddot + delta_u)
    return rate >= -params.gamma_F * (field.value - state.field_min - eps) - 1e-7


def brake_torques(state, qdd) -> np.ndarray:
    return np.einsum("nij,nj->ni", state.mass_matrix, qdd) + state.bias


def test_far_and_mild_changes_nothing() -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        state = random_state(rng)
        shield = SafetyFilter(fields=same(random_field(rng, 60.0)))
        delta_u = (null_basis(state) @ (0.05 * rng.normal(size=N * (J - 6)))).reshape(N, J)
        result = shield.filter(state, 0.1, delta_u)
        assert result.report.status == "optimal"
        assert result.report.correction < 1e-9
        assert result.report.active == ()
        assert isinstance(result.qp, ShieldQP) and result.report.reason is None
        assert not result.command.protective_stop


def test_delta_u_outside_the_null_space_is_projected() -> None:
    rng = np.random.default_rng(1)
    state = random_state(rng)
    shield = SafetyFilter(fields=same(random_field(rng, 60.0)))
    delta_u = 0.05 * rng.normal(size=(N, J))
    result = shield.filter(state, 0.1, delta_u)
    projected = (null_projector(state) @ delta_u.ravel()).reshape(N, J)
    assert np.allclose(result.delta_u, projected, atol=1e-9)
    removed = (delta_u - projected) / DU_MAX
    assert result.report.correction == pytest.approx(np.linalg.norm(removed), rel=1e-6)


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_filtered_action_keeps_every_row_or_brakes(mode: str) -> None:
    """Random near-limit states, adversarial actions: a QP point meets every hard row to
    1e-8 and every field barrier (own evaluation); otherwise the brake is applied."""
    rng = np.random.default_rng(2)
    params = CBFParams(torque_rows=mode)
    statuses = []
    for i in range(40):
        state = random_state(rng, near_limits=True)
        field = random_field(rng, float(rng.uniform(33.5, 40.0)), scale=0.05)
        shield = SafetyFilter(params, fields=same(field))
        c_ddot = state.c_ddot_max * (1.0 if i % 2 else -1.0)
        delta_u = np.sign(rng.normal(size=(N, J))) * DU_MAX   # corners of the action box
        result = shield.filter(state, c_ddot, delta_u)
        statuses.append(result.report.status)
        if result.report.status == "optimal":
            viol = hard_violations(state, params, result.c_ddot, result.delta_u)
            assert worst(viol) < TOL, viol
            assert result.report.residual < TOL
            assert barrier_rates_hold(state, field, params, result.c_ddot, result.delta_u)
        else:
            qdd = state.clik_a + state.clik_b * result.c_ddot + result.delta_u
            lam = -qdd / np.where(state.qd == 0.0, 1.0, state.qd)
            assert np.allclose(lam[state.qd != 0.0], lam[state.qd != 0.0].flat[0])
            assert result.command.protective_stop and result.report.status in ("stopped", "relaxed")
    assert statuses.count("optimal") >= 20


def test_exact_mode_keeps_the_torque_limits_exactly() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        state = random_state(rng, near_limits=True)
        result = SafetyFilter(fields=same(random_field(rng, 40.0))).filter(
            state, state.c_ddot_max, DU_MAX * np.sign(rng.normal(size=(N, J))))
        qdd = state.clik_a + state.clik_b * result.c_ddot + result.delta_u
        assert np.all(np.abs(brake_torques(state, qdd)) <= state.tau_max * (1 + 1e-10) + 1e-8)


def test_unsatisfiable_barrier_engages_the_protective_stop() -> None:
    """F far below F_min with robots that cannot raise it fast enough: no relaxed point,
    the joint-space brake at the torque limits (one rate for every joint)."""
    rng = np.random.default_rng(4)
    params = CBFParams()
    for _ in range(5):
        state = random_state(rng)
        field = random_field(rng, 20.0, scale=0.05)
        shield = SafetyFilter(params, fields=same(field))
        result = shield.filter(state, 0.0, np.zeros((N, J)))
        rep = result.report
        assert rep.status == "relaxed" and rep.reason.startswith("infeasible")
        assert result.command.protective_stop and result.command.unavoidable
        assert result.command.onset and rep.slack > 0.0
        qdd = state.clik_a + state.clik_b * result.c_ddot + result.delta_u
        lam = float(np.sum(-qdd * state.qd) / np.sum(state.qd * state.qd))
        assert np.allclose(qdd, -lam * state.qd, atol=1e-9)
        tau = brake_torques(state, qdd)
        limit = (1 - params.torque_margin) * state.tau_max
        assert np.all(np.abs(tau) <= limit + 1e-6)
        # the strongest such brake: a little harder breaks a torque row (or the tick cap)
        harder = brake_torques(state, -(lam * 1.001) * state.qd)
        assert np.any(np.abs(harder) > limit) or lam == pytest.approx(1.0 / state.dt)


def test_input_independent_barrier_stops_not_ignored() -> None:
    """A human walking into still robots: no action changes dF/dt (mu = 0); F is below
    F_min, so the barrier blocks the QP and the robots are held (never dropped)."""
    rng = np.random.default_rng(5)
    state = random_state(rng, qd=np.zeros((N, J)))
    zeros = np.zeros((N, 8, 3))
    field = SyntheticField(value=state.field_min - 1.0, W0=zeros, W1=zeros, w=-2.0)
    result = SafetyFilter(fields=same(field)).filter(state, 0.1, np.zeros((N, J)))
    assert result.report.status == "relaxed" and "no input can meet" in result.report.reason
    qdd = state.clik_a + state.clik_b * result.c_ddot + result.delta_u
    assert np.allclose(qdd, 0.0, atol=1e-12)  # at rest the stop holds still
    assert result.c_ddot == pytest.approx(-state.c_dot / state.dt)  # the plan stops too


def test_satisfiable_barrier_binds_the_action() -> None:
    """Near F_min with the policy lowering F, the filter keeps exactly the ECBF rate."""
    rng = np.random.default_rng(6)
    state = random_state(rng)
    params = CBFParams()
    eps = params.sampling_margin(state.dt)
    field = random_field(rng, state.field_min + eps + 1.0, scale=0.05)
    bound = -params.gamma_F * 1.0
    basis = null_basis(state)
    g = (np.einsum("nlx,nlxj->nj", field.W0, state.seg_jac0)
         + np.einsum("nlx,nlxj->nj", field.W1, state.seg_jac1)).ravel()
    push = -(basis @ (basis.T @ g)).reshape(N, J)          # steepest descent of F in null space
    delta_u = 0.5 * push / np.max(np.abs(push) / DU_MAX)
    result = SafetyFilter(params, fields=same(field)).filter(state, 0.0, delta_u)
    rate = field_rate(state, field, state.clik_a + state.clik_b * result.c_ddot + result.delta_u)
    assert result.report.status == "optimal" and "field" in result.report.active
    assert rate >= bound - 1e-9 and rate == pytest.approx(bound, abs=1e-6)
    assert result.report.mu1 == pytest.approx(float(g @ state.clik_b.ravel()), rel=1e-9)


def _raise(qp):
    raise RuntimeError("backend crashed")


@pytest.mark.parametrize(
    ("solve", "status"),
    [(lambda qp: None, "relaxed"), (_raise, "fallback"),
     (lambda qp: np.full(qp.n_vars, np.nan), "fallback"),
     (lambda qp: np.full(qp.n_vars, 1e3), "fallback"), (lambda qp: np.zeros(3), "fallback")],
    ids=["none", "raises", "nan", "infeasible_point", "wrong_shape"],
)
def test_solver_failure_gives_the_protective_stop(solve, status: str) -> None:
    """No solution: the QP counts as infeasible ("relaxed"); an error or a bad point from
    every backend is a "fallback". Either way the brake acts, within the torque rows."""
    rng = np.random.default_rng(7)
    params = CBFParams()
    shield = SafetyFilter(params, solve=solve, fields=same(random_field(rng, 40.0)))
    for k in range(3):
        shield.start_episode()
        state = random_state(rng, near_limits=True)
        result = shield.filter(state, state.c_ddot_max, DU_MAX * np.ones((N, J)))
        assert result.report.status == status and result.report.reason
        assert result.command.protective_stop
        assert result.command.unavoidable == (status == "relaxed")  # a failure is no excuse
        qdd = state.clik_a + state.clik_b * result.c_ddot + result.delta_u
        limit = (1 - params.torque_margin) * state.tau_max
        assert np.all(np.abs(brake_torques(state, qdd)) <= limit + 1e-6)
        assert result.c_ddot >= -state.c_dot / state.dt - 1e-12   # c_dot stays >= 0
        assert shield.counts[status] == k + 1
    shield.reset()
    assert dict(shield.counts) == {"optimal": 0, "stopped": 0, "relaxed": 0, "fallback": 0}


def test_an_inaccurate_backend_is_retried_on_the_next() -> None:
    """A point just over the residual tolerance (piqp's 1.7e-8 > 1e-8 was seen) goes to the
    next backend, not to the stop; the report says which backend solved it."""
    rng = np.random.default_rng(13)
    exact = QpsolversSolve("daqp")

    def sloppy(qp):
        x = exact(qp)
        return None if x is None else x + 2e-8 * np.sign(qp.G[0])  # just off a row

    for _ in range(5):
        state = random_state(rng, near_limits=True)
        shield = SafetyFilter(solve=[("sloppy", sloppy), ("daqp", exact)],
                              fields=same(random_field(rng, 40.0)))
        result = shield.filter(state, state.c_ddot_max, DU_MAX * np.sign(rng.normal(size=(N, J))))
        if result.report.status == "optimal":
            assert result.report.solver in ("sloppy", "daqp")
            assert result.report.residual <= CBFParams().residual_tol
    only_sloppy = SafetyFilter(solve=[("sloppy", lambda qp: np.full(qp.n_vars, 1e3))],
                               fields=same(random_field(rng, 40.0)))
    assert only_sloppy.filter(random_state(rng), 0.0, np.zeros((N, J))).report.status \
        == "fallback"


def test_release_needs_rest_margins_and_time() -> None:
    """After a stop the robots move again only at rest, with the release margins, and after
    StopParams.release_time of both."""
    rng = np.random.default_rng(14)
    params = CBFParams()
    state = random_state(rng, qd=np.zeros((N, J)))
    low = random_field(rng, state.field_min - 5.0, scale=0.05)
    high = dataclasses.replace(low, value=state.field_min + 20.0)
    current = {"field": low}
    shield = SafetyFilter(params, fields=lambda s: FieldSet(*(current["field"],) * 3))
    assert shield.filter(state, 0.0, np.zeros((N, J))).command.protective_stop
    current["field"] = high
    ticks = round(params.stop.release_time / state.dt)
    statuses = [shield.filter(state, 0.0, np.zeros((N, J))).report.status
                for _ in range(ticks)]
    assert statuses[:-1] == ["stopped"] * (ticks - 1) and statuses[-1] == "optimal"
    moving = dataclasses.replace(state, qd=np.full((N, J), 0.1))
    current["field"] = low
    shield.filter(moving, 0.0, np.zeros((N, J)))                   # stop again
    current["field"] = high
    for _ in range(ticks + 5):                                      # never at rest: held
        assert shield.filter(moving, 0.0, np.zeros((N, J))).command.protective_stop


def test_counts_report_and_hook() -> None:
    rng = np.random.default_rng(8)
    state = random_state(rng, c_dot=1.0)
    shield = SafetyFilter(fields=same(random_field(rng, 60.0)))
    command = shield.control_hook(state, 2.0, np.zeros((N, J)))
    assert command.c_ddot == pytest.approx(0.0, abs=1e-9)        # (32): c_dot <= 1
    assert "c_dot_max" in shield.last.report.active
    info = shield.last.report.to_info()
    assert info["status"] == "optimal" and info["solver"] == "daqp"
    assert set(info) >= {"slack", "correction", "solve_time_s", "active", "field_margin",
                         "lower_margin", "clearance", "unavoidable", "reason"}
    assert shield.counts["optimal"] == 1
    assert not command.delta_u.flags.writeable


@pytest.mark.parametrize(
    "change",
    [{"q": np.zeros((N, J + 1))}, {"mass_matrix": np.full((N, J, J), np.nan)},
     {"c_dot": float("inf")}, {"dt": 0.5}, {"dt": 0.025}],
)
def test_bad_state_raises(change) -> None:
    rng = np.random.default_rng(9)
    state = dataclasses.replace(random_state(rng), **change)
    with pytest.raises(ShieldConfigError):
        SafetyFilter(fields=same(random_field(rng, 40.0))).filter(state, 0.0, np.zeros((N, J)))


def test_bad_action_raises() -> None:
    rng = np.random.default_rng(10)
    shield = SafetyFilter(fields=same(random_field(rng, 40.0)))
    with pytest.raises(ShieldConfigError):
        shield.filter(random_state(rng), 0.0, np.zeros((N, J - 1)))
    with pytest.raises(ShieldConfigError):
        shield.filter(random_state(rng), float("nan"), np.zeros((N, J)))
    with pytest.raises(ShieldConfigError, match="solve"):
        SafetyFilter(solve=[])


def test_default_fields_give_the_affine_rate() -> None:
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
