"""agents.train: PPO behind the shield, safe-exploration accounting, save/load, bad input.

Two short PPO runs share the module: one shielded (2 envs, SubprocVecEnv), one
unshielded (1 env, DummyVecEnv), both on 20 s episodes, so each contains the
robots passing the human at BS1 (t ~ 9-18 s). Both start from an almost
deterministic policy: ``train``'s ``nominal_init`` zeroes the mean residual,
so the agent is the paper's controller, and ``log_std_init`` =
CONTROL_LOG_STD leaves little noise around it. Unshielded, that controller
violates the field as it passes BS1 (robot-caused, t ~ 11-13 s), so the
control run records robot-caused violations for sure; a few hundred PPO
updates on 2 epochs do not move the policy far from it.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402

import hri_envs  # noqa: E402, F401
from agents.errors import InputError  # noqa: E402
from agents.train import (  # noqa: E402
    DEFAULT_ENV_ID,
    TRAIN_ENV_KWARGS,
    EnvFactory,
    ScaledObservation,
    TrainResult,
    load_policy,
    max_envs,
    train,
    transport_obs_scale,
)
from agents.training_safety import (  # noqa: E402
    COLUMNS,
    SafetyTally,
    plot_training_comparison,
    read_training_safety,
)
from shields import CBFShield  # noqa: E402

CONTROL_LOG_STD = -4.0  # exploration std exp(-4) ~ 0.02: the nominal plan, nearly
N_STEPS = 128  # per env and rollout
SHIELDED_TIMESTEPS = 2 * 2 * N_STEPS * 2  # 2 envs x 4 rollouts = 1024 steps, ~5 episodes
UNSHIELDED_TIMESTEPS = 2 * 2 * N_STEPS + 2 * N_STEPS  # 768 steps: 3 encounters
ALGO_KWARGS = {
    "n_steps": N_STEPS, "batch_size": 64, "n_epochs": 2,
    "policy_kwargs": {"net_arch": [32, 32], "log_std_init": CONTROL_LOG_STD},
}
EVAL_ENV_KWARGS = {**TRAIN_ENV_KWARGS, "max_episode_time": 3.0}  # 30 steps: just runs


def _train(tmp_path_factory, name: str, **kwargs) -> TrainResult:
    return train(
        DEFAULT_ENV_ID, "ppo", out_dir=tmp_path_factory.mktemp(name), seed=0,
        env_kwargs=TRAIN_ENV_KWARGS, algo_kwargs=ALGO_KWARGS, checkpoint_freq=0,
        progress_bar=False, torch_threads=1, **kwargs,
    )


@pytest.fixture(scope="module")
def shielded(tmp_path_factory) -> TrainResult:
    return _train(
        tmp_path_factory, "shielded", shield=True, timesteps=SHIELDED_TIMESTEPS, n_envs=2,
        eval_freq=SHIELDED_TIMESTEPS, n_eval_episodes=1,
    )


@pytest.fixture(scope="module")
def unshielded(tmp_path_factory) -> TrainResult:
    return _train(
        tmp_path_factory, "unshielded", shield=False, timesteps=UNSHIELDED_TIMESTEPS, n_envs=1,
        eval_freq=0,
    )


# ---------------------------------------------------------------------------- training runs
def test_shielded_training_has_no_robot_caused_violation(shielded: TrainResult) -> None:
    data = read_training_safety(shielded.safety_csv_path)
    assert data["timesteps"][-1] == shielded.timesteps >= SHIELDED_TIMESTEPS
    assert data["episodes"][-1] >= 4  # the encounter happened in every one of them
    assert np.all(data["robot_caused_violation_ticks"] == 0)
    assert shielded.robot_caused_violation_ticks == 0
    assert data["intervention_steps"][-1] > 0  # the shield did act
    assert data["status_optimal"][-1] + data["status_relaxed"][-1] > 0
    assert math.isfinite(shielded.mean_correction) and shielded.mean_correction > 0
    assert shielded.shielded and shielded.n_envs == 2


def test_unshielded_training_records_violations(unshielded: TrainResult) -> None:
    data = read_training_safety(unshielded.safety_csv_path)
    assert data["robot_caused_violation_ticks"][-1] > 0
    assert data["violation_ticks"][-1] >= data["robot_caused_violation_ticks"][-1]
    assert data["shield_steps"][-1] == 0 and np.isnan(data["mean_correction"][-1])
    assert unshielded.robot_caused_violation_ticks == data["robot_caused_violation_ticks"][-1]


def test_safety_csv_has_one_row_per_rollout(shielded: TrainResult) -> None:
    data = read_training_safety(shielded.safety_csv_path)
    assert tuple(data) == COLUMNS
    np.testing.assert_array_equal(data["timesteps"], 2 * N_STEPS * np.arange(1, 5))
    assert np.all(np.diff(data["violation_ticks"]) >= 0)  # cumulative


def test_outputs_and_evaluation_callback(shielded: TrainResult) -> None:
    out = shielded.out_dir
    assert shielded.model_path.is_file() and shielded.vecnormalize_path.is_file()
    assert (out / "eval" / "evaluations.npz").is_file()
    assert (out / "best" / "best_model.zip").is_file()
    assert (out / "logs" / "progress.csv").is_file()
    assert len(list((out / "monitor").glob("*.monitor.csv"))) == 2
    assert math.isfinite(shielded.eval_mean_reward)


def test_saved_model_loads_and_runs_in_the_env(shielded: TrainResult) -> None:
    model = PPO.load(shielded.model_path, device="cpu")
    assert isinstance(model.policy.features_extractor, ScaledObservation)
    env = Monitor(CBFShield(gym.make(DEFAULT_ENV_ID, **EVAL_ENV_KWARGS)))
    try:
        mean, _ = evaluate_policy(model, env, n_eval_episodes=1, deterministic=True)
        policy = load_policy(shielded.model_path, "ppo")
        obs, _ = env.reset(seed=3)
        action, _ = policy.predict(obs)
        np.testing.assert_allclose(action, model.predict(obs, deterministic=True)[0])
        assert env.action_space.contains(action)
    finally:
        env.close()
    assert math.isfinite(mean)


def test_training_plot(shielded: TrainResult, unshielded: TrainResult, tmp_path) -> None:
    png = plot_training_comparison(
        [shielded.safety_csv_path, unshielded.safety_csv_path], tmp_path / "training.png"
    )
    assert png.stat().st_size > 10_000


# ---------------------------------------------------------------------------- pieces
def test_export_from_package() -> None:
    # in a fresh interpreter: here agents.train was imported as a submodule first
    code = (
        "import agents; from agents import train, TrainResult, load_policy; "
        "assert callable(train) and train.__name__ == 'train'; "
        "from agents.train import train as f; assert f is train"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_env_factory_shields_inside_monitor() -> None:
    env = EnvFactory(env_kwargs=EVAL_ENV_KWARGS)()
    try:
        assert isinstance(env.env, CBFShield)
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.zeros(25, dtype=np.float32))
        assert "shield" in info and "violation_ticks" in info
    finally:
        env.close()


def test_obs_scale_covers_the_observation() -> None:
    scale = transport_obs_scale()
    assert len(scale) == gym.spec(DEFAULT_ENV_ID).make().observation_space.shape[0]
    assert min(scale) > 0


def test_safety_tally_folds_infos() -> None:
    tally = SafetyTally()
    shield = {"correction": 0.5, "status_counts": {"optimal": 8, "relaxed": 2, "fallback": 0}}
    tally.add_step({"violation_ticks": 3, "robot_caused_violation_ticks": 1, "cost": 1.0,
                    "shield": shield})
    tally.add_step({"violation_ticks": 0, "robot_caused_violation_ticks": 0, "cost": 0.0,
                    "shield": {**shield, "correction": 0.0},
                    "episode": {"r": -2.0, "l": 2, "t": 0.1}, "task_progress": 0.25})
    row = tally.row(2)
    assert row["violation_ticks"] == 3 and row["robot_caused_violation_ticks"] == 1
    assert row["cost_steps"] == 1 and row["intervention_steps"] == 1
    assert row["status_optimal"] == 16 and row["status_relaxed"] == 4
    assert row["mean_correction"] == pytest.approx(0.25)
    assert row["episodes"] == 1 and row["mean_return"] == -2.0
    assert row["recent_task_progress"] == 0.25


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"algo": "dqn"}, "unknown algorithm 'dqn'; choose one of: ppo, sac"),
        ({"timesteps": 0}, "timesteps must be >= 1, got 0"),
        ({"timesteps": -5}, "timesteps must be >= 1, got -5"),
        ({"timesteps": 10.5}, "timesteps must be an integer, got 10.5"),
        ({"n_envs": 0}, "n_envs must be >= 1, got 0"),
        ({"n_envs": max_envs() + 1}, f"n_envs={max_envs() + 1} is more than {max_envs()}"),
        ({"eval_freq": -1}, "eval_freq must be >= 0, got -1"),
        ({"env_id": "hri_envs/Nope-v0"}, "unknown env id 'hri_envs/Nope-v0'"),
    ],
)
def test_bad_input_raises_one_line_value_error(tmp_path, kwargs, message) -> None:
    args = {"algo": "ppo", "timesteps": 10, "n_envs": 1, "out_dir": tmp_path, **kwargs}
    with pytest.raises(ValueError) as excinfo:
        train(**args)
    assert isinstance(excinfo.value, InputError)
    text = str(excinfo.value)
    assert text.startswith(message) and "\n" not in text
    assert not (tmp_path / "monitor").exists()  # refused before building anything


def test_algorithm_name_is_case_insensitive_and_max_envs_scales_with_cpus() -> None:
    from agents.train import check_train_args

    assert check_train_args("PPO", 1, 1, 0, 0, DEFAULT_ENV_ID) == "ppo"
    assert max_envs() == (os.cpu_count() or 1) * 4


def test_training_runs_torch_on_one_thread_and_restores_the_callers(tmp_path, monkeypatch):
    """torch_threads (default 1: more threads fight the env processes for the cores) is
    set for the run only; the caller's thread count comes back, also after a failure."""
    import torch

    import agents.train as train_mod

    seen = []
    real_build = train_mod.build_model

    def build(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return real_build(*args, **kwargs)

    monkeypatch.setattr(train_mod, "build_model", build)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        train(DEFAULT_ENV_ID, "ppo", out_dir=tmp_path / "run", shield=False, timesteps=N_STEPS,
              env_kwargs=EVAL_ENV_KWARGS, algo_kwargs=ALGO_KWARGS, checkpoint_freq=0,
              eval_freq=0, progress_bar=False)
        assert seen == [1] and torch.get_num_threads() == 2
        monkeypatch.setattr(train_mod, "build_model", lambda *a, **k: 1 / 0)
        with pytest.raises(ZeroDivisionError):
            train(DEFAULT_ENV_ID, "ppo", out_dir=tmp_path / "bad", shield=False,
                  timesteps=N_STEPS, env_kwargs=EVAL_ENV_KWARGS, torch_threads=1,
                  eval_freq=0, progress_bar=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
