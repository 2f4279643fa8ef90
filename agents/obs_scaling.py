"""Fixed observation scales of ``CooperativeTransport-v0``, free of any RL library.

Both training engines divide the team observation (119,) by these per-entry scales
and clip it to ``+-OBS_CLIP``, so the policy's MLP sees entries of order 1:
stable-baselines3 inside the policy (:class:`agents.sb3_model.ScaledObservation`),
Ray RLlib in the env runners' env (:mod:`agents.rllib_env`).
"""

from __future__ import annotations

import numpy as np

# Fixed observation scales (divide) per slice of the CooperativeTransport-v0 layout
# (hri_envs.transport_env): everything of order 1 for the MLP.
OBS_SCALE_SLICES: tuple[tuple[int, int, float], ...] = (
    (0, 18, 1.0),  # arm joints (rad)
    (18, 24, 1.0),  # platform x, y relative to the load centroid (m)
    (24, 48, 1.0),  # joint velocities
    (48, 50, 1.0),  # c / T, c_dot
    (50, 68, 50.0),  # tracking error (mm, mrad)
    (68, 113, 3.0),  # human points relative to the load centroid (m)
    (113, 115, 1.0),  # human pelvis velocity (m/s)
    (115, 119, 3.0),  # safety margin and per-robot field ratios (clipped to <= 10)
)
OBS_CLIP = 10.0  # scaled observations are clipped to +-OBS_CLIP
TRANSPORT_OBS_SHAPE = (OBS_SCALE_SLICES[-1][1],)


def transport_obs_scale() -> tuple[float, ...]:
    """The per-entry divisors of :data:`OBS_SCALE_SLICES` as one tuple (length 119)."""
    scale = np.ones(TRANSPORT_OBS_SHAPE[0])
    for start, stop, value in OBS_SCALE_SLICES:
        scale[start:stop] = value
    return tuple(float(v) for v in scale)


def scale_team_observation(obs: np.ndarray) -> np.ndarray:
    """clip(obs / scale, +-OBS_CLIP) on the first 119 entries (float32); any entries after
    them (a robot's one-hot index) pass unchanged."""
    x = np.asarray(obs, dtype=np.float32)
    n = TRANSPORT_OBS_SHAPE[0]
    inv = _INV_SCALE
    head = np.clip(x[..., :n] * inv, -OBS_CLIP, OBS_CLIP)
    return np.concatenate([head, x[..., n:]], axis=-1).astype(np.float32, copy=False)


_INV_SCALE = (1.0 / np.asarray(transport_obs_scale())).astype(np.float32)
