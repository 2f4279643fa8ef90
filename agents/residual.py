"""Residual actions: the agent corrects a base policy instead of replacing it.

:class:`ResidualAction` is a Gymnasium wrapper: the action it takes is added to
the base policy's action for the current observation (the paper's controller by
default) and the sum, clipped to the box, goes to the wrapped env. A zero
residual is the base policy exactly, so an agent trained from a zero-mean
initial policy (``agents.sb3_model.start_at_nominal``) starts as the baseline and
learning can only improve on it from there. Behind the shield, the wrapper sits
outside :class:`shields.CBFShield`: the shield filters the sum.

:func:`agents.saved_policy.load_policy` applies the same sum to a saved residual
model (it finds :data:`RESIDUAL_FILE` beside it), so the agent runs as a policy
on raw observations.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.policies import PaperController

RESIDUAL_FILE = "residual.json"  # written beside model.zip by agents.train
BASE_POLICIES = {"paper": PaperController}


def make_base_policy(name: str):
    """A base policy by name (``"paper"``); ValueError for an unknown one."""
    if name not in BASE_POLICIES:
        raise ValueError(f"unknown base policy {name!r}; choose one of: {', '.join(BASE_POLICIES)}")
    return BASE_POLICIES[name]()


def residual_sum(base_action: np.ndarray, residual: np.ndarray, low: np.ndarray,
                 high: np.ndarray) -> np.ndarray:
    """clip(base + residual, low, high) as float32."""
    return np.clip(np.asarray(base_action) + np.asarray(residual), low, high).astype(np.float32)


class ResidualAction(gym.Wrapper):
    """Env action = clip(base_policy(obs) + agent action, box).

    Args:
        env: an env with a Box action space and observations the base policy reads.
        base: the base policy's name (see :data:`BASE_POLICIES`).

    ``info["base_action"]`` holds the base policy's action of the step.
    """

    def __init__(self, env: gym.Env, base: str = "paper") -> None:
        super().__init__(env)
        if not isinstance(env.action_space, gym.spaces.Box):
            raise TypeError(f"ResidualAction needs a Box action space, got {env.action_space}")
        self.base_name = base
        self.base_policy = make_base_policy(base)
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: np.ndarray):
        if self._obs is None:
            raise RuntimeError("step() called before reset()")
        residual = np.asarray(action, dtype=np.float64)
        if residual.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {residual.shape}"
            )
        if not np.all(np.isfinite(residual)):
            raise ValueError("action contains NaN or inf")
        base, _ = self.base_policy.predict(self._obs)
        space = self.action_space
        obs, reward, terminated, truncated, info = self.env.step(
            residual_sum(base, residual, space.low, space.high)
        )
        self._obs = obs
        info = {**info, "base_action": np.asarray(base, dtype=np.float32)}
        return obs, reward, terminated, truncated, info


def write_residual_file(out_dir: Path, base: str) -> Path:
    """Record in ``out_dir`` that the run's model is a residual on ``base``."""
    path = Path(out_dir) / RESIDUAL_FILE
    path.write_text(json.dumps({"base": base}) + "\n")
    return path


def read_residual_base(model_path: Path) -> str | None:
    """The base policy of a residual model (file beside it or one level up), else None."""
    for directory in (model_path.parent, model_path.parent.parent):
        path = directory / RESIDUAL_FILE
        if path.is_file():
            try:
                base = json.loads(path.read_text())["base"]
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{path} is not a residual description: {exc}") from None
            make_base_policy(base)
            return str(base)
    return None
