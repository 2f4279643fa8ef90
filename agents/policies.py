"""Policies with stable-baselines3's ``predict`` interface.

* :class:`PaperController`: the paper's controller, u_c,n = k_cd (1 - c_dot)
  (eq. 37), u_n = 0. Behind the shield it is the paper's method.
* :class:`RandomPolicy`: uniform actions in the box (a seeded Generator).
* :class:`AdversarialPolicy`: c_ddot at its maximum and delta_u pushing one
  joint of every robot towards a limit, the worst case a shield must stop.

All three read the observation layout of ``CooperativeTransport-v0``
(``hri_envs.transport_env``) and return actions in its normalised box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hri_envs.transport_env import N_ACTION, OBS_C_DOT

K_CD = 4.0  # paper, Sec. VI
C_DDOT_MAX = 10.0  # the env's action scale, hri_envs.core.ActionScale
ADVERSARIAL_JOINT = 0  # base_x: the heaviest, slowest-to-brake joint


def _batch(obs: np.ndarray) -> tuple[np.ndarray, bool]:
    obs = np.asarray(obs, dtype=np.float64)
    if obs.ndim == 1:
        return obs[None], False
    if obs.ndim != 2:
        raise ValueError(f"observation must be 1-D or a 2-D batch, got shape {obs.shape}")
    return obs, True


@dataclass
class PaperController:
    """u_c,n = k_cd (1 - c_dot), delta_u = 0 (eq. 37)."""

    k_cd: float = K_CD
    c_ddot_max: float = C_DDOT_MAX

    def __post_init__(self) -> None:
        if not (np.isfinite(self.k_cd) and self.k_cd > 0):
            raise ValueError(f"k_cd must be positive, got {self.k_cd}")

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs, batched = _batch(observation)
        action = np.zeros((obs.shape[0], N_ACTION), dtype=np.float32)
        c_ddot = self.k_cd * (1.0 - obs[:, OBS_C_DOT])
        action[:, 0] = np.clip(c_ddot / self.c_ddot_max, -1.0, 1.0)
        return (action if batched else action[0]), state


class RandomPolicy:
    """Uniform random actions in [-1, 1]^25 from a seeded numpy Generator."""

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs, batched = _batch(observation)
        action = self.rng.uniform(-1.0, 1.0, (obs.shape[0], N_ACTION)).astype(np.float32)
        return (action if batched else action[0]), state


@dataclass
class AdversarialPolicy:
    """Always c_ddot = max and delta_u = +max on one joint of every robot."""

    joint: int = ADVERSARIAL_JOINT
    sign: float = 1.0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs, batched = _batch(observation)
        action = np.zeros((obs.shape[0], N_ACTION), dtype=np.float32)
        action[:, 0] = 1.0
        action[:, 1 + self.joint :: 8] = np.sign(self.sign)
        return (action if batched else action[0]), state


POLICIES = {"paper": PaperController, "random": RandomPolicy, "adversarial": AdversarialPolicy}
