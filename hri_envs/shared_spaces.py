"""One observation and one action space for every agent: parameter sharing.

The agents of ``cooperative_transport_v0`` are heterogeneous (robots ``(122,)``
observations and ``(8,)`` actions, the scaler ``(119,)`` and ``(1,)``, the human
``(28,)`` and ``(2,)`` in m/s). SuperSuit's ``pettingzoo_env_to_vec_env_v1``, and
so one SB3 policy shared by all agents, needs the same spaces for all.
:class:`SharedSpaces` gives every agent

* the observation ``[own observation, zero-padded to the longest; one-hot kind]``
  (kinds by name prefix: ``robot``, ``scaler``, ``human``), a Box whose bounds
  cover every agent's;
* the action ``Box(-1, 1, (longest,))``: an agent reads its first entries, mapped
  affinely onto its own box (the human's ``[-1, 1]`` is ``[-1.6, 1.6]`` m/s), and
  ignores the rest.

::

    from hri_envs import cooperative_transport_v0
    from hri_envs.shared_spaces import SharedSpaces

    env = SharedSpaces(cooperative_transport_v0.parallel_env())
    # an SB3 VecEnv over every agent: agents.parameter_sharing.shared_policy_vec_env
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from hri_envs.errors import ConfigurationError

__all__ = ["SharedSpaces", "agent_kind"]


def agent_kind(agent: str) -> str:
    """``robot_1`` -> ``robot``: the name without its ``_<number>``."""
    return agent.rsplit("_", 1)[0]


class SharedSpaces(BaseParallelWrapper):
    """A ParallelEnv whose agents all have the same spaces (module docstring).

    Args:
        env: a ParallelEnv whose agents have flat float Box spaces.

    Attributes:
        kinds: the agent kinds, in the order of their one-hot entry.
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        agents = list(env.possible_agents)
        boxes = [(env.observation_space(a), env.action_space(a)) for a in agents]
        for agent, (obs, act) in zip(agents, boxes, strict=True):
            if not (isinstance(obs, spaces.Box) and isinstance(act, spaces.Box)
                    and len(obs.shape) == 1 and len(act.shape) == 1):
                raise ConfigurationError(
                    f"SharedSpaces needs flat Box spaces; agent {agent!r} has {obs} and {act}"
                )
        self.kinds: tuple[str, ...] = tuple(dict.fromkeys(agent_kind(a) for a in agents))
        self._obs_len = max(obs.shape[0] for obs, _ in boxes)
        self._act_len = max(act.shape[0] for _, act in boxes)
        low = np.zeros(self._obs_len, np.float32)
        high = np.zeros(self._obs_len, np.float32)
        for obs, _ in boxes:  # the padding zeros are inside every bound
            low[: obs.shape[0]] = np.minimum(low[: obs.shape[0]], obs.low)
            high[: obs.shape[0]] = np.maximum(high[: obs.shape[0]], obs.high)
        n_kinds = len(self.kinds)
        self._obs_space = spaces.Box(
            np.concatenate([low, np.zeros(n_kinds, np.float32)]),
            np.concatenate([high, np.ones(n_kinds, np.float32)]),
            (self._obs_len + n_kinds,), np.float32,
        )
        self._act_space = spaces.Box(-1.0, 1.0, (self._act_len,), np.float32)
        self._one_hot = {k: np.eye(n_kinds, dtype=np.float32)[i] for i, k in enumerate(self.kinds)}

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        return self._shared(observations), infos

    def step(self, actions: dict[str, Any]):
        own = {agent: self.own_action(agent, a) for agent, a in actions.items()}
        observations, rewards, terminations, truncations, infos = self.env.step(own)
        return self._shared(observations), rewards, terminations, truncations, infos

    def own_action(self, agent: str, action: Any) -> np.ndarray:
        """A shared action -> the agent's own: its first entries, mapped onto its box."""
        box = self.env.action_space(agent)
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(-1), -1.0, 1.0)
        if a.shape != (self._act_len,):
            raise ConfigurationError(
                f"a shared action must have shape ({self._act_len},), got {a.shape} "
                f"for agent {agent!r}"
            )
        half = 0.5 * (box.high - box.low)
        return (box.low + half + a[: box.shape[0]] * half).astype(box.dtype)  # exact on [-1, 1]

    def shared_observation(self, agent: str, observation: np.ndarray) -> np.ndarray:
        """An agent's own observation -> the shared one (padded, with its kind)."""
        padded = np.zeros(self._obs_len, np.float32)
        padded[: len(observation)] = observation
        return np.concatenate([padded, self._one_hot[agent_kind(agent)]])

    def _shared(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self.shared_observation(a, o) for a, o in observations.items()}
