"""hri-envs: human-multi-robot safety environments in PyBullet.

Importing the package registers two Gymnasium ids::

    import gymnasium as gym
    import hri_envs  # noqa: F401

    env = gym.make("hri_envs/CooperativeTransport-v0")
    shielded = gym.make("hri_envs/CooperativeTransportShielded-v0")  # behind shields.CBFShield

so that libraries that take only an env id train behind the shield with no
code. Neither registration fixes a step limit: the env truncates itself after
``max_episode_time`` (150 s) of simulated time, and the spec ``gym.make`` records
carries the matching ``max_episode_steps`` (``ceil(max_episode_time * policy_hz)``).
"""

from gymnasium.envs.registration import register

from hri_envs.perception import Perception

__version__ = "0.1.0"
__all__ = ["Perception"]

register(
    id="hri_envs/CooperativeTransport-v0",
    entry_point="hri_envs.transport_env:CooperativeTransportEnv",
)
register(
    id="hri_envs/CooperativeTransportShielded-v0",
    entry_point="hri_envs.transport_env:make_shielded",
)
