"""An RLlib run's policies as stable-baselines3-style ``predict`` policies.

``hri compare --policy rllib:DIR`` runs :class:`RLlibTeamPolicy` on the Gymnasium env
``CooperativeTransport-v0`` (observation (119,), action (25,) ``[scaler, robot_0..2]``):
each robot's action from the shared ``robot`` module on the observation and its
one-hot index, the scaler's from the ``scaler`` module, with the same observation
scaling and residual base policy as in training (:mod:`agents.rllib_env`, recorded in
``DIR/run.json``). :class:`RLlibHumanPolicy` is the learned ``human`` module of a
self-play run (observation (28,), walking velocity (2,) in m/s), for
``hri compare --human rllib:DIR``.

``DIR`` is an :func:`agents.rllib_train.train_rllib` output directory (holding
``run.json`` and ``checkpoint/``). Loading needs the ``rllib`` extra (ray, torch).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from agents.errors import InputError
from agents.residual import make_base_policy
from agents.rllib_env import (
    CHECKPOINT_DIR,
    HUMAN_POLICY,
    ROBOT_POLICY,
    RUN_FILE,
    SCALER_POLICY,
    EnvSettings,
    require_rllib,
    team_action,
    team_agent_observations,
)
from hri_envs.cooperative_transport_v0 import HUMAN_SPEED_MAX, N_ROBOTS_DEFAULT, SCALER

PREFIX = "rllib:"
MODULES_PATH = ("learner_group", "learner", "rl_module")  # inside an Algorithm checkpoint
ROBOTS = tuple(f"robot_{i}" for i in range(N_ROBOTS_DEFAULT))


def strip_prefix(spec: str) -> str:
    """``"rllib:DIR"`` -> ``"DIR"``."""
    return spec[len(PREFIX):] if spec.startswith(PREFIX) else spec


def run_directory(spec: str) -> tuple[Path, dict[str, Any]]:
    """The run directory ``spec`` names (``rllib:DIR``, or its ``checkpoint/``) and its
    ``run.json``; InputError if it is not an RLlib run."""
    path = Path(strip_prefix(spec)).expanduser()
    if path.name == CHECKPOINT_DIR and (path.parent / RUN_FILE).is_file():
        path = path.parent
    run_file = path / RUN_FILE
    if not run_file.is_file():
        raise InputError(f"no RLlib run at {path} (no {RUN_FILE}: hri train --engine rllib)")
    try:
        run = json.loads(run_file.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {run_file}: {exc}") from None
    if run.get("engine") != "rllib":
        raise InputError(f"{run_file} is not an RLlib run")
    return path, run


def load_module(run_dir: Path, run: dict[str, Any], module_id: str):
    """The RLModule ``module_id`` of the run's checkpoint (torch, CPU, eval mode)."""
    require_rllib(f"loading {PREFIX}{run_dir}")
    import logging

    from ray.rllib.core.rl_module.rl_module import RLModule

    logging.getLogger("ray.rllib").setLevel(logging.ERROR)  # its deprecation notes

    if module_id not in run.get("policies", ()):
        raise InputError(
            f"the RLlib run at {run_dir} has no {module_id!r} policy "
            f"(it has {', '.join(run.get('policies', ())) or 'none'})"
        )
    path = run_dir / run.get("checkpoint", CHECKPOINT_DIR)
    path = path.joinpath(*MODULES_PATH, module_id)
    if not path.is_dir():
        raise InputError(f"checkpoint module not found: {path}")
    try:
        module = RLModule.from_checkpoint(str(path.resolve()))
    except Exception as exc:  # noqa: BLE001 - a foreign or broken checkpoint, in one line
        raise InputError(f"cannot load the {module_id!r} module at {path}: "
                         f"{type(exc).__name__}: {exc}") from None
    module.eval()
    return module


class ModuleActor:
    """A continuous-action RLModule as ``obs batch -> action batch`` (numpy).

    Deterministic: the Gaussian's mean; else a sample with the module's std.
    """

    def __init__(self, module, seed: int | None = None) -> None:
        import torch

        self._torch = torch
        self.module = module
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        torch = self._torch
        batch = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        with torch.no_grad():
            out = self.module.forward_inference({"obs": batch})
        logits = out["action_dist_inputs"].cpu().numpy().astype(np.float64)
        mean, log_std = np.split(logits, 2, axis=-1)
        if deterministic:
            return mean
        return mean + np.exp(log_std) * self.rng.standard_normal(mean.shape)


class RLlibTeamPolicy:
    """The run's ``robot`` and ``scaler`` modules as one team policy (module docstring)."""

    def __init__(self, run_dir: Path, run: dict[str, Any], seed: int | None = None) -> None:
        self.run_dir = run_dir
        self.settings = EnvSettings.from_config(run["env"])
        self.robot = ModuleActor(load_module(run_dir, run, ROBOT_POLICY), seed)
        self.scaler = ModuleActor(load_module(run_dir, run, SCALER_POLICY), seed)
        residual = self.settings.residual
        self.base_policy = None if residual is None else make_base_policy(residual)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float32)
        batched = obs.ndim == 2
        rows = obs if batched else obs[None]
        actions = np.stack([self._one(row, deterministic) for row in rows])
        return (actions if batched else actions[0]), state

    def _one(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        views = team_agent_observations(obs, ROBOTS, SCALER, self.settings.scale_obs)
        robot_actions = self.robot(np.stack([views[r] for r in ROBOTS]), deterministic)
        agent_actions = {r: robot_actions[i] for i, r in enumerate(ROBOTS)}
        agent_actions[SCALER] = self.scaler(views[SCALER][None], deterministic)[0]
        base = None
        if self.base_policy is not None:
            base = self.base_policy.predict(obs, deterministic=True)[0]
        return team_action(agent_actions, ROBOTS, SCALER, base)


class RLlibHumanPolicy:
    """The run's learned ``human`` module: observation (28,) -> velocity (2,) in m/s, the
    policy's output in [-1, 1] scaled to the human's box as RLlib's env runners do."""

    def __init__(self, run_dir: Path, run: dict[str, Any], seed: int | None = None) -> None:
        self.run_dir = run_dir
        self.actor = ModuleActor(load_module(run_dir, run, HUMAN_POLICY), seed)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float32)
        batched = obs.ndim == 2
        a = self.actor(obs if batched else obs[None], deterministic)
        v = (HUMAN_SPEED_MAX * np.clip(a, -1.0, 1.0)).astype(np.float32)
        return (v if batched else v[0]), state


def load_rllib_policy(spec: str, seed: int | None = None) -> RLlibTeamPolicy:
    """``rllib:DIR`` -> the run's team policy (InputError for anything else)."""
    run_dir, run = run_directory(spec)
    return RLlibTeamPolicy(run_dir, run, seed)


def load_rllib_human(spec: str, seed: int | None = None) -> RLlibHumanPolicy:
    """``rllib:DIR`` -> the run's learned human (InputError without one)."""
    run_dir, run = run_directory(spec)
    return RLlibHumanPolicy(run_dir, run, seed)
