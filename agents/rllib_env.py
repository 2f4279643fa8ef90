"""The env every Ray RLlib env runner builds: the PettingZoo transport behind the shield.

:func:`make_rllib_env` is the env creator :mod:`agents.rllib_train` registers
(``ray.tune.registry.register_env``): it imports ``hri_envs`` and ``shields`` itself,
so an env runner on any node builds the env from the name alone (an env *id* such as
``"hri_envs/CooperativeTransport-v0"`` fails there with ``NamespaceNotFound``: the
runner never imported ``hri_envs``). What it builds, inside out::

    cooperative_transport_v0.parallel_env(human=..., **env_kwargs)
    -> shields.ParallelCBFShield      the QP filters robots + scaler every control tick
    -> TeamAdapter                    residual on the paper's controller, scaled observations,
                                      info["episode"] at the end (Monitor-style)
    -> ray's ParallelPettingZooEnv    the MultiAgentEnv RLlib steps

Policies (:func:`policy_of`): ``robot`` shared by ``robot_0..2`` (they tell
themselves apart by the one-hot index at the end of their observation), ``scaler``
for ``scaler_0`` and, with ``human="agent"``, ``human`` for ``human_0``.

:class:`TeamAdapter` and :func:`team_agent_observations` / :func:`team_action` are
plain numpy (no ray import), so :mod:`agents.rllib_policy` applies exactly the same
transforms when it runs a checkpoint's policies on the Gymnasium env.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from agents.errors import InputError
from agents.obs_scaling import OBS_CLIP, TRANSPORT_OBS_SHAPE, scale_team_observation
from agents.residual import BASE_POLICIES, make_base_policy

ENV_NAME = "hri_envs_cooperative_transport_shielded"  # the name register_env gives the creator
RUN_FILE = "run.json"  # a run's settings, beside its checkpoint
CHECKPOINT_DIR = "checkpoint"
RLLIB_MODULES = ("ray.rllib", "torch")
ROBOT_POLICY, SCALER_POLICY, HUMAN_POLICY = "robot", "scaler", "human"
HUMAN_MODES = ("scripted", "agent")
# 20 s episodes at 10 Hz (the first transport passes the scripted human at BS1 at
# t ~ 9-18 s, so every episode holds the encounter), through contacts, ideal
# actuators for training (README, Performance: train with ideal, report with paper).
RLLIB_ENV_KWARGS: dict[str, Any] = {
    "max_cycles": 200, "terminate_on_contact": False, "fidelity": "ideal",
}
_FIXED_KEYS = ("human", "render_mode")


def policy_of(agent_id: str) -> str:
    """The policy an agent acts with: ``robot_*`` -> robot, ``scaler_0`` -> scaler,
    ``human_0`` -> human."""
    kind = str(agent_id).rsplit("_", 1)[0]
    if kind not in (ROBOT_POLICY, SCALER_POLICY, HUMAN_POLICY):
        raise KeyError(f"no policy for agent {agent_id!r}")
    return kind


def policy_mapping_fn(agent_id: str, episode: Any = None, **kwargs: Any) -> str:
    """RLlib's ``policy_mapping_fn`` (agent id -> module id)."""
    return policy_of(agent_id)


@dataclass(frozen=True)
class EnvSettings:
    """What the env runners build (``env_config`` of the RLlib config, and ``run.json``).

    Attributes:
        human: "scripted" (the cell's schedule, no human agent) or "agent" (a learned
            human ``human_0``, trained by self-play; it starts at BS1 as
            ``hri train-human``'s does).
        shield: put robots and scaler behind :class:`shields.ParallelCBFShield`.
        residual: the base policy the team's actions are added to ("paper"), or None.
        scale_obs: divide the robots' and the scaler's observations by the fixed scales
            of :mod:`agents.obs_scaling` (clipped to +-OBS_CLIP).
        env_kwargs: further keyword arguments of ``cooperative_transport_v0.parallel_env``.
    """

    human: str = "scripted"
    shield: bool = True
    residual: str | None = "paper"
    scale_obs: bool = True
    env_kwargs: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.human not in HUMAN_MODES:
            raise InputError(f"human must be one of {HUMAN_MODES}, got {self.human!r}")
        if self.residual is not None and self.residual not in BASE_POLICIES:
            raise InputError(
                f"unknown residual base policy {self.residual!r}; choose one of: "
                f"{', '.join(BASE_POLICIES)} or None"
            )
        for key in _FIXED_KEYS:
            if key in (self.env_kwargs or {}):
                raise InputError(f"env_kwargs may not set {key!r}")

    def parallel_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of ``cooperative_transport_v0.parallel_env``."""
        kwargs = {**RLLIB_ENV_KWARGS, **dict(self.env_kwargs or {})}
        if self.human == "agent":
            from agents.train_human import LEARNED_HUMAN_START

            kwargs.setdefault("human_schedule", LEARNED_HUMAN_START)
        return {**kwargs, "human": self.human}

    def to_config(self) -> dict[str, Any]:
        """A plain dict (``env_config``; JSON)."""
        d = asdict(self)
        d["env_kwargs"] = dict(self.env_kwargs or {})
        return d

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> EnvSettings:
        """From :meth:`to_config`'s dict (or RLlib's EnvContext of it)."""
        names = ("human", "shield", "residual", "scale_obs", "env_kwargs")
        return cls(**{k: config[k] for k in names if k in config})


def require_rllib(what: str = "the rllib engine") -> None:
    """InputError (one line) if ray[rllib] or torch is not importable."""
    import importlib

    for name in RLLIB_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:
            raise InputError(
                f"{what} needs the rllib extra ({name.split('.')[0]} is missing): "
                "pip install 'hri-envs[rllib]'"
            ) from None


# ---------------------------------------------------------------------- team transforms
def _one_hot(i: int, n: int) -> np.ndarray:
    v = np.zeros(n, np.float32)
    v[i] = 1.0
    return v


def team_agent_observations(team_obs: np.ndarray, robots: tuple[str, ...], scaler: str,
                            scale_obs: bool) -> dict[str, np.ndarray]:
    """The robots' and the scaler's policy inputs from the team observation (119,): the
    (scaled) observation, for robot i followed by its one-hot index (the parallel env's
    robot observation)."""
    team = np.asarray(team_obs, dtype=np.float32)
    view = scale_team_observation(team) if scale_obs else team
    n = len(robots)
    out = {r: np.concatenate([view, _one_hot(i, n)]) for i, r in enumerate(robots)}
    out[scaler] = view.copy()
    return out


def team_action(agent_actions: Mapping[str, np.ndarray], robots: tuple[str, ...], scaler: str,
                base_action: np.ndarray | None) -> np.ndarray:
    """The Gymnasium env's 25-d action ``[scaler, robot_0, ..]``: each agent's action
    clipped to [-1, 1], plus the base policy's (residual) and clipped again."""
    parts = [np.clip(np.asarray(agent_actions[a], dtype=np.float64), -1.0, 1.0)
             for a in (scaler, *robots)]
    action = np.concatenate(parts)
    if base_action is not None:
        action = np.clip(action + np.asarray(base_action, dtype=np.float64), -1.0, 1.0)
    return action.astype(np.float32)


class TeamAdapter(BaseParallelWrapper):
    """What RLlib's team policies see and do in the (shielded) parallel env.

    * Actions: the robots' and the scaler's actions are added to the base policy's
      (``residual="paper"``: the paper's controller on the team observation), clipped to
      [-1, 1], before the shield inside filters them; the human's passes untouched.
    * Observations: the robots' and the scaler's are scaled (``scale_obs``); the
      human's passes untouched.
    * ``info["episode"] = {"r": team return, "l": steps}`` on the last step of an
      episode, in every agent's info (the team reward is the scaler's).

    Args:
        env: ``cooperative_transport_v0.parallel_env`` (optionally shielded).
        residual: a base policy name of :data:`agents.residual.BASE_POLICIES`, or None.
        scale_obs: scale the team observations.
    """

    def __init__(self, env: ParallelEnv, residual: str | None = "paper",
                 scale_obs: bool = True) -> None:
        super().__init__(env)
        base = env.unwrapped
        self.robots: tuple[str, ...] = tuple(base.robot_agents)
        self.scaler: str = next(a for a in base.possible_agents if policy_of(a) == SCALER_POLICY)
        self.residual = residual
        self.base_policy = None if residual is None else make_base_policy(residual)
        self.scale_obs = bool(scale_obs)
        self.observation_spaces = {a: self._observation_space(a) for a in base.possible_agents}
        self._team_obs: np.ndarray | None = None
        self._return = 0.0
        self._steps = 0

    def _observation_space(self, agent: str) -> spaces.Box:
        space = self.env.observation_space(agent)
        if not self.scale_obs or agent not in (*self.robots, self.scaler):
            return space
        n = TRANSPORT_OBS_SHAPE[0]
        low = np.concatenate([np.full(n, -OBS_CLIP, np.float32), space.low[n:]])
        high = np.concatenate([np.full(n, OBS_CLIP, np.float32), space.high[n:]])
        return spaces.Box(low, high, space.shape, np.float32)

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def _views(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self._team_obs = np.asarray(observations[self.scaler])
        out = dict(observations)
        if self.scale_obs:
            out.update(team_agent_observations(self._team_obs, self.robots, self.scaler, True))
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        self._return, self._steps = 0.0, 0
        return self._views(observations), infos

    def step(self, actions: Mapping[str, Any]):
        if self._team_obs is None:
            raise RuntimeError("step() called before reset()")
        base = None
        if self.base_policy is not None:
            base = self.base_policy.predict(self._team_obs, deterministic=True)[0]
        team = [self.scaler, *self.robots]
        missing = [a for a in team if a not in actions]
        if missing:
            raise ValueError(f"actions lack agent(s) {missing}")
        combined = self.env.unwrapped.split_team_action(
            team_action(actions, self.robots, self.scaler, base)
        )
        full = {**dict(actions), **combined}
        observations, rewards, terminations, truncations, infos = self.env.step(full)
        self._return += float(rewards.get(self.scaler, math.nan))
        self._steps += 1
        if not self.env.agents:  # the episode ended for everyone at once
            episode = {"r": self._return, "l": self._steps}
            infos = {a: {**info, "episode": episode} for a, info in infos.items()}
        return self._views(observations), rewards, terminations, truncations, infos


def build_parallel_env(settings: EnvSettings | Mapping[str, Any]) -> ParallelEnv:
    """``parallel_env`` -> ParallelCBFShield (if ``shield``) -> :class:`TeamAdapter`."""
    from hri_envs import cooperative_transport_v0
    from hri_envs.native_output import quiet_native_output

    if not isinstance(settings, EnvSettings):
        settings = EnvSettings.from_config(settings)
    with quiet_native_output():
        penv = cooperative_transport_v0.parallel_env(**settings.parallel_kwargs())
    if settings.shield:
        from shields import ParallelCBFShield

        penv = ParallelCBFShield(penv)
    return TeamAdapter(penv, residual=settings.residual, scale_obs=settings.scale_obs)


def make_rllib_env(env_config: Mapping[str, Any]):
    """The env creator of :data:`ENV_NAME`: ray's ``ParallelPettingZooEnv`` over
    :func:`build_parallel_env` (``env_config``: :meth:`EnvSettings.to_config`)."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(build_parallel_env(dict(env_config)))
