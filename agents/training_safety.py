"""Safe-exploration accounting during training, and its plot.

:class:`SafetyCallback` is a stable-baselines3 callback that reads every
training step's ``info`` (``violation_ticks``, ``robot_caused_violation_ticks``,
``info["shield"]["status_counts"]`` and ``info["shield"]["correction"]``, the
Monitor's ``info["episode"]``) and writes one row of cumulative counts to
``training_safety.csv`` per rollout (on-policy algorithms such as PPO) or every
``log_freq`` steps (off-policy algorithms such as SAC). The same numbers go to
the SB3 logger under ``safety/`` (stdout, csv, TensorBoard). The counts and the
columns are :mod:`agents.safety_tally`'s (shared with the RLlib engine).

:func:`read_training_safety` reads the csv back; :func:`plot_training_comparison`
draws return and violations against timesteps for a shielded and an unshielded
run.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from agents.safety_tally import (  # noqa: F401  (re-exported: this module's API before)
    COLUMNS,
    CORRECTION_TOL,
    RECENT_EPISODES,
    SAFETY_CSV,
    SafetyTally,
    read_training_safety,
)

DEFAULT_LOG_FREQ = 1000  # steps between rows for off-policy algorithms


class SafetyCallback(BaseCallback):
    """Count violations and shield interventions while a model trains.

    Args:
        csv_path: where to write the rows (created, header first; appended and
            flushed row by row, so a crashed run keeps what it measured).
        log_freq: steps (``model.num_timesteps``) between rows for off-policy
            algorithms; on-policy algorithms write one row per rollout.
        verbose: SB3 verbosity.
    """

    def __init__(
        self, csv_path: str | os.PathLike[str], log_freq: int = DEFAULT_LOG_FREQ, verbose: int = 0
    ) -> None:
        super().__init__(verbose)
        if log_freq < 1:
            raise ValueError(f"log_freq must be >= 1, got {log_freq}")
        self.csv_path = Path(csv_path)
        self.log_freq = int(log_freq)
        self.tally = SafetyTally()
        self._per_rollout = False
        self._last_row_at = 0

    def _on_training_start(self) -> None:
        self._per_rollout = isinstance(self.model, OnPolicyAlgorithm)
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        with self.csv_path.open("w", newline="") as fh:
            csv.DictWriter(fh, fieldnames=list(COLUMNS)).writeheader()

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            self.tally.add_step(info)
        if not self._per_rollout and self.num_timesteps - self._last_row_at >= self.log_freq:
            self._write_row()
        return True

    def _on_rollout_end(self) -> None:
        if self._per_rollout:
            self._write_row()

    def _on_training_end(self) -> None:
        if self.num_timesteps != self._last_row_at:
            self._write_row()

    def _write_row(self) -> None:
        row = self.tally.row(self.num_timesteps)
        self._last_row_at = self.num_timesteps
        with self.csv_path.open("a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=list(COLUMNS)).writerow(row)
        for key in ("violation_ticks", "robot_caused_violation_ticks", "intervention_steps",
                    "mean_correction", "recent_task_progress"):
            value = row[key]
            if not (isinstance(value, float) and math.isnan(value)):
                self.logger.record(f"safety/{key}", value)


def plot_training_comparison(
    csv_paths: Sequence[str | os.PathLike[str]],
    out_png: str | os.PathLike[str],
    *,
    labels: Sequence[str] = ("shielded", "unshielded"),
    title: str | None = None,
) -> Path:
    """Draw return and violation ticks against timesteps for several runs -> PNG.

    Args:
        csv_paths: one ``training_safety.csv`` per run (typically shielded, unshielded).
        out_png: the figure to write.
        labels: one legend label per run.
        title: figure title.

    Returns:
        The path of the PNG.
    """
    if len(labels) != len(csv_paths):
        raise ValueError(f"got {len(csv_paths)} csv files but {len(labels)} labels")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_ret, ax_vio) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    for path, label in zip(csv_paths, labels):
        data = read_training_safety(path)
        _plot_run(ax_ret, ax_vio, data, label)
    ax_ret.set_ylabel(f"episode return\n(mean of last {RECENT_EPISODES})")
    ax_vio.set_ylabel("violation ticks (cumulative)")
    ax_vio.set_xlabel("training timesteps")
    for ax in (ax_ret, ax_vio):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def _plot_run(ax_ret, ax_vio, data: dict[str, np.ndarray], label: str) -> None:
    steps = data["timesteps"]
    (line,) = ax_ret.plot(steps, data["recent_return"], label=label)
    color = line.get_color()
    ax_vio.plot(steps, data["violation_ticks"], color=color, label=f"{label}: all")
    ax_vio.plot(
        steps, data["robot_caused_violation_ticks"], color=color, linestyle="--",
        label=f"{label}: robot-caused",
    )
