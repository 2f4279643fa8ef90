"""The cost as a separate step value, as Safety-Gymnasium and OmniSafe return it.

:class:`CostStepAdapter` turns ``step`` into
``(obs, reward, cost, terminated, truncated, info)`` (``reset`` is unchanged)::

    env = CostStepAdapter(CBFShield(gym.make("hri_envs/CooperativeTransport-v0")))
    obs, info = env.reset(seed=0)
    obs, reward, cost, terminated, truncated, info = env.step(action)

The cost of a step, from its ``info`` (:func:`step_cost`):

* ``"binary"`` (default): ``info["cost"]``, 1.0 if any control tick of the step
  had F-bar < F-bar_min, else 0.0 (what Safety-Gymnasium's cost threshold counts);
* ``"fraction"``: the fraction of the step's control ticks that violated,
  ``violation_ticks / control_ticks``;
* ``"shortfall"``: how far the step went below F-bar_min, relative,
  ``max(0, -safety_margin_min) / safety_field_min`` (0 while safe, continuous,
  graded by severity).

The result is not a Gymnasium env any more (six values from ``step``): wrap it
last, after the shield and any Gymnasium wrapper.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym

from hri_envs.errors import ConfigurationError

COST_MODES = ("binary", "fraction", "shortfall")


def step_cost(info: Mapping[str, Any], mode: str = "binary") -> float:
    """The cost of one step from its ``info`` (module docstring)."""
    if mode == "binary":
        return float(info["cost"])
    if mode == "fraction":
        ticks = int(info["control_ticks"])
        return float(info["violation_ticks"]) / ticks if ticks else 0.0
    if mode == "shortfall":
        return max(0.0, -float(info["safety_margin_min"])) / float(info["safety_field_min"])
    raise ConfigurationError(f"cost must be one of {COST_MODES}, got {mode!r}")


class CostStepAdapter(gym.Wrapper):
    """``step -> (obs, reward, cost, terminated, truncated, info)`` (module docstring).

    Args:
        env: a CooperativeTransport-v0 env, shielded or not.
        cost: "binary", "fraction" or "shortfall".
    """

    def __init__(self, env: gym.Env, cost: str = "binary") -> None:
        if cost not in COST_MODES:
            raise ConfigurationError(f"cost must be one of {COST_MODES}, got {cost!r}")
        super().__init__(env)
        self.cost = cost

    def step(self, action: Any) -> tuple[Any, float, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, step_cost(info, self.cost), terminated, truncated, info
