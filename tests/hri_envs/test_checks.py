"""Every numeric keyword of ``gym.make`` and ``parallel_env`` is checked, in one line.

Finite, sign and order; the message names the keyword, the rule and the value.
"""

from __future__ import annotations

import math

import gymnasium as gym
import pytest

import hri_envs  # noqa: F401  (registers the env id)
from hri_envs import cooperative_transport_v0 as ct
from hri_envs.errors import ConfigurationError
from hri_envs.human_views import HumanRewardWeights
from hri_envs.sim import CameraSpec
from hri_envs.views import RewardWeights

ENV_ID = "hri_envs/CooperativeTransport-v0"

# (keyword arguments, what the message says), for both envs.
COMMON = [
    ({"field_min": -5}, "field_min must be a finite number > 0, got -5"),
    ({"field_min": 0.0}, "field_min must be a finite number > 0, got 0.0"),
    ({"field_min": math.nan}, "field_min must be a finite number > 0, got nan"),
    ({"field_min": "68"}, "field_min must be a finite number > 0, got '68'"),
    ({"field_min": True}, "field_min must be a finite number > 0, got True"),
    ({"policy_hz": 0}, "policy_hz must be a finite number > 0, got 0"),
    ({"control_hz": -100.0}, "control_hz must be a finite number > 0, got -100.0"),
    ({"physics_hz": math.inf}, "physics_hz must be a finite number > 0, got inf"),
    ({"policy_hz": 200.0}, "control_hz / policy_hz must be a whole number >= 1, got 0.5"),
    ({"control_hz": 300.0}, "physics_hz / control_hz must be a whole number >= 1"),
    ({"human_jitter": (-1.0, 0.3)}, r"human_jitter\[0\] \(time, s\) must be a finite "
                                    r"number >= 0, got -1.0"),
    ({"human_jitter": (1.0, math.nan)}, r"human_jitter\[1\] \(position, m\) must be"),
    ({"human_jitter": (1.0,)}, r"human_jitter must be None or \(time s, position m\)"),
    ({"human_jitter": "ab"}, r"human_jitter must be None or \(time s, position m\)"),
]
GYM_ONLY = [
    ({"max_episode_time": 0}, "max_episode_time must be a finite number > 0, got 0"),
    ({"max_episode_time": -3.0}, "max_episode_time must be a finite number > 0, got -3.0"),
    ({"max_episode_time": math.inf}, "max_episode_time must be a finite number > 0, got inf"),
]
PARALLEL_ONLY = [
    ({"max_cycles": 0}, "max_cycles must be an integer >= 1, got 0"),
    ({"max_cycles": 2.5}, "max_cycles must be an integer >= 1, got 2.5"),
]


def _ids(cases):
    return [",".join(f"{k}={v!r}" for k, v in kw.items()) for kw, _ in cases]


@pytest.mark.parametrize(("kwargs", "message"), COMMON + GYM_ONLY, ids=_ids(COMMON + GYM_ONLY))
def test_gym_make_rejects_a_bad_number_in_one_line(kwargs, message):
    with pytest.raises(ConfigurationError, match=message) as err:
        gym.make(ENV_ID, **kwargs)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(("kwargs", "message"), COMMON + PARALLEL_ONLY,
                         ids=_ids(COMMON + PARALLEL_ONLY))
def test_parallel_env_rejects_a_bad_number_in_one_line(kwargs, message):
    with pytest.raises(ConfigurationError, match=message) as err:
        ct.parallel_env(**kwargs)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(("make", "message"), [
    (lambda: RewardWeights(effort=-0.01),
     r"reward_weights.effort must be a finite number >= 0, got -0.01"),
    (lambda: RewardWeights(progress=math.nan), r"reward_weights.progress must be"),
    (lambda: HumanRewardWeights(contact=-1), r"human_reward_weights.contact must be"),
    (lambda: CameraSpec(width=0), r"camera.width must be an integer >= 1, got 0"),
    (lambda: CameraSpec(height=240.5), r"camera.height must be an integer >= 1"),
    (lambda: CameraSpec(fov_deg=180.0), r"camera.fov_deg must be a finite number > 0 and "
                                        r"<= 179, got 180.0"),
    (lambda: CameraSpec(distance=-1.0), r"camera.distance must be a finite number > 0"),
    (lambda: CameraSpec(target=(0.0, math.nan, 0.0)), r"camera.target\[1\] must be"),
], ids=["effort", "progress", "human-contact", "width", "height", "fov", "distance", "target"])
def test_the_parameter_dataclasses_check_their_numbers(make, message):
    with pytest.raises(ConfigurationError, match=message):
        make()


def test_the_defaults_and_the_edges_are_accepted():
    RewardWeights(effort=0.0)
    CameraSpec(fov_deg=179.0, width=1, height=1)
    env = ct.parallel_env(human_jitter=(0.0, 0.0), max_cycles=1, policy_hz=100)
    env.close()
    gym.make(ENV_ID, human_jitter=[1, 0.3], field_min=33).close()
