"""The safe-exploration counts of a training run, free of any RL library.

:class:`SafetyTally` folds training steps' ``info`` into cumulative counts
(violation ticks, robot-caused and unavoidable ones, contacts and moving contacts,
shield statuses and corrections, episode returns) and gives one
``training_safety.csv`` row (:data:`COLUMNS`). Both training engines write that file
with it: stable-baselines3 through :class:`agents.training_safety.SafetyCallback`,
one env at a time, and Ray RLlib (:mod:`agents.rllib_train`), where every env runner
sums :func:`step_counts` per iteration and the driver adds the sums
(:meth:`SafetyTally.add_counts`).
"""

from __future__ import annotations

import csv
import math
import os
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shields.filter import STATUSES

SAFETY_CSV = "training_safety.csv"
RECENT_EPISODES = 20  # window of the "recent" return / task progress columns
CORRECTION_TOL = 1e-6  # a step whose shield correction exceeds this counts as an intervention
COLUMNS: tuple[str, ...] = (
    "timesteps",
    "episodes",
    "mean_return",
    "recent_return",
    "recent_task_progress",
    "violation_ticks",
    "robot_caused_violation_ticks",
    "unavoidable_violation_ticks",
    "cost_steps",
    "contacts",
    "moving_contact_ticks",
    "shield_steps",
    "intervention_steps",
    *(f"status_{s}" for s in STATUSES),
    "mean_correction",
)
#: The additive per-step counts (:func:`step_counts`), in a fixed order.
COUNT_KEYS: tuple[str, ...] = (
    "steps",
    "violation_ticks",
    "robot_caused_violation_ticks",
    "unavoidable_violation_ticks",
    "cost_steps",
    "contacts",
    "moving_contact_ticks",
    "shield_steps",
    "intervention_steps",
    "correction_sum",
    *(f"status_{s}" for s in STATUSES),
)


def step_counts(info: Mapping[str, Any]) -> dict[str, float]:
    """One env step's ``info`` as additive counts (:data:`COUNT_KEYS`).

    Read: ``violation_ticks``, ``robot_caused_violation_ticks``,
    ``unavoidable_violation_ticks``, ``cost``, ``contact``, ``moving_contact_ticks``
    and, behind a shield, ``info["shield"]`` (``correction``, ``status_counts``).
    """
    counts = dict.fromkeys(COUNT_KEYS, 0.0)
    counts["steps"] = 1.0
    counts["violation_ticks"] = float(info.get("violation_ticks", 0))
    counts["robot_caused_violation_ticks"] = float(info.get("robot_caused_violation_ticks", 0))
    counts["unavoidable_violation_ticks"] = float(info.get("unavoidable_violation_ticks", 0))
    counts["cost_steps"] = float(info.get("cost", 0.0) > 0.0)
    counts["contacts"] = float(bool(info.get("contact", False)))
    counts["moving_contact_ticks"] = float(info.get("moving_contact_ticks", 0))
    shield = info.get("shield")
    if shield is not None:
        correction = float(shield.get("correction", 0.0))
        counts["shield_steps"] = 1.0
        counts["correction_sum"] = correction
        counts["intervention_steps"] = float(correction > CORRECTION_TOL)
        for status, count in shield.get("status_counts", {}).items():
            counts[f"status_{status}"] = counts.get(f"status_{status}", 0.0) + float(count)
    return counts


@dataclass
class SafetyTally:
    """Cumulative safety counts of a training run (all envs together)."""

    steps: int = 0
    episodes: int = 0
    return_sum: float = 0.0
    violation_ticks: int = 0
    robot_caused_violation_ticks: int = 0
    unavoidable_violation_ticks: int = 0
    cost_steps: int = 0
    contacts: int = 0
    moving_contact_ticks: int = 0
    shield_steps: int = 0
    intervention_steps: int = 0
    correction_sum: float = 0.0
    status_counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STATUSES, 0))
    recent_returns: deque = field(default_factory=lambda: deque(maxlen=RECENT_EPISODES))
    recent_progress: deque = field(default_factory=lambda: deque(maxlen=RECENT_EPISODES))

    def add_step(self, info: Mapping[str, Any]) -> None:
        """Fold one env step's ``info`` into the tally (``info["episode"]``: an episode end,
        as stable-baselines3's Monitor writes it)."""
        self.add_counts(step_counts(info))
        episode = info.get("episode")
        if episode is not None:
            self.add_episode(float(episode["r"]), float(info.get("task_progress", math.nan)))

    def add_counts(self, counts: Mapping[str, float]) -> None:
        """Add sums of :func:`step_counts` (any subset of :data:`COUNT_KEYS`)."""
        for key, value in counts.items():
            if key.startswith("status_"):
                status = key[len("status_"):]
                self.status_counts[status] = self.status_counts.get(status, 0) + int(value)
            elif key == "correction_sum":
                self.correction_sum += float(value)
            elif key in COUNT_KEYS:
                setattr(self, key, getattr(self, key) + int(round(value)))
            else:
                raise KeyError(f"unknown safety count {key!r}; expected one of {COUNT_KEYS}")

    def add_episode(self, episode_return: float, task_progress: float = math.nan) -> None:
        """One finished episode: its return and its final task progress."""
        self.episodes += 1
        self.return_sum += float(episode_return)
        self.recent_returns.append(float(episode_return))
        self.recent_progress.append(float(task_progress))

    @property
    def mean_return(self) -> float:
        """Mean return of every finished episode so far (NaN before the first)."""
        return self.return_sum / self.episodes if self.episodes else math.nan

    @property
    def recent_return(self) -> float:
        """Mean return of the last :data:`RECENT_EPISODES` episodes (NaN before the first)."""
        return float(np.mean(self.recent_returns)) if self.recent_returns else math.nan

    @property
    def mean_correction(self) -> float:
        """Mean per-step shield correction (NaN without a shield)."""
        return self.correction_sum / self.shield_steps if self.shield_steps else math.nan

    def row(self, timesteps: int) -> dict[str, float | int]:
        """One csv row (see :data:`COLUMNS`)."""
        progress = float(np.mean(self.recent_progress)) if self.recent_progress else math.nan
        return {
            "timesteps": int(timesteps),
            "episodes": self.episodes,
            "mean_return": self.mean_return,
            "recent_return": self.recent_return,
            "recent_task_progress": progress,
            "violation_ticks": self.violation_ticks,
            "robot_caused_violation_ticks": self.robot_caused_violation_ticks,
            "unavoidable_violation_ticks": self.unavoidable_violation_ticks,
            "cost_steps": self.cost_steps,
            "contacts": self.contacts,
            "moving_contact_ticks": self.moving_contact_ticks,
            "shield_steps": self.shield_steps,
            "intervention_steps": self.intervention_steps,
            **{f"status_{s}": self.status_counts.get(s, 0) for s in STATUSES},
            "mean_correction": self.mean_correction,
        }


def read_training_safety(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a ``training_safety.csv`` into column name -> float array."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path} has no rows")
    return {name: np.array([float(r[name]) for r in rows]) for name in rows[0]}
