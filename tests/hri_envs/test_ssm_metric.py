"""The SSM metric in every step's info (hri_envs.ssm_metric): keys, a hand calculation
at rest, and the stopping distance against an actual braking run in the simulator."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from agents.policies import PaperController
from hri_envs.ssm_metric import DEFAULT_SSM_PARAMS
from hri_envs.transport_env import CooperativeTransportEnv
from shields.brake import protective_brake
from shields.state import ControlCommand

SSM_KEYS = ("ssm_separation", "ssm_margin", "ssm_violation", "ssm_violation_ticks",
            "ssm_moving_violation_ticks",
            "ssm_terms")
#: the first transport is at full speed (bases ~1.1 m/s) here
BRAKE_FROM_S = 10.0
REST_SPEED = 1e-3


def test_every_step_reports_ssm_and_the_reset_is_a_hand_calculation() -> None:
    env = CooperativeTransportEnv(policy_hz=100.0, max_episode_time=0.2)
    _, info = env.reset(seed=0)
    assert set(SSM_KEYS) <= set(info)
    # at reset the robots are still: S_p = v_h T_r + C + Z_d + Z_r
    assert info["ssm_separation"] == pytest.approx(1.6 * (0.01 + 0.05) + 0.208 + 0.05 + 0.02)
    assert info["ssm_terms"]["stop_time"] == 0.0 and info["ssm_terms"]["s_s"] == 0.0
    assert info["ssm_margin"] == pytest.approx(info["min_distance"] - info["ssm_separation"])
    done = False
    while not done:
        _, _, term, trunc, info = env.step(env.action_space.sample() * 0.0)
        done = term or trunc
        assert set(SSM_KEYS) <= set(info)
        # one tick per step: the margin is this tick's
        assert info["ssm_margin"] == pytest.approx(
            info["min_distance"] - info["ssm_separation"])
        assert info["ssm_violation_ticks"] == int(info["ssm_margin"] < 0)
    env.close()


def test_violation_ticks_sum_over_a_policy_step_and_flag_the_close_pass() -> None:
    """Unshielded, the first transport passes the human well inside S_p."""
    env = CooperativeTransportEnv(policy_hz=10.0, max_episode_time=13.0,
                                  terminate_on_contact=False)
    policy = PaperController()
    obs, _ = env.reset(seed=0)
    ticks, done = [], False
    while not done:
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        done = term or trunc
        assert 0 <= info["ssm_violation_ticks"] <= info["control_ticks"]
        assert info["ssm_violation"] == (info["ssm_violation_ticks"] > 0)
        ticks.append(info["ssm_violation_ticks"])
    env.close()
    assert ticks[-1] == 10 and sum(ticks[:40]) == 0   # far apart for the first 4 s


class Braking:
    """A control filter: the protective brake of shields.brake, logging every endpoint."""

    def __init__(self, rate_factor: float = 1.0) -> None:
        self.rate_factor = rate_factor
        self.points: list[np.ndarray] = []
        self.speeds: list[float] = []

    def __call__(self, state, c_ddot, delta_u):
        self.points.append(np.concatenate([state.seg_p0, state.seg_p1], axis=1))
        self.speeds.append(float(np.abs(state.qd).max()))
        brake = protective_brake(state, DEFAULT_SSM_PARAMS.torque_margin)
        qdd = brake.qdd * self.rate_factor
        return ControlCommand(brake.c_ddot * self.rate_factor,
                              qdd - state.clik_a - state.clik_b * brake.c_ddot * self.rate_factor,
                              protective_stop=True)

    def travelled(self) -> float:
        """The longest path of a segment endpoint until the robots were at rest, m."""
        pts = np.array(self.points)
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum(axis=0).max())

    def stop_time(self, dt: float) -> float:
        moving = np.flatnonzero(np.array(self.speeds) > REST_SPEED)
        return (moving[-1] + 1) * dt if moving.size else 0.0


@pytest.fixture(scope="module")
def at_speed():
    """The env mid-transport (unshielded PaperController), and the SSM terms there."""
    env = CooperativeTransportEnv(policy_hz=100.0, max_episode_time=BRAKE_FROM_S + 8.0,
                                  terminate_on_contact=False)
    policy = PaperController()
    obs, info = env.reset(seed=0)
    while info.get("t", 0.0) < BRAKE_FROM_S - 1e-9:
        obs, _, _, _, info = env.step(policy.predict(obs)[0])
    yield env, info["ssm_terms"]
    env.close()


def brake_run(env, rate_factor: float) -> Braking:
    twin = copy.deepcopy(env)
    braking = Braking(rate_factor)
    twin.unwrapped.set_control_filter(braking)
    action = np.zeros(25, np.float32)
    for _ in range(600):
        twin.step(action)
        if braking.speeds[-1] <= REST_SPEED:
            break
    braking.points.append(np.concatenate([twin.unwrapped.core.kin.seg_p0,
                                          twin.unwrapped.core.kin.seg_p1], axis=1))
    twin.close()
    return braking


def test_stopping_distance_and_time_match_a_braking_run(at_speed) -> None:
    """Brake from ~1.1 m/s at the torque limits: the fastest link point's path and the
    time to rest agree with the metric's S_s = v_r T_s / 2 and T_s to 5 %."""
    env, terms = at_speed
    assert terms["robot_speed"] > 0.9        # the bases at their cruise speed
    run = brake_run(env, 1.0)
    dt = env.unwrapped.core.dt
    assert run.travelled() == pytest.approx(terms["s_s"], rel=0.05)
    assert run.stop_time(dt) == pytest.approx(terms["stop_time"], rel=0.05)
    # control: braking at half the rate travels about twice as far, which the check sees
    slow = brake_run(env, 0.5)
    assert slow.travelled() > 1.5 * terms["s_s"]


def test_the_per_tick_measure_equals_the_separation_of_the_whole_shield_state() -> None:
    """measure()'s constant-speed path (dynamics and segment speeds only) against
    protective_separation on the tick's full ShieldState, over a shielded-free run
    that passes the human at speed."""
    from hri_envs import ssm_metric
    from shields.ssm import protective_separation

    env = CooperativeTransportEnv(policy_hz=10.0, max_episode_time=12.0,
                                  terminate_on_contact=False)
    policy = PaperController()
    obs, _ = env.reset(seed=0)
    core = env.unwrapped.core
    moving = 0
    for _ in range(120):
        obs, *_ = env.step(policy.predict(obs)[0])
        fast = ssm_metric.measure(core).separation
        state = core.shield_state(true_human=True)
        full = protective_separation(
            state, DEFAULT_SSM_PARAMS,
            brake=protective_brake(state, DEFAULT_SSM_PARAMS.torque_margin))
        for name, value in full.to_info().items():
            assert getattr(fast, name) == pytest.approx(value, rel=1e-12, abs=1e-15), name
        moving += full.stop_time > 0.0
    env.close()
    assert moving > 50  # the control: the robots moved, so S_p had a stopping term
