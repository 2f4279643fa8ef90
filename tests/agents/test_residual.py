"""agents.residual: the residual wrapper, and residual models loaded as policies."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402

import hri_envs  # noqa: E402, F401
from agents.errors import InputError  # noqa: E402
from agents.policies import PaperController  # noqa: E402
from agents.residual import (  # noqa: E402
    RESIDUAL_FILE,
    ResidualAction,
    make_base_policy,
    read_residual_base,
    residual_sum,
    write_residual_file,
)
from agents.train import DEFAULT_ENV_ID, load_policy, start_at_nominal, train  # noqa: E402
from hri_envs.transport_env import OBS_C_DOT  # noqa: E402

ENV_KWARGS = {"max_episode_time": 14.0, "policy_hz": 10.0}
STEPS = 140  # 14 s, through the robots passing the human at BS1 (c_dot and F change)


def _env() -> gym.Env:
    return gym.make(DEFAULT_ENV_ID, **ENV_KWARGS)


def test_a_zero_residual_is_the_base_policy_exactly():
    wrapped, plain = ResidualAction(_env()), _env()
    obs_w, _ = wrapped.reset(seed=3)
    obs_p, _ = plain.reset(seed=3)
    policy = PaperController()
    for _ in range(STEPS):
        expected_base = policy.predict(obs_p)[0]
        obs_w, rew_w, _, _, info_w = wrapped.step(np.zeros(25, np.float32))
        obs_p, rew_p, _, _, _ = plain.step(expected_base)
        np.testing.assert_array_equal(obs_w, obs_p)
        assert rew_w == rew_p
        np.testing.assert_array_equal(info_w["base_action"], expected_base)
    wrapped.close()
    plain.close()


def test_the_sum_is_clipped_to_the_box():
    np.testing.assert_array_equal(
        residual_sum([0.5, -0.5, 0.2], [0.9, -0.9, 0.1], -1.0, 1.0),
        np.array([1.0, -1.0, 0.3], np.float32),
    )
    env = ResidualAction(_env())
    env.reset(seed=0)
    # base - 2 < -1 everywhere (braking: the env's c_dot clamp lets it through at c_dot = 1)
    _, _, _, _, info = env.step(np.full(25, -2.0, np.float32))
    assert info["c_ddot"] == pytest.approx(-env.unwrapped.core.action_scale.c_ddot_max)
    env.close()


@pytest.mark.parametrize("action, error", [
    (np.zeros(24, np.float32), "shape"),
    (np.full(25, np.nan, np.float32), "NaN"),
])
def test_bad_residuals_are_refused(action, error):
    env = ResidualAction(_env())
    env.reset(seed=0)
    with pytest.raises(ValueError, match=error):
        env.step(action)
    env.close()


def test_step_before_reset_and_bad_arguments():
    env = ResidualAction(_env())
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(25, np.float32))
    with pytest.raises(ValueError, match="unknown base policy"):
        ResidualAction(_env(), base="nope")
    with pytest.raises(TypeError, match="Box"):
        ResidualAction(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="unknown base policy"):
        make_base_policy("random")
    env.close()


def test_a_saved_residual_model_loads_as_the_base_plus_its_output(tmp_path):
    env = _env()
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, device="cpu", seed=0)
    start_at_nominal(model)  # zero mean residual: the loaded policy is PaperController
    model.save(tmp_path / "model.zip")
    write_residual_file(tmp_path, "paper")
    assert read_residual_base(tmp_path / "model.zip") == "paper"
    obs, _ = env.reset(seed=0)
    obs = np.asarray(obs).copy()
    obs[OBS_C_DOT] = 0.25  # the base asks for c_ddot = k_cd * 0.75
    base = PaperController().predict(obs)[0]
    assert base[0] > 0.0
    np.testing.assert_allclose(load_policy(tmp_path / "model.zip").predict(obs)[0], base,
                               atol=1e-7)
    (tmp_path / RESIDUAL_FILE).unlink()  # the same model without the file: the raw output
    np.testing.assert_allclose(load_policy(tmp_path / "model.zip").predict(obs)[0], 0.0,
                               atol=1e-7)
    (tmp_path / RESIDUAL_FILE).write_text("not json")
    with pytest.raises(InputError, match="residual"):
        load_policy(tmp_path / "model.zip")
    env.close()


def test_train_refuses_an_unknown_residual_base(tmp_path):
    with pytest.raises(InputError, match="residual base policy"):
        train(timesteps=10, out_dir=tmp_path, residual="random")
