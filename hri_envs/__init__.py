"""hri-envs: human-multi-robot safety environments in PyBullet.

Importing the package registers ``hri_envs/CooperativeTransport-v0``::

    import gymnasium as gym
    import hri_envs  # noqa: F401

    env = gym.make("hri_envs/CooperativeTransport-v0")
"""

from gymnasium.envs.registration import register

__version__ = "0.1.0"

# 150 s of simulated time at the default policy rate of 10 Hz.
MAX_EPISODE_STEPS = 1500

register(
    id="hri_envs/CooperativeTransport-v0",
    entry_point="hri_envs.transport_env:CooperativeTransportEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
)
