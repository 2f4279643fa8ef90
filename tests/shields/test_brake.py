"""The protective stop of shields.brake: joint-space braking at the torque limits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from shield_cases import J, N, random_state

from shields.brake import brake_stop_time, protective_brake, stop_time

MARGIN = 0.02


def torques(state, qdd):
    return np.einsum("nij,nj->ni", state.mass_matrix, qdd) + state.bias


@pytest.mark.parametrize("speed", [1e-6, 0.05, 0.5, 2.0])
def test_brakes_as_hard_as_the_torque_rows_allow(speed: float) -> None:
    rng = np.random.default_rng(int(speed * 100) + 1)
    for _ in range(20):
        state = random_state(rng)
        state = dataclasses.replace(state, qd=speed * state.qd / np.abs(state.qd).max())
        brake = protective_brake(state, MARGIN)
        limit = (1 - MARGIN) * state.tau_max
        assert 0.0 <= brake.rate <= 1.0 / state.dt + 1e-12
        assert np.allclose(brake.qdd, -brake.rate * state.qd)
        assert brake.torque_violation == 0.0
        assert np.all(np.abs(torques(state, brake.qdd)) <= limit + 1e-9)
        if brake.rate < 1.0 / state.dt:   # torque-limited: harder breaks a row
            assert np.any(np.abs(torques(state, -1.001 * brake.rate * state.qd)) > limit)
        # the env applies qdd through delta_u on top of its CLIK law
        qdd = state.clik_a + state.clik_b * brake.c_ddot + brake.delta_u
        assert np.allclose(qdd, brake.qdd, atol=1e-12)
        assert brake.c_ddot * state.dt >= -state.c_dot - 1e-12        # c_dot >= 0 after
        assert brake.stop_time == pytest.approx(stop_time(state.qd, brake.rate, state.dt))


def test_slow_robots_land_on_rest_in_one_tick_and_hold() -> None:
    rng = np.random.default_rng(7)
    state = random_state(rng)
    state = dataclasses.replace(state, qd=1e-5 * np.sign(state.qd))
    brake = protective_brake(state, MARGIN)
    assert brake.rate == pytest.approx(1.0 / state.dt)
    assert np.allclose(state.qd + brake.qdd * state.dt, 0.0, atol=1e-15)
    rest = dataclasses.replace(state, qd=np.zeros((N, J)))
    held = protective_brake(rest, MARGIN)
    assert np.all(held.qdd == 0.0) and held.stop_time == 0.0


def test_the_plan_follows_the_braked_robots() -> None:
    """On the plan (qdot = b c_dot) c_dot brakes with the robots: the reference stays with
    them, so nothing is left for the CLIK feedback to correct after the stop."""
    rng = np.random.default_rng(8)
    state = random_state(rng)
    state = dataclasses.replace(state, qd=state.clik_b * state.c_dot)
    brake = protective_brake(state, MARGIN)
    c_dot_next = state.c_dot + brake.c_ddot * state.dt
    qd_next = state.qd + brake.qdd * state.dt
    assert np.allclose(qd_next, state.clik_b * c_dot_next, atol=1e-12)


def test_impossible_torques_give_the_least_violation() -> None:
    """A bias beyond the limits (no admissible rate): the rate minimising the excess."""
    rng = np.random.default_rng(9)
    state = random_state(rng)
    bias = state.bias.copy()
    bias[0, 0] = 2.0 * state.tau_max[0]
    state = dataclasses.replace(state, bias=bias)
    brake = protective_brake(state, MARGIN)
    assert brake.torque_violation > 0.0
    grid = np.linspace(0.0, 1.0 / state.dt, 20001)
    limit = (1 - MARGIN) * state.tau_max
    excess = [np.max(np.abs(torques(state, -r * state.qd)) - limit) for r in grid]
    achieved = np.max(np.abs(torques(state, brake.qdd)) - limit)
    assert brake.torque_violation == pytest.approx(achieved, rel=1e-9)
    assert achieved <= min(excess) + 1e-9  # no rate of the grid does better


@pytest.mark.parametrize(("speed", "overload"), [(0.0, 0), (1e-6, 0), (0.5, 0), (2.0, 0),
                                                (0.5, 2)])
def test_the_stop_time_from_the_dynamics_is_the_brakes_in_both_backends(
        speed: float, overload: float) -> None:
    """brake_stop_time (the SSM metric's per-tick path, compiled and numpy) and the
    compiled protective_brake against the numpy protective_brake, at rest, slow, fast
    and with h beyond the torque limits (no admissible rate: the least-violation
    search)."""
    rng = np.random.default_rng(int(speed * 10) + 3)
    infeasible = 0
    for _ in range(20):
        state = random_state(rng)
        scale = np.abs(state.qd).max()
        state = dataclasses.replace(state, qd=speed * state.qd / scale,
                                    bias=state.bias + overload * state.tau_max)
        brake = protective_brake(state, MARGIN)
        infeasible += brake.torque_violation > 0.0
        args = (state.qd, state.mass_matrix, state.bias, state.tau_max, MARGIN, state.dt)
        assert brake_stop_time(*args, backend="numpy") == brake.stop_time
        assert brake_stop_time(*args) == pytest.approx(brake.stop_time, rel=1e-12, abs=0.0)
        fast = protective_brake(state, MARGIN, backend="numba")  # the whole compiled brake
        for name in ("rate", "c_ddot", "stop_time", "torque_violation"):
            assert getattr(fast, name) == pytest.approx(getattr(brake, name), rel=1e-12,
                                                        abs=1e-12), name
        np.testing.assert_allclose(fast.qdd, brake.qdd, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fast.delta_u, brake.delta_u, rtol=1e-12, atol=1e-12)
    assert (infeasible > 0) == (overload > 0)  # the control: the search ran
