"""What the PettingZoo env's ``human`` agent sees of the core, and what it is rewarded for.

The human's counterpart of :mod:`hri_envs.views` (the team's): its observation (28,), the
observation's bounds and its reward terms, plain functions of a
:class:`~hri_envs.core.TransportCore` (the layout is in the
:mod:`hri_envs.cooperative_transport_v0` docstring).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hri_envs.checks import check_weights
from hri_envs.core import TickRecord, TransportCore
from hri_envs.skeleton import HumanState
from hri_envs.views import (
    C_DOT_BOUND,
    FIELD_CLIP,
    HUMAN_SPEED_BOUND,
    MARGIN_CLIP,
    POSITION_BOUND,
    PROGRESS_BOUND,
    VELOCITY_BOUND,
)

HUMAN_GOAL_STATION = "BS2"  # where the cooperative human is rewarded for walking to
HUMAN_OBS_DIM = 28
DISTANCE_CLIP = (-1.0, 10.0)  # m, the min human-robot distance as observed


@dataclass(frozen=True)
class HumanRewardWeights:
    """Weights of the cooperative human's reward (m walked towards BS2; contact flag)."""

    progress: float = 1.0
    contact: float = 10.0

    def __post_init__(self) -> None:
        check_weights("human_reward_weights", self)


def goal_distance(core: TransportCore, goal: np.ndarray) -> float:
    """The human pelvis's distance to ``goal`` (m); NaN without a human."""
    h = core.human_state
    return np.nan if h is None else float(np.linalg.norm(goal - h.pelvis_xy))


def human_observation(core: TransportCore, goal: np.ndarray, low: np.ndarray,
                      high: np.ndarray) -> np.ndarray:
    """The human's observation (28,) float32, clipped to (low, high); zeros without a human."""
    h: HumanState | None = core.human_state
    if h is None:
        return np.zeros(HUMAN_OBS_DIM, dtype=np.float32)
    f_min = core.safety.field_min
    pelvis = np.asarray(h.pelvis_xy)
    view = np.concatenate(
        [
            pelvis,
            h.pelvis_velocity,
            core.centroid - np.array([pelvis[0], pelvis[1], 0.0]),
            (core.q[:, :2] - pelvis).reshape(-1),
            core.qd[:, :2].reshape(-1),
            goal - pelvis,
            [core.c / core.trajectory.duration, core.c_dot],
            [np.clip((core.field_value - f_min) / f_min, *MARGIN_CLIP)],
            np.clip(core.field_per_robot / f_min, *FIELD_CLIP),
            [np.clip(core.min_distance, *DISTANCE_CLIP)],
        ]
    )
    return np.clip(view.astype(np.float32), low, high)


def human_observation_bounds(core: TransportCore) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the human's observation (28,) float32, the team observation's kin."""
    n = core.n_robots
    blocks = [
        (2, POSITION_BOUND), (2, HUMAN_SPEED_BOUND), (3, POSITION_BOUND),
        (2 * n, POSITION_BOUND), (2 * n, VELOCITY_BOUND), (2, POSITION_BOUND),
    ]
    low = [np.full(size, -bound) for size, bound in blocks]
    high = [np.full(size, bound) for size, bound in blocks]
    low += [[PROGRESS_BOUND[0], -C_DOT_BOUND], [MARGIN_CLIP[0]], np.full(n, FIELD_CLIP[0]),
            [DISTANCE_CLIP[0]]]
    high += [[PROGRESS_BOUND[1], C_DOT_BOUND], [MARGIN_CLIP[1]], np.full(n, FIELD_CLIP[1]),
             [DISTANCE_CLIP[1]]]
    return (np.concatenate(low).astype(np.float32), np.concatenate(high).astype(np.float32))


def human_reward_terms(core: TransportCore, records: list[TickRecord], mode: str,
                       weights: HumanRewardWeights, goal: np.ndarray,
                       goal_before: float) -> dict[str, float]:
    """The human's reward terms over one policy step's ticks: "adversarial" (minus the mean
    relative safety margin) or "cooperative" (progress towards the goal, contact)."""
    if mode == "adversarial":
        f_min = core.safety.field_min
        margins = np.clip([(r.safety_field - f_min) / f_min for r in records], *MARGIN_CLIP)
        return {"margin": -float(np.mean(margins))}
    return {
        "progress": weights.progress * (goal_before - goal_distance(core, goal)),
        "contact": -weights.contact * float(any(r.contact for r in records)),
    }
