"""The stable-baselines3 model of a training run: algorithms, defaults, observation scaling.

:func:`build_model` makes the PPO or SAC model :func:`agents.train.train` trains: the
defaults below, a :class:`ScaledObservation` feature extractor for
``CooperativeTransport-v0`` (fixed scaling inside the policy, so a saved model runs on
raw env observations) and, optionally, the actor's output zeroed
(:func:`start_at_nominal`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecEnv

from agents.obs_scaling import (  # noqa: F401  (re-exported: saved models name these)
    OBS_CLIP,
    OBS_SCALE_SLICES,
    TRANSPORT_OBS_SHAPE,
    transport_obs_scale,
)

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}

# PPO's initial Gaussian has std exp(LOG_STD_INIT) around a near-zero mean. A zero
# action holds c_dot = 1 (the nominal plan) and delta_u = 0, so a small initial
# std starts exploration near the paper's controller instead of a c_dot random walk.
LOG_STD_INIT = -1.5
PPO_DEFAULTS: dict[str, Any] = {
    "n_steps": 512,
    "batch_size": 128,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "policy_kwargs": {"net_arch": [64, 64], "log_std_init": LOG_STD_INIT},
}
SAC_DEFAULTS: dict[str, Any] = {
    "buffer_size": 100_000,
    "learning_starts": 1_000,
    "batch_size": 256,
    "train_freq": 1,
    "gradient_steps": 1,
    "policy_kwargs": {"net_arch": [256, 256]},
}
ALGO_DEFAULTS: dict[str, dict[str, Any]] = {"ppo": PPO_DEFAULTS, "sac": SAC_DEFAULTS}


class ScaledObservation(BaseFeaturesExtractor):
    """Features = clip(obs / scale, -clip, +clip): fixed scaling inside the policy.

    Unlike ``VecNormalize``'s running statistics, the scaling is part of the
    saved model, so ``PPO.load(path).predict(raw_obs)`` is the trained policy.

    Args:
        observation_space: a flat Box.
        scale: one positive divisor per observation entry.
        clip: bound of the scaled features.
    """

    def __init__(self, observation_space: gym.spaces.Box, scale: tuple[float, ...],
                 clip: float = OBS_CLIP) -> None:
        n = int(np.prod(observation_space.shape))
        super().__init__(observation_space, features_dim=n)
        divisors = np.asarray(scale, dtype=np.float32)
        if divisors.shape != (n,) or not np.all(divisors > 0):
            raise ValueError(f"scale must hold {n} positive numbers, got shape {divisors.shape}")
        self.register_buffer("inv_scale", th.as_tensor(1.0 / divisors))
        self.clip = float(clip)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        scaled = th.flatten(observations, start_dim=1) * self.inv_scale
        return th.clamp(scaled, -self.clip, self.clip)


def start_at_nominal(model: BaseAlgorithm) -> None:
    """Zero the actor's output layer: the initial mean action is 0 exactly.

    With a residual agent (the default) the zero action is the base policy, the
    paper's controller; without, in ``CooperativeTransport-v0`` it holds c_dot at
    its initial 1 and adds no delta_u: the nominal plan. Exploration then starts
    around it instead of around a random bias (the default init gives a mean
    c_ddot of a few tenths of a s/s^2, a drift of c_dot by several units over an
    episode).
    """
    policy = model.policy
    head = policy.action_net if hasattr(policy, "action_net") else policy.actor.mu
    with th.no_grad():
        head.weight.zero_()
        head.bias.zero_()


def build_model(name: str, env: VecEnv, seed: int, algo_kwargs: Mapping[str, Any] | None,
                 scale_obs: bool, nominal_init: bool, verbose: int) -> BaseAlgorithm:
    kwargs = {**ALGO_DEFAULTS[name], **dict(algo_kwargs or {})}
    policy_kwargs = dict(kwargs.get("policy_kwargs") or {})
    if scale_obs and env.observation_space.shape == TRANSPORT_OBS_SHAPE:
        policy_kwargs.setdefault("features_extractor_class", ScaledObservation)
        policy_kwargs.setdefault("features_extractor_kwargs", {"scale": transport_obs_scale()})
    kwargs["policy_kwargs"] = policy_kwargs
    if name == "ppo":
        # a rollout of n_steps * n_envs samples must hold at least one minibatch
        kwargs["batch_size"] = min(kwargs["batch_size"], kwargs["n_steps"] * env.num_envs)
    model = ALGORITHMS[name]("MlpPolicy", env, seed=seed, device="cpu", verbose=verbose, **kwargs)
    if nominal_init:
        start_at_nominal(model)
    return model
