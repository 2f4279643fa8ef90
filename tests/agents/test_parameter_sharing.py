"""Parameter sharing across the heterogeneous agents (issue 15, item 8) and SuperSuit's
in-process copies (item 2): ``SharedSpaces`` and ``shared_policy_vec_env``."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from agents.errors import InputError
from agents.parameter_sharing import shared_policy_vec_env
from hri_envs import cooperative_transport_v0 as ct
from hri_envs.shared_spaces import SharedSpaces
from shields import ParallelCBFShield

pytest.importorskip("supersuit")

API_CYCLES = 15
N_COPIES = 2
N_TEAM = 4  # robot_0..2, scaler_0
BRAKE_STEPS = 3
SCALER_INDEX = 3  # scaler_0's entry in a copy's block of the vector


def test_every_agent_gets_the_same_spaces_and_the_api_holds():
    env = SharedSpaces(ct.parallel_env(human="agent", max_cycles=API_CYCLES))
    first = env.possible_agents[0]
    for agent in env.possible_agents:
        assert env.observation_space(agent) == env.observation_space(first)
        assert env.action_space(agent) == env.action_space(first)
    assert env.kinds == ("robot", "scaler", "human")
    assert env.observation_space("robot_0").shape == (ct.ROBOT_OBS_DIM + 3,)
    assert env.action_space("human_0").shape == (8,)
    parallel_api_test(env, num_cycles=API_CYCLES)
    env.close()


def test_pettingzoo_seed_test_passes_behind_the_shield():
    parallel_seed_test(lambda: SharedSpaces(ParallelCBFShield(ct.parallel_env(
        human="agent", max_cycles=API_CYCLES))), num_cycles=API_CYCLES)


def test_shared_actions_and_observations_map_onto_each_agents_own():
    env = SharedSpaces(ct.parallel_env(human="agent"))
    shared = np.linspace(-1.0, 1.0, 8, dtype=np.float32)
    np.testing.assert_allclose(env.own_action("human_0", shared), [-1.6, -1.6 + 3.2 / 7])
    np.testing.assert_array_equal(env.own_action("scaler_0", shared), shared[:1])
    np.testing.assert_array_equal(env.own_action("robot_2", shared), shared)
    own, _ = env.env.reset(seed=0)
    obs, _ = env.reset(seed=0)
    for agent in env.possible_agents:
        n = len(own[agent])
        np.testing.assert_array_equal(obs[agent][:n], own[agent])
        assert not obs[agent][n:ct.ROBOT_OBS_DIM].any()  # zero padding
        assert env.observation_space(agent).contains(obs[agent])
    assert obs["human_0"][-3:].tolist() == [0.0, 0.0, 1.0]  # the kind
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        env.own_action("robot_0", np.zeros(3))
    env.close()


def test_supersuit_copies_in_one_process_are_independent():
    """concat_vec_envs_v1 copies the env with cloudpickle: each copy has its own
    simulator, and braking one copy leaves the other on the reference trajectory."""
    venv = shared_policy_vec_env(ct.parallel_env(), n_copies=N_COPIES, base_class="gymnasium")
    clients = {v.par_env.unwrapped.core.sim.client_id for v in venv.vec_envs}
    assert len(clients) == N_COPIES
    reference = SharedSpaces(ct.parallel_env())
    ref_obs, _ = reference.reset(seed=0)
    obs, _ = venv.reset(seed=0)  # copy k is seeded 0 + k; the scripted human has no jitter
    np.testing.assert_array_equal(obs[:N_TEAM], obs[N_TEAM:])
    zero = np.zeros((N_COPIES * N_TEAM, 8), np.float32)
    brake = zero.copy()
    brake[N_TEAM + SCALER_INDEX, 0] = -1.0  # copy 1's scaler brakes
    for _ in range(BRAKE_STEPS):
        obs, *_ = venv.step(brake)
        ref_obs, *_ = reference.step({a: np.zeros(8, np.float32) for a in reference.agents})
    for k, agent in enumerate(reference.possible_agents):
        np.testing.assert_array_equal(obs[k], ref_obs[agent])  # copy 0: undisturbed
    assert np.abs(obs[N_TEAM:] - obs[:N_TEAM]).max() > 1e-3  # copy 1 moved on its own
    venv.close()
    reference.close()


def test_one_ppo_policy_trains_over_every_agent_behind_the_shield():
    ppo = pytest.importorskip("stable_baselines3").PPO
    venv = shared_policy_vec_env(ParallelCBFShield(ct.parallel_env(max_cycles=8)),
                                 n_copies=N_COPIES)
    assert venv.num_envs == N_COPIES * N_TEAM
    model = ppo("MlpPolicy", venv, n_steps=8, batch_size=32, n_epochs=1, seed=0,
                device="cpu")  # seed: SB3 seeds the vector env
    model.learn(total_timesteps=N_COPIES * N_TEAM * 8)
    assert model.num_timesteps >= N_COPIES * N_TEAM * 8
    venv.close()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"n_copies": 0}, "n_copies must be an integer >= 1"),
    ({"base_class": "rllib"}, "base_class must be one of"),
])
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(InputError, match=match):
        shared_policy_vec_env(ct.parallel_env(), **kwargs)
