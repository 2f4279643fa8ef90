"""CostStepAdapter: the Safety-Gymnasium / OmniSafe step, cost apart (issue 15, item 9)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hri_envs  # noqa: F401  (registers the env id)
from hri_envs.errors import ConfigurationError
from hri_envs.safe_rl import COST_MODES, CostStepAdapter, step_cost

ENV_ID = "hri_envs/CooperativeTransport-v0"
# The field is ~150 with the human far: 1e4 makes every tick a violation, 1 none.
ALWAYS_VIOLATED = 1.0e4
NEVER_VIOLATED = 1.0
STEPS = 3


def run(field_min: float, cost: str) -> list[tuple]:
    env = CostStepAdapter(gym.make(ENV_ID, field_min=field_min), cost=cost)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and "cost" in info
    out = [env.step(np.zeros(25, np.float32)) for _ in range(STEPS)]
    env.close()
    return out


@pytest.mark.parametrize("cost", COST_MODES)
def test_step_returns_six_values_with_the_cost_third(cost):
    for obs, reward, c, terminated, truncated, info in run(ALWAYS_VIOLATED, cost):
        assert obs.shape == (119,)
        assert isinstance(reward, float) and isinstance(c, float)
        assert isinstance(terminated, bool) and isinstance(truncated, bool)
        assert c == step_cost(info, cost) > 0.0
    for *_, c, _, _, info in run(NEVER_VIOLATED, cost):
        assert c == 0.0 == info["cost"]


def test_the_three_costs_on_a_violating_step():
    *_, c, _, _, info = run(ALWAYS_VIOLATED, "binary")[-1]
    assert c == info["cost"] == 1.0
    assert step_cost(info, "fraction") == 1.0  # every tick of the step violated
    shortfall = (ALWAYS_VIOLATED - info["safety_field"]) / ALWAYS_VIOLATED
    assert step_cost(info, "shortfall") == pytest.approx(shortfall, rel=1e-2)


def test_an_unknown_cost_is_refused():
    with pytest.raises(ConfigurationError, match="cost must be one of"):
        CostStepAdapter(gym.make(ENV_ID), cost="squared")
    with pytest.raises(ConfigurationError, match="cost must be one of"):
        step_cost({}, "squared")
