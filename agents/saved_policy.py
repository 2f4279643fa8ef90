"""A run saved by :func:`agents.train.train`, loaded back as a policy on raw observations.

:func:`load_policy` reads ``model.zip`` with, if present beside it, the ``VecNormalize``
statistics (``vecnormalize.pkl``) and the residual base (``residual.json``, see
:mod:`agents.residual`), and returns a :class:`TrainedPolicy`, whose ``predict`` takes
raw env observations, for :mod:`agents.rollout` and the comparison.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecNormalize

from agents.errors import InputError
from agents.residual import make_base_policy, read_residual_base, residual_sum
from agents.sb3_model import ALGORITHMS

MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.pkl"


class TrainedPolicy:
    """A saved SB3 model as a policy on raw env observations (SB3's ``predict``).

    Applies the saved ``VecNormalize`` observation statistics, if any, before
    the model, and adds the base policy's action (on the raw observation) for a
    residual model; the model itself stays reachable as ``.model``.
    """

    def __init__(self, model: BaseAlgorithm, obs_normalizer: VecNormalize | None = None,
                 residual_base: str | None = None) -> None:
        self.model = model
        self.obs_normalizer = obs_normalizer
        self.residual_base = residual_base
        self._base = None if residual_base is None else make_base_policy(residual_base)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        raw = np.asarray(observation, dtype=np.float32)
        obs = raw
        if self.obs_normalizer is not None:
            obs = self.obs_normalizer.normalize_obs(raw).astype(np.float32)
        action, state = self.model.predict(obs, state, episode_start, deterministic)
        if self._base is not None:
            space = self.model.action_space
            action = residual_sum(self._base.predict(raw)[0], action, space.low, space.high)
        return action, state


def load_policy(model_path: str | os.PathLike[str], algo: str = "ppo",
                vecnormalize_path: str | os.PathLike[str] | None = None) -> TrainedPolicy:
    """Load a model saved by :func:`agents.train.train`, its normalisation and residual base.

    Args:
        model_path: ``model.zip`` (or a checkpoint / ``best_model.zip``).
        algo: "ppo" or "sac".
        vecnormalize_path: ``vecnormalize.pkl``; None looks for one beside the model
            and in its parent directory (for ``best/`` and ``checkpoints/``).

    Raises:
        InputError: unknown algorithm or a missing file.
    """
    name = str(algo).lower()
    if name not in ALGORITHMS:
        raise InputError(f"unknown algorithm {algo!r}; choose one of: {', '.join(ALGORITHMS)}")
    path = Path(model_path)
    if not path.is_file():
        raise InputError(f"no model file at {str(path)!r}")
    model = ALGORITHMS[name].load(path, device="cpu")
    if vecnormalize_path:
        vn_path = Path(vecnormalize_path)
    else:  # beside model.zip, or one level up for best/ and checkpoints/
        candidates = [d / VECNORMALIZE_FILE for d in (path.parent, path.parent.parent)]
        vn_path = next((c for c in candidates if c.is_file()), candidates[0])
    normalizer = None
    if vn_path.is_file():
        with vn_path.open("rb") as fh:
            normalizer = pickle.load(fh)  # VecNormalize without its venv: statistics only
    elif vecnormalize_path:
        raise InputError(f"no VecNormalize file at {str(vn_path)!r}")
    try:
        base = read_residual_base(path)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return TrainedPolicy(model, normalizer, residual_base=base)
