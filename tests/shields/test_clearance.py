"""Capsule clearances of shields.clearance: closest points, rates, the braking barrier rows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from shield_cases import J, L, N, random_state

from shields.barriers import clearance_barrier, clearance_rows
from shields.cbf import null_space_basis
from shields.clearance import clearances, closest_axis_points, human_closure
from shields.params import CBFParams
from shields.tick_clearance import human_closure as _compiled_closure

BONES = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [0, 5]])
RADII = np.array([0.2, 0.1, 0.3, 0.05, 0.25, 0.1, 0.08, 0.07])


def grid_distance(p0, p1, q0, q1, n: int = 401) -> float:
    s, t = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    gap = p0 + s[..., None] * (p1 - p0) - q0 - t[..., None] * (q1 - q0)
    return float(np.linalg.norm(gap, axis=-1).min())


def test_closest_points_beat_a_fine_grid() -> None:
    rng = np.random.default_rng(0)
    for k in range(600):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        if k % 4 == 1:
            p1 = p0.copy()                          # a point
        elif k % 4 == 2:
            q1 = q0 + (p1 - p0) * rng.uniform(-2, 2)  # parallel
        s, t = closest_axis_points(p0, p1, q0, q1)
        assert 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0
        d = np.linalg.norm(p0 + s * (p1 - p0) - q0 - t * (q1 - q0))
        assert d <= grid_distance(p0, p1, q0, q1) + 1e-12


def body_state(rng, **kw):
    state = random_state(rng, human_p=rng.normal(size=(6, 3)), human_v=rng.normal(size=(6, 3)),
                         human_a=np.zeros((6, 3)), **kw)
    return dataclasses.replace(state, seg_radius=RADII, human_bones=BONES,
                               bone_radius=np.full(len(BONES), 0.06))


def test_clearance_is_the_axis_distance_less_the_radii() -> None:
    rng = np.random.default_rng(1)
    state = body_state(rng).validate()
    clr = clearances(state)
    assert clr.n_pairs == N * L * len(BONES)
    for k in rng.choice(clr.n_pairs, 40, replace=False):
        i, seg, b = clr.robot[k], clr.segment[k], clr.bone[k]
        q0, q1 = state.human_p[BONES[b, 0]], state.human_p[BONES[b, 1]]
        d = grid_distance(state.seg_p0[i, seg], state.seg_p1[i, seg], q0, q1, 801)
        assert clr.clearance[k] == pytest.approx(d - RADII[seg] - 0.06, abs=2e-3)
    nan_radius = RADII.copy()
    nan_radius[1] = np.nan                          # a segment that takes no part
    fewer = clearances(dataclasses.replace(state, seg_radius=nan_radius))
    assert fewer.n_pairs == N * (L - 1) * len(BONES) and 1 not in set(fewer.segment)


def test_rates_match_finite_differences() -> None:
    """robot_rate: the clearance's change as the segments move with seg_v (human still);
    human_rate: as the bones move with human_v; robot_jacobian/drift: n . p_ddot."""
    rng = np.random.default_rng(2)
    state = body_state(rng)
    clr = clearances(state)
    h = 1e-7
    robots = clearances(dataclasses.replace(
        state, seg_p0=state.seg_p0 + h * state.seg_v0, seg_p1=state.seg_p1 + h * state.seg_v1))
    human = clearances(dataclasses.replace(state, human_p=state.human_p + h * state.human_v))
    interior = (clr.s > 1e-3) & (clr.s < 1 - 1e-3)
    assert np.allclose(((robots.clearance - clr.clearance) / h)[interior],
                       clr.robot_rate[interior], atol=1e-5)
    assert np.allclose((human.clearance - clr.clearance) / h, clr.human_rate, atol=1e-5)
    qdd = rng.normal(size=(N, J))
    k = int(np.argmax(interior))
    i = clr.robot[k]
    s = clr.s[k]
    seg = clr.segment[k]
    p_ddot = ((1 - s) * (state.seg_jac0[i, seg] @ qdd[i] + state.seg_jdqd0[i, seg])
              + s * (state.seg_jac1[i, seg] @ qdd[i] + state.seg_jdqd1[i, seg]))
    assert clr.robot_jacobian[k] @ qdd[i] + clr.robot_drift[k] == pytest.approx(
        clr.normal[k] @ p_ddot, rel=1e-12)
    assert np.all(clr.robot_closing >= 0.0) and np.all(clr.human_closing >= 0.0)


def test_no_bodies_no_clearance() -> None:
    rng = np.random.default_rng(3)
    assert clearances(random_state(rng)) is None


def test_braking_barrier_rows() -> None:
    """h_c = c - c_min - v^2 / 2a for the closest pairs; its row is the ECBF on h_c and
    its rate at x is d h_c / dt for the robots' motion alone."""
    rng = np.random.default_rng(4)
    params = CBFParams()
    state = body_state(rng)
    # bring the human close to robot 0's first segment so that rows exist
    shift = state.seg_p0[0, 0] - state.human_p[0] + np.array([0.0, 0.0, 0.4])
    state = dataclasses.replace(state, human_p=state.human_p + shift)
    clr = clearances(state)
    basis = null_space_basis(state.task_jacobian)
    rows = clearance_rows(state, clr, basis, params)
    assert 1 <= len(rows) <= params.clearance.max_rows
    h = clearance_barrier(clr, params)
    assert sorted(r.value for r in rows) == pytest.approx(
        sorted(np.sort(h[clr.clearance < params.clearance.horizon])[: len(rows)]))
    for row in rows:
        assert row.name.startswith("clearance[robot_")
        assert row.bound == pytest.approx(-params.clearance.gamma * row.value)


# ------------------------------------------------------------------ the human's closure
def _closure_by_quadrature(speed: float, accel: float, horizon: float, cap: float) -> float:
    """The integral of min(speed + max(accel, 0) t, max(cap, speed)) over [0, horizon],
    by the trapezoid rule on a fine grid (the speed is piecewise linear: exact up to the
    kink's cell)."""
    t = np.linspace(0.0, horizon, 200_001)
    v = np.minimum(speed + max(accel, 0.0) * t, max(cap, speed))
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)))


def test_the_humans_closure_integrates_the_capped_speed() -> None:
    rng = np.random.default_rng(3)
    speed = rng.uniform(0.0, 2.5, 400)
    accel = rng.uniform(-3.0, 5.0, 400)
    horizon = rng.uniform(0.01, 3.0, 400)
    cap = rng.choice([0.0, 1.0, 1.6, 2.0], 400)
    got = human_closure(speed, accel, horizon, cap)
    want = [_closure_by_quadrature(*args) for args in zip(speed, accel, horizon, cap)]
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-9)
    # the compiled pairs' copy gives the same numbers (the same operations)
    for k in range(400):
        assert _compiled_closure(speed[k], accel[k], horizon[k], cap[k]) == got[k]


def test_without_acceleration_or_room_the_closure_is_the_velocity_prediction() -> None:
    """accel <= 0, or a human at or above the cap: speed * horizon, bit for bit (the
    approach test before the acceleration term; cap = 0 turns it off)."""
    rng = np.random.default_rng(4)
    speed, horizon = rng.uniform(0.0, 2.0, 300), rng.uniform(0.0, 3.0, 300)
    assert np.array_equal(human_closure(speed, -rng.uniform(0.0, 3.0, 300), horizon, 1.6),
                          speed * horizon)
    assert np.array_equal(human_closure(speed, rng.uniform(0.0, 3.0, 300), horizon, 0.0),
                          speed * horizon)
    # control: with room below the cap, an acceleration towards the robot adds closure:
    # 0.2 m/s reaches 1.6 at t = 0.7 s, so 0.2 + (1.6 - 0.2) (1 - 0.35) = 1.11 m in 1 s
    assert human_closure(np.array([0.2]), np.array([2.0]), 1.0, 1.6)[0] == \
        pytest.approx(1.11, rel=1e-12)


def test_the_closure_grows_with_speed_and_acceleration() -> None:
    """What the compiled pairs' pruning bound relies on: the norms of the mean velocity
    and acceleration bound every pair's closure."""
    rng = np.random.default_rng(5)
    speed, accel = rng.uniform(0.0, 2.0, 500), rng.uniform(-2.0, 4.0, 500)
    horizon, cap = rng.uniform(0.0, 3.0, 500), rng.choice([0.0, 1.6], 500)
    base = human_closure(speed, accel, horizon, cap)
    assert np.all(human_closure(speed + rng.uniform(0.0, 1.0, 500), accel, horizon, cap)
                  >= base)
    assert np.all(human_closure(speed, accel + rng.uniform(0.0, 2.0, 500), horizon, cap)
                  >= base)


def test_clearances_carry_the_humans_acceleration_along_each_normal() -> None:
    rng = np.random.default_rng(6)
    state = dataclasses.replace(body_state(rng), human_a=rng.normal(size=(6, 3)))
    clr = clearances(state)
    want = clr.normal @ np.asarray(state.human_a).mean(axis=0)
    np.testing.assert_allclose(clr.human_accel, want, rtol=1e-12, atol=1e-15)
