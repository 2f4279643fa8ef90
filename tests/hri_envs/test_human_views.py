"""Tests of hri_envs.human_views: the human agent's observation, its bounds, its reward terms."""

from __future__ import annotations

import numpy as np
import pytest

from hri_envs import cooperative_transport_v0 as ct
from hri_envs.human_views import (
    HUMAN_OBS_DIM,
    HumanRewardWeights,
    goal_distance,
    human_observation,
    human_observation_bounds,
    human_reward_terms,
)


@pytest.fixture(scope="module")
def core():
    env = ct.parallel_env(human="agent")
    env.reset(seed=0)
    yield env.core
    env.close()


def test_the_layout_of_the_docstring(core):
    low, high = human_observation_bounds(core)
    assert low.shape == high.shape == (HUMAN_OBS_DIM,) and (low < high).all()
    goal = core.cell.station("BS2")
    obs = human_observation(core, goal, low, high)
    assert obs.dtype == np.float32 and obs.shape == (HUMAN_OBS_DIM,)
    assert ((low <= obs) & (obs <= high)).all()
    h = core.human_state
    np.testing.assert_allclose(obs[0:2], h.pelvis_xy, rtol=1e-6)
    np.testing.assert_allclose(obs[7:9], core.q[0, :2] - h.pelvis_xy, rtol=1e-6)
    np.testing.assert_allclose(obs[19:21], goal - h.pelvis_xy, rtol=1e-6)
    assert obs[23] == pytest.approx(
        (core.field_value - core.safety.field_min) / core.safety.field_min, rel=1e-6)
    assert goal_distance(core, goal) == pytest.approx(np.linalg.norm(obs[19:21]), rel=1e-6)


def test_no_human_sees_zeros():
    env = ct.parallel_env(human="none")
    env.reset(seed=0)
    low, high = human_observation_bounds(env.core)
    goal = env.core.cell.station("BS2")
    assert not human_observation(env.core, goal, low, high).any()
    assert np.isnan(goal_distance(env.core, goal))
    env.close()


def test_reward_terms_without_ticks_of_contact(core):
    goal = core.cell.station("BS2")
    before = goal_distance(core, goal) + 0.25  # as if the human had walked 0.25 m closer
    terms = human_reward_terms(core, [], "cooperative", HumanRewardWeights(progress=2.0),
                               goal, before)
    assert terms == {"progress": pytest.approx(0.5), "contact": 0.0}
