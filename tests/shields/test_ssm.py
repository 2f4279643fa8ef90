"""Speed-and-separation monitoring (shields.ssm, shields.ssm_params) on synthetic states.

The protective separation distance against a calculation by hand, its plan-speed model,
and the SSM filter: it caps c_dot where the unfiltered action would not, zeroes delta_u,
stops when the person is within S_p at rest and restarts only after release_time.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from shield_cases import DU_MAX, LINK_MASS, TAU_MAX, J, L, N, random_state

from shields import SSMFilter, SSMParams
from shields.brake import protective_brake
from shields.errors import ShieldConfigError
from shields.ssm import (
    fastest_point_speed,
    plan_accel_interval,
    plan_separation,
    protective_separation,
)
from shields.ssm_params import (
    ISO13855_BODY_INTRUSION,
    ISO13855_WALKING_SPEED,
    iso13855_hand_intrusion,
)

BONES = np.array([[0, 1], [1, 2], [2, 3]])
BONE_RADIUS = np.array([0.05, 0.05, 0.05])


# --------------------------------------------------------------------------- parameters
def test_defaults_are_the_documented_values() -> None:
    p = SSMParams()
    assert p.human_speed == ISO13855_WALKING_SPEED == 1.6
    assert p.human_speed_mode == "constant"
    assert p.intrusion == pytest.approx(iso13855_hand_intrusion(0.040)) == pytest.approx(0.208)
    assert ISO13855_BODY_INTRUSION == 0.85
    assert p.reaction_time(0.01) == pytest.approx(0.06)
    assert p.fixed_terms == pytest.approx(0.208 + 0.05 + 0.02)
    assert iso13855_hand_intrusion(0.010) == 0.0        # C = 8 (d - 14 mm) >= 0


@pytest.mark.parametrize("kwargs", [
    {"human_speed": -1.0}, {"intrusion": math.nan}, {"controller_reaction_time": "0.1"},
    {"human_speed_mode": "guess"}, {"torque_margin": 1.0}, {"release_time": True},
])
def test_bad_parameters_get_a_one_line_error(kwargs) -> None:
    with pytest.raises(ShieldConfigError) as err:
        SSMParams(**kwargs)
    assert "\n" not in str(err.value) and next(iter(kwargs)) in str(err.value)


def test_hand_intrusion_refuses_coarse_sensing() -> None:
    with pytest.raises(ShieldConfigError, match="40 mm"):
        iso13855_hand_intrusion(0.07)


# --------------------------------------------------------------------------- S_p
def simple_state(speed: float, point_speed: float):
    """One joint moving (robot 0's base x at ``speed``), uncoupled masses, no bias: the
    brake's rate is 0.98 tau_max / (M qd) for that joint."""
    rng = np.random.default_rng(0)
    qd = np.zeros((N, J))
    qd[0, 0] = speed
    seg_v = np.zeros((N, L, 3))
    seg_v[1, 3] = [0.0, point_speed, 0.0]                  # the fastest point
    seg_v[0, 0] = [0.5 * point_speed, 0.0, 0.0]
    return random_state(rng, qd=qd, seg_v0=seg_v, seg_v1=0.5 * seg_v,
                        mass_matrix=np.tile(np.diag(LINK_MASS), (N, 1, 1)),
                        bias=np.zeros((N, J)))


def test_separation_matches_a_hand_calculation() -> None:
    state = simple_state(speed=0.5, point_speed=0.7)
    sep = protective_separation(state, SSMParams())
    lam = 0.98 * 500.0 / (600.0 * 0.5)        # base x: 490 N on 600 kg at 0.5 m/s
    t_s, t_r = 1.0 / lam, 0.01 + 0.05
    s_h = 1.6 * (t_r + t_s)
    s_r = 0.7 * t_r
    s_s = 0.7 * t_s / 2.0                      # constant deceleration to rest
    expected = s_h + s_r + s_s + 0.208 + 0.05 + 0.02
    assert sep.stop_time == pytest.approx(t_s, rel=1e-12)
    assert (sep.s_h, sep.s_r, sep.s_s) == pytest.approx((s_h, s_r, s_s), rel=1e-12)
    assert sep.total == pytest.approx(expected, rel=1e-12)
    assert sep.robot_speed == 0.7 and sep.human_speed == 1.6
    # at rest only the human's approach over the reaction time and the constants remain
    rest = protective_separation(dataclasses.replace(
        state, qd=np.zeros((N, J)), seg_v0=np.zeros((N, L, 3)), seg_v1=np.zeros((N, L, 3))))
    assert rest.total == pytest.approx(1.6 * 0.06 + 0.278, rel=1e-12)


def bodies(state, offset: float, velocity=(0.0, 0.0, 0.0)):
    """The state with capsules: a human (a vertical chain of points) ``offset`` m beyond
    the segment endpoint of largest x, moving at ``velocity``."""
    ends = np.concatenate([state.seg_p0.reshape(-1, 3), state.seg_p1.reshape(-1, 3)])
    anchor = ends[np.argmax(ends[:, 0])]
    n_o = state.human_p.shape[0]
    points = anchor + np.array([offset, 0.0, 0.0]) + np.outer(np.linspace(0, 0.6, n_o),
                                                               [0.0, 0.0, 1.0])
    return dataclasses.replace(
        state, human_p=points, human_v=np.tile(velocity, (n_o, 1)), human_a=np.zeros((n_o, 3)),
        seg_radius=np.full(L, 0.05), human_bones=BONES, bone_radius=BONE_RADIUS)


def test_measured_mode_uses_the_human_closing_speed() -> None:
    state = simple_state(0.5, 0.7)
    toward, away = bodies(state, 3.0, (-1.2, 0.0, 0.0)), bodies(state, 3.0, (1.2, 0.0, 0.0))
    measured = SSMParams(human_speed_mode="measured")
    assert protective_separation(toward, measured).human_speed == pytest.approx(1.2, abs=0.05)
    assert protective_separation(away, measured).human_speed == 0.0
    # control: the standard's constant form ignores the measurement
    assert protective_separation(away, SSMParams()).human_speed == 1.6


def on_plan(c_dot: float, seed: int = 1):
    """A state moving on its plan: qd = b c_dot, endpoint velocities J qd."""
    rng = np.random.default_rng(seed)
    state = random_state(rng, c_dot=c_dot)
    b = 5.0 * state.clik_b
    qd = b * c_dot
    return dataclasses.replace(
        state, clik_b=b, qd=qd,
        seg_v0=np.einsum("nlij,nj->nli", state.seg_jac0, qd),
        seg_v1=np.einsum("nlij,nj->nli", state.seg_jac1, qd))


@pytest.mark.parametrize("c_dot", [0.3, 1.0])
def test_the_plan_model_is_the_present_separation_at_the_present_speed(c_dot) -> None:
    state, p = on_plan(c_dot), SSMParams()
    model = plan_separation(state, p)
    assert model.at(c_dot) == pytest.approx(protective_separation(state, p).total, rel=1e-12)
    assert model.at(0.0) == pytest.approx(1.6 * 0.06 + p.fixed_terms)
    for d in (model.at(0.0) + 0.01, 2.0, 7.0):
        assert model.at(model.allowed(d)) == pytest.approx(d, rel=1e-12)
    assert model.allowed(model.at(0.0) - 1e-3) == -math.inf
    # from rest the model takes the plan's direction and the brake at unit plan speed
    still = dataclasses.replace(state, c_dot=0.0, qd=np.zeros((N, J)),
                                seg_v0=np.zeros((N, L, 3)), seg_v1=np.zeros((N, L, 3)))
    rest = plan_separation(still, p)
    unit = dataclasses.replace(state, qd=state.clik_b)
    assert rest.point_speed == pytest.approx(fastest_point_speed(unit.seg_v0 / c_dot,
                                                                 unit.seg_v1 / c_dot))
    assert rest.plan_decel == pytest.approx(protective_brake(unit, p.torque_margin).rate)


# --------------------------------------------------------------------------- the filter
def test_the_filter_caps_c_dot_where_the_policy_would_not_and_zeroes_delta_u() -> None:
    moving = on_plan(0.8)
    # the person 5 mm inside S_p at the present speed: c_dot must drop by ~0.5 %
    target = plan_separation(moving, SSMParams(), lookahead=moving.dt).at(0.8) - 0.005
    state = bodies(moving, target + 0.1)          # clearance = offset - both radii
    flt = SSMFilter()
    delta_u = 0.3 * DU_MAX * np.ones((N, J))
    out = flt.filter(state, c_ddot=state.c_ddot_max, delta_u=delta_u)
    rep = out.report
    allowed = rep.c_dot_allowed
    assert 0.0 < allowed < state.c_dot       # the person is close: slow down
    c_next = state.c_dot + out.command.c_ddot * state.dt
    assert c_next <= allowed + 1e-12
    assert np.all(out.command.delta_u == 0.0) and not out.command.protective_stop
    assert rep.status == "optimal" and "ssm_speed" in rep.active and rep.correction > 0
    lo, hi = plan_accel_interval(state, SSMParams().torque_margin)
    assert lo - 1e-9 <= out.command.c_ddot <= hi + 1e-9
    # control: the unfiltered action speeds the plan up past the allowed speed
    assert state.c_dot + state.c_ddot_max * state.dt > allowed
    # far from the person the policy's c_ddot passes (within the torque rows)
    far = SSMFilter().filter(bodies(on_plan(0.8), 50.0), c_ddot=0.0, delta_u=delta_u)
    assert far.command.c_ddot == 0.0 and far.report.active == ()
    # a person far inside S_p at speed: the torque rows cannot slow the plan in one tick
    close = SSMFilter().filter(bodies(moving, 0.8), c_ddot=0.0, delta_u=delta_u)
    assert close.report.status == "stopped" and "cannot slow" in close.report.reason


def test_a_person_within_the_rest_separation_stops_the_robots() -> None:
    state = bodies(on_plan(0.8), 0.3)            # clearance < S_p at rest (0.374 m)
    out = SSMFilter().filter(state, c_ddot=0.0, delta_u=np.zeros((N, J)))
    # the filter's brake (compiled by default: the reference's numbers to rounding)
    brake = protective_brake(state, SSMParams().torque_margin, backend="numba")
    assert out.report.status == "stopped" and out.command.protective_stop
    assert not out.command.unavoidable            # SSM makes no claim about F-bar
    assert out.command.c_ddot == brake.c_ddot
    np.testing.assert_array_equal(out.command.delta_u, brake.delta_u)
    assert "S_p at rest" in out.report.reason and out.report.ssm_margin < 0
    # control: the same state with the person 2 m away is not stopped
    assert SSMFilter().filter(bodies(on_plan(0.8), 2.0), 0.0,
                              np.zeros((N, J))).report.status == "optimal"


def test_held_robots_restart_only_after_the_release_time() -> None:
    p = SSMParams(release_time=0.05)
    flt = SSMFilter(p)
    rest = dataclasses.replace(on_plan(0.8), c_dot=0.0, qd=np.zeros((N, J)),
                               seg_v0=np.zeros((N, L, 3)), seg_v1=np.zeros((N, L, 3)))
    assert flt.filter(bodies(rest, 0.3), 1.0, np.zeros((N, J))).report.status == "stopped"
    away = bodies(rest, 2.0)
    statuses = [flt.filter(away, 1.0, np.zeros((N, J))).report.status for _ in range(8)]
    # 0.05 s at 100 Hz: five ticks of a clear view before the sixth moves
    assert statuses == ["stopped"] * 4 + ["optimal"] * 4
    assert flt.counts["stopped"] == 5 and flt.counts["optimal"] == 4


def test_bad_input_gets_a_clear_error() -> None:
    state = bodies(on_plan(0.8), 2.0)
    with pytest.raises(ShieldConfigError, match="delta_u"):
        SSMFilter().filter(state, 0.0, np.zeros((N, J + 1)))
    with pytest.raises(ShieldConfigError, match="c_ddot"):
        SSMFilter().filter(state, math.nan, np.zeros((N, J)))
    with pytest.raises(ShieldConfigError, match="SSMParams"):
        SSMFilter(params={"human_speed": 1.0})


def test_plan_accel_interval_is_the_torque_rows() -> None:
    state = on_plan(0.6)
    lo, hi = plan_accel_interval(state, 0.02)
    for c_ddot, inside in ((lo, True), (hi, True), (lo - 1e-3, False), (hi + 1e-3, False)):
        qdd = state.clik_a + state.clik_b * c_ddot
        tau = np.einsum("nij,nj->ni", state.mass_matrix, qdd) + state.bias
        assert bool(np.all(np.abs(tau) <= 0.98 * TAU_MAX + 1e-9)) == inside


@pytest.mark.parametrize("case", ["plan", "random", "no_plan", "overloaded"])
def test_the_compiled_plan_accel_interval_is_the_references(case: str) -> None:
    """backend="numba" against the numpy form: on the plan, random drifts, a plan that
    does not move the joints (b = 0: unbounded) and h beyond the limits (empty)."""
    rng = np.random.default_rng(len(case))
    for _ in range(10):
        state = on_plan(float(rng.uniform(0.2, 1.0))) if case == "plan" else random_state(rng)
        if case == "no_plan":
            state = dataclasses.replace(state, clik_b=np.zeros_like(state.clik_b))
        if case == "overloaded":
            state = dataclasses.replace(state, clik_b=np.zeros_like(state.clik_b),
                                        bias=state.bias + 2.0 * state.tau_max)
        ref = plan_accel_interval(state, 0.02)
        fast = plan_accel_interval(state, 0.02, backend="numba")
        assert fast == pytest.approx(ref, rel=1e-12, abs=1e-12)
        expect = {"no_plan": (-math.inf, math.inf), "overloaded": (math.inf, -math.inf)}
        if case in expect:   # the control: the two special branches are taken
            assert ref == expect[case]


def test_the_compiled_fastest_point_speed_is_the_numpy_number() -> None:
    """Bit for bit, on contiguous arrays and on strided views as the kinematics gives
    them, at rest, with no robots, and with a NaN (which both propagate)."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        v = rng.normal(0.0, rng.uniform(0.01, 3.0), (3, 17, 3))
        pairs = [(v[:, :8], v[:, 8:16]), (v[:, :8].copy(), v[:, 8:16].copy()),
                 (np.zeros((3, 8, 3)), np.zeros((3, 8, 3))), (v[:0, :8], v[:0, 8:16])]
        for v0, v1 in pairs:
            assert fastest_point_speed(v0, v1) == fastest_point_speed(v0, v1, backend="numpy")
    bad = v[:, :8].copy()
    bad[1, 2, 0] = np.nan
    assert math.isnan(fastest_point_speed(bad, v[:, 8:16]))
    assert math.isnan(fastest_point_speed(v[:, 8:16], bad))
    assert math.isnan(fastest_point_speed(bad, v[:, 8:16], backend="numpy"))
