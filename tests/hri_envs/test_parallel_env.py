"""PettingZoo ``cooperative_transport_v0`` (issue 7): API, seeding, truncation, bad input.

The env is a thin adapter over the same core as the Gymnasium env, so the
robot team's observation, reward and info must equal the Gymnasium env's on
the same actions, bit for bit.
"""

from __future__ import annotations

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
)

import hri_envs  # noqa: F401  (registers the Gymnasium env)
from agents.policies import PaperController
from hri_envs import cooperative_transport_v0 as ct
from hri_envs import sim
from hri_envs.cell import WorkCell
from hri_envs.core import CELL_FIELD_MIN
from hri_envs.errors import HeadlessGuiWarning, StateError
from hri_envs.sim import CameraSpec

API_CYCLES = 25
SEED_CYCLES = 500
#: The seed test runs 5 control ticks per cycle: 500 cycles = 25 s, past the encounter.
SEED_POLICY_HZ = 20.0
SEED_JITTER = (0.5, 0.25)  # the scripted human's (time s, position m) jitter
EQUIVALENCE_CYCLES = 40
TRUNCATION_CYCLES = 7
HUMAN_SPEED = 1.6
ROBOTS = ("robot_0", "robot_1", "robot_2")


def _zero_actions(env) -> dict[str, np.ndarray]:
    return {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}


@pytest.mark.parametrize("human", ["scripted", "agent"])
def test_parallel_api(human):
    env = ct.parallel_env(human=human)
    parallel_api_test(env, num_cycles=API_CYCLES)
    env.close()


def test_pettingzoo_max_cycles_test():
    max_cycles_test(ct)


def test_agent_names_follow_pettingzoo_naming():
    """``<descriptor>_<number>``: PettingZoo's AEC api_test warns otherwise."""
    env = ct.env(human="agent", max_cycles=API_CYCLES)
    assert all(re.fullmatch(r"[a-z]+_[0-9]+", a) for a in env.possible_agents)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        api_test(env, num_cycles=API_CYCLES)
    assert not [w for w in caught if "<descriptor>_<number>" in str(w.message)]
    env.close()


def test_pettingzoo_render_test_passes_without_a_display(monkeypatch):
    """render_test builds render_mode="human" envs: headless, they render None."""
    monkeypatch.setattr(sim, "_display_available", lambda: False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadlessGuiWarning)
        render_test(lambda render_mode=None: ct.env(render_mode=render_mode,
                                                    camera=CameraSpec(width=64, height=48)))


def test_max_cycles_defaults_to_150_s_at_the_policy_rate():
    assert ct.parallel_env().max_cycles == 1500
    assert ct.parallel_env(policy_hz=20.0).max_cycles == 3000


def test_pettingzoo_seed_test_with_a_human_agent():
    parallel_seed_test(lambda: ct.parallel_env(human="agent", max_cycles=20))


def test_agents_spaces_and_metadata():
    env = ct.parallel_env(human="agent")
    assert env.metadata["name"] == "cooperative_transport_v0"
    assert set(env.metadata["render_modes"]) == {"rgb_array", "human"}
    assert env.possible_agents == [*ROBOTS, "scaler_0", "human_0"]
    assert ct.parallel_env().possible_agents == [*ROBOTS, "scaler_0"]
    shapes = {a: env.action_space(a).shape for a in env.possible_agents}
    assert shapes == {**dict.fromkeys(ROBOTS, (8,)), "scaler_0": (1,), "human_0": (2,)}
    np.testing.assert_array_equal(env.action_space("human_0").high, np.float32(HUMAN_SPEED))
    assert env.action_space("robot_0").low.tolist() == [-1.0] * 8
    for a in env.possible_agents:
        assert env.action_space(a) is env.action_space(a)
        assert env.observation_space(a) is env.observation_space(a)
    obs, infos = env.reset(seed=0)
    for a in env.possible_agents:
        assert env.observation_space(a).contains(obs[a]), a
        assert infos[a]["safety_field_min"] == CELL_FIELD_MIN
    assert env.state_space.contains(env.state())
    assert env.state().shape == (ct.STATE_DIM,)
    # robot_i sees the team observation plus its one-hot index
    for i, r in enumerate(ROBOTS):
        np.testing.assert_array_equal(obs[r][: ct.OBS_DIM], obs["scaler_0"])
        np.testing.assert_array_equal(obs[r][ct.OBS_DIM :], np.eye(3)[i])
    with pytest.raises(ValueError, match="unknown agent 'robot_7'"):
        env.action_space("robot_7")
    env.close()


def _run_lockstep(envs, cycles: int, seed: int):
    """Step the envs with the same seeded random actions; yield each env's step output."""
    rng = np.random.default_rng(seed)
    outs = [e.reset(seed=seed) for e in envs]
    yield outs
    for _ in range(cycles):
        if not envs[0].agents:
            outs = [e.reset() for e in envs]  # the seeded generator goes on
            yield outs
            continue
        actions = {
            a: rng.uniform(-1.0, 1.0, envs[0].action_space(a).shape).astype(np.float32)
            for a in envs[0].agents
        }
        outs = [e.step(actions) for e in envs]
        yield outs


def test_two_instances_are_bit_identical_over_500_cycles():
    kwargs = dict(human="scripted", human_jitter=SEED_JITTER, policy_hz=SEED_POLICY_HZ)
    envs = [ct.parallel_env(**kwargs) for _ in range(2)]
    n_resets = 0
    for k, (a, b) in enumerate(_run_lockstep(envs, SEED_CYCLES, seed=123)):
        n_resets += len(a) == 2
        assert data_equivalence(a, b), f"the instances differ at cycle {k}"
        for agent, obs in a[0].items():
            assert envs[0].observation_space(agent).contains(obs), (k, agent)
        np.testing.assert_array_equal(envs[0].state(), envs[1].state())
    assert n_resets >= 1
    for e in envs:
        e.close()


def test_the_seed_draws_the_human_jitter():
    kwargs = dict(human="scripted", human_jitter=SEED_JITTER)
    env = ct.parallel_env(**kwargs)
    first = env.reset(seed=1)[0]["scaler_0"]
    again = env.reset(seed=1)[0]["scaler_0"]
    other = env.reset(seed=2)[0]["scaler_0"]
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    env.close()


@pytest.mark.parametrize("human", ["scripted", "agent"])
def test_truncation_lands_exactly_at_max_cycles(human):
    env = ct.parallel_env(human=human, max_cycles=TRUNCATION_CYCLES, terminate_on_contact=False)
    env.reset(seed=0)
    agents = list(env.possible_agents)
    for cycle in range(1, TRUNCATION_CYCLES + 1):
        assert env.agents == agents
        _, rewards, terminations, truncations, infos = env.step(_zero_actions(env))
        assert set(rewards) == set(terminations) == set(truncations) == set(infos) == set(agents)
        assert not any(terminations.values())
        assert all(truncations.values()) == (cycle == TRUNCATION_CYCLES)
        assert not any(truncations.values()) or cycle == TRUNCATION_CYCLES
    assert env.agents == []
    assert infos["scaler_0"]["t"] == pytest.approx(TRUNCATION_CYCLES / 10.0)
    with pytest.raises(StateError, match="reset"):
        env.step({})
    env.reset()
    assert env.agents == agents
    env.close()


def test_the_team_sees_what_the_gymnasium_env_shows():
    """Same core, same helpers: observation, reward and info bit-identical on the same actions."""
    penv = ct.parallel_env()
    genv = gym.make("hri_envs/CooperativeTransport-v0").unwrapped
    policy = PaperController()
    pobs, pinfo = penv.reset(seed=0)
    gobs, ginfo = genv.reset(seed=0)
    for _ in range(EQUIVALENCE_CYCLES):
        np.testing.assert_array_equal(pobs["scaler_0"], gobs)
        assert all(data_equivalence(pinfo[a], ginfo) for a in penv.possible_agents)
        action = policy.predict(gobs)[0]
        action[1:] = np.random.default_rng(len(gobs)).uniform(-0.2, 0.2, 24)
        pobs, prew, _, _, pinfo = penv.step(penv.split_team_action(action))
        gobs, grew, _, _, ginfo = genv.step(action)
        assert all(r == grew for r in prew.values())
    penv.close()
    genv.close()


def test_split_and_join_the_team_action():
    env = ct.parallel_env()
    a = np.linspace(-1, 1, 25).astype(np.float32)
    split = env.split_team_action(a)
    assert set(split) == {*ROBOTS, "scaler_0"}
    np.testing.assert_array_equal(env.team_action(split), a)
    env.reset(seed=0)
    c_ddot, delta_u = env.action_to_physical(split)
    assert c_ddot == pytest.approx(-10.0)
    np.testing.assert_allclose(env.physical_to_action(c_ddot, delta_u)["robot_2"], split["robot_2"],
                               rtol=1e-6)
    env.close()


# --------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def agent_env():
    env = ct.parallel_env(human="agent")
    env.reset(seed=0)
    yield env
    env.close()


@pytest.mark.parametrize(
    ("agent", "action", "match"),
    [
        ("robot_1", np.zeros(7), r"'robot_1' must have shape \(8,\), got \(7,\)"),
        ("robot_0", np.zeros((1, 8)), r"'robot_0' must have shape \(8,\), got \(1, 8\)"),
        ("scaler_0", np.zeros(2), r"'scaler_0' must have shape \(1,\)"),
        ("scaler_0", 0.5, r"'scaler_0' must have shape \(1,\), got \(\)"),
        ("human_0", np.zeros(3), r"'human_0' must have shape \(2,\)"),
        ("robot_2", np.full(8, np.nan), r"'robot_2' contains NaN or inf"),
        ("scaler_0", np.array([np.inf]), r"'scaler_0' contains NaN or inf"),
        ("human_0", np.array([0.0, np.nan]), r"'human_0' contains NaN or inf"),
        ("robot_0", ["a"] * 8, r"'robot_0' must be a numeric array of shape \(8,\)"),
    ],
)
def test_a_bad_action_names_the_agent_and_the_shape(agent_env, agent, action, match):
    actions = _zero_actions(agent_env)
    actions[agent] = action
    with pytest.raises(ValueError, match=match):
        agent_env.step(actions)


def test_a_missing_or_unknown_agent_is_named(agent_env):
    actions = _zero_actions(agent_env)
    del actions["robot_1"]
    with pytest.raises(ValueError, match=r"lack agent\(s\) \['robot_1'\]"):
        agent_env.step(actions)
    actions = {**_zero_actions(agent_env), "robot_9": np.zeros(8)}
    with pytest.raises(ValueError, match=r"unknown agent\(s\) \['robot_9'\]"):
        agent_env.step(actions)
    with pytest.raises(ValueError, match="dict"):
        agent_env.step(np.zeros(27))


def test_the_scripted_human_is_no_agent():
    env = ct.parallel_env(human="scripted")
    env.reset(seed=0)
    actions = {**_zero_actions(env), "human_0": np.zeros(2, np.float32)}
    with pytest.raises(ValueError, match=r"unknown agent\(s\) \['human_0'\]"):
        env.step(actions)
    env.close()


def test_bad_configuration():
    with pytest.raises(ValueError, match="human must be one of"):
        ct.parallel_env(human="velocity")
    with pytest.raises(ValueError, match="human_reward"):
        ct.parallel_env(human="agent", human_reward="mean")
    with pytest.raises(ValueError, match="max_cycles"):
        ct.parallel_env(max_cycles=0)
    env = ct.parallel_env()
    with pytest.raises(StateError, match="reset"):
        env.step({})


# --------------------------------------------------------------------------- the human
def test_the_human_command_is_norm_clipped(agent_env):
    agent_env.reset(seed=0)
    actions = {**_zero_actions(agent_env), "human_0": np.array([1.6, 1.6], np.float32)}
    _, _, _, _, infos = agent_env.step(actions)
    command = infos["human_0"]["human_command"]
    assert np.linalg.norm(command) == pytest.approx(HUMAN_SPEED)
    assert command[0] == pytest.approx(command[1])
    assert "human_command" not in infos["scaler_0"]


def test_adversarial_reward_is_minus_the_safety_margin(agent_env):
    obs, _ = agent_env.reset(seed=0)
    _, rewards, _, _, infos = agent_env.step(_zero_actions(agent_env))
    margin = (infos["human_0"]["safety_field"] - CELL_FIELD_MIN) / CELL_FIELD_MIN
    # the human stands still and the robots too (t < 3 s): F is constant over the step
    assert rewards["human_0"] == pytest.approx(-margin, rel=1e-9)
    assert rewards["human_0"] == infos["human_0"]["reward_human_margin"]
    assert rewards["robot_0"] == rewards["scaler_0"] == pytest.approx(
        sum(v for k, v in infos["scaler_0"].items() if k.startswith("reward_"))
    )


def test_cooperative_reward_is_progress_towards_bs2():
    env = ct.parallel_env(human="agent", human_reward="cooperative")
    obs, _ = env.reset(seed=0)
    to_goal = obs["human_0"][19:21] / np.linalg.norm(obs["human_0"][19:21])
    total = 0.0
    for _ in range(10):
        actions = {**_zero_actions(env), "human_0": (HUMAN_SPEED * to_goal).astype(np.float32)}
        obs, rewards, _, _, infos = env.step(actions)
        total += rewards["human_0"]
        assert infos["human_0"]["reward_human_contact"] == 0.0
    # 1 s of walking from rest straight at BS2: the metres walked, less than 1.6 m
    walked = np.linalg.norm(obs["human_0"][0:2] - np.array(WorkCell().human_start))
    assert total == pytest.approx(walked, rel=1e-3)
    assert 0.5 < total < HUMAN_SPEED * 1.0
    env.close()


def test_render_rgb_array():
    env = ct.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.close()


def test_no_human():
    env = ct.parallel_env(human="none", max_cycles=3)
    obs, infos = env.reset(seed=0)
    assert infos["scaler_0"]["safety_field"] == np.inf
    assert not env.state()[ct.OBS_DIM :].any()
    while env.agents:
        obs, *_ = env.step(_zero_actions(env))
    env.close()
