"""One stable-baselines3 policy for all agents of a PettingZoo env (parameter sharing).

:func:`shared_policy_vec_env` turns a ``cooperative_transport_v0`` parallel env
(plain or behind :class:`shields.ParallelCBFShield`) into an SB3 ``VecEnv`` whose
sub-envs are the agents: :class:`hri_envs.shared_spaces.SharedSpaces` gives them
one observation and one action space, SuperSuit's ``pettingzoo_env_to_vec_env_v1``
makes the agents the vector's entries and ``concat_vec_envs_v1`` runs
``n_copies`` independent copies of the env side by side (``n_copies * n_agents``
entries)::

    from stable_baselines3 import PPO
    from agents.parameter_sharing import shared_policy_vec_env
    from hri_envs import cooperative_transport_v0
    from shields import ParallelCBFShield

    venv = shared_policy_vec_env(ParallelCBFShield(cooperative_transport_v0.parallel_env()),
                                 n_copies=2)
    PPO("MlpPolicy", venv).learn(10_000)

Needs SuperSuit (the ``rl`` extra). Every agent shares the policy, so with
``human="agent"`` the human learns with the team's network on its own reward;
train an adversarial human separately (``agents.train_human``).
"""

from __future__ import annotations

from typing import Any

from pettingzoo import ParallelEnv

from agents.errors import InputError
from hri_envs.shared_spaces import SharedSpaces

BASE_CLASSES = ("stable_baselines3", "gymnasium")


def shared_policy_vec_env(
    env: ParallelEnv, n_copies: int = 1, *, num_cpus: int = 0,
    base_class: str = "stable_baselines3",
) -> Any:
    """An SB3 (or Gymnasium) vector env over every agent of ``n_copies`` copies of ``env``.

    Args:
        env: the parallel env; it is copied (cloudpickle), each copy with its own
            simulator, and ``env`` itself is not stepped.
        n_copies: independent copies side by side.
        num_cpus: SuperSuit worker processes (0: all in this process).
        base_class: "stable_baselines3" or "gymnasium".

    Raises:
        InputError: SuperSuit is missing, or a bad ``n_copies`` / ``base_class``.
    """
    if base_class not in BASE_CLASSES:
        raise InputError(f"base_class must be one of {BASE_CLASSES}, got {base_class!r}")
    if isinstance(n_copies, bool) or not isinstance(n_copies, int) or n_copies < 1:
        raise InputError(f"n_copies must be an integer >= 1, got {n_copies!r}")
    try:
        import supersuit
    except ImportError as exc:
        raise InputError(
            f"parameter sharing needs SuperSuit ({exc.name} is missing): "
            "pip install 'hri-envs[rl]'"
        ) from exc
    vec = supersuit.pettingzoo_env_to_vec_env_v1(SharedSpaces(env))
    venv = supersuit.concat_vec_envs_v1(vec, n_copies, num_cpus=num_cpus, base_class="gymnasium")
    return venv if base_class == "gymnasium" else _seeded_sb3_vec_env(venv)


def _seeded_sb3_vec_env(venv: Any) -> Any:
    """SuperSuit's SB3 adapter, seeded: SB3 calls ``seed()`` (``PPO(seed=...)``), which
    SuperSuit's adapter forwards to a vector env without one and never uses at reset."""
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeededSB3VecEnv(SB3VecEnvWrapper):
        _next_seed: int | None = None

        def seed(self, seed: int | None = None) -> list[int | None]:
            self._next_seed = seed  # SB3's meaning: the seed of the next reset
            return [None if seed is None else seed + k for k in range(self.num_envs)]

        def reset(self, seed: int | None = None, options: dict | None = None):
            seed = self._next_seed if seed is None else seed
            self._next_seed = None
            observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
            return observations

    return SeededSB3VecEnv(venv)
