"""Paired shielded-vs-unshielded episodes of one policy, with bootstrap confidence intervals.

Episode k of each arm resets with seed ``S + k``: the scripted human gets the
same jitter (``HUMAN_JITTER``) in both arms, and a random policy the same seed,
so the arms differ only by the shield. ``terminate_on_contact`` is off by
default so that both arms run the same scenario (the default human path
touches the robots even when they stand still; contact shows in min_distance).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.output import write_csv, write_json
from agents.policy_loading import PolicySpec
from agents.progress import Progress
from agents.rollout import (
    EnvConfig,
    EpisodeMeter,
    EpisodeMetrics,
    control_period,
    make_env,
    rollout,
)
from agents.tables import fmt, format_table

HUMAN_JITTER = (1.0, 0.3)  # (time s, position m) per reset
POLICY_HZ = 10.0  # the env's default policy rate
EPISODE_TIME_CAP_S = 150.0  # the env's default truncation
BOOTSTRAP_RESAMPLES = 2000
CONFIDENCE = 0.95
ARMS: tuple[str, ...] = ("shielded", "unshielded")  # the order of every table

# (column, label) of each per-episode metric, in table order.
METRICS: tuple[tuple[str, str], ...] = (
    ("return", "return"),
    ("completion_time_s", "task completion time (s)"),
    ("violation_ticks", "violation ticks"),
    ("robot_caused_violation_ticks", "robot-caused violation ticks"),
    ("unavoidable_violation_ticks", "  of them unavoidable"),
    ("contact_ticks", "contact ticks"),
    ("moving_contact_ticks", "contact ticks with moving robots"),
    ("min_field_margin", "min F-bar - F-bar_min"),
    ("min_distance_m", "min human-robot distance (m)"),
    ("time_c_dot_below_1_s", "time with c_dot < 1 (s)"),
    ("relaxed_ticks", "shield relaxed ticks (QP infeasible: stop)"),
    ("stopped_ticks", "shield stopped ticks (stop holds)"),
    ("fallback_ticks", "shield fallback ticks (solver failed: stop)"),
    ("failed", "failure rate (avoidable robot-caused or moving contact)"),
)
EPISODE_COLUMNS: tuple[str, ...] = (
    "policy", "episode", "seed", "arm", *(key for key, _ in METRICS), "sim_time_s",
    "torque_saturations",
)


@dataclass(frozen=True)
class CompareConfig:
    """Settings of ``hri compare``.

    Attributes:
        policy: the resolved ``--policy``.
        episodes: paired episodes (>= 1).
        seed: seed of the first episode; also seeds the bootstrap.
        out: output directory (must exist and be writable).
        duration_s: truncate each episode after this many simulated seconds (None: 150 s).
        terminate_on_contact: end an episode when the human touches a robot.
        progress: draw a progress bar.
    """

    policy: PolicySpec
    episodes: int
    seed: int = 0
    out: Path = Path("results")
    duration_s: float | None = None
    terminate_on_contact: bool = False
    progress: bool = True

    def env_config(self, shielded: bool) -> EnvConfig:
        return EnvConfig(
            shielded=shielded,
            policy_hz=POLICY_HZ,
            human_jitter=HUMAN_JITTER,
            terminate_on_contact=self.terminate_on_contact,
            max_episode_time=self.duration_s or EPISODE_TIME_CAP_S,
        )


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode of one arm."""

    episode: int
    seed: int
    arm: str
    metrics: EpisodeMetrics

    def row(self, policy: str) -> dict[str, Any]:
        m = self.metrics
        return {
            "policy": policy, "episode": self.episode, "seed": self.seed, "arm": self.arm,
            "return": m.episode_return, "completion_time_s": m.completion_time_s,
            "violation_ticks": m.violation_ticks,
            "robot_caused_violation_ticks": m.robot_caused_violation_ticks,
            "unavoidable_violation_ticks": m.unavoidable_violation_ticks,
            "contact_ticks": m.contact_ticks, "moving_contact_ticks": m.moving_contact_ticks,
            "min_field_margin": m.min_field_margin, "min_distance_m": m.min_distance_m,
            "time_c_dot_below_1_s": m.time_c_dot_below_1_s,
            "relaxed_ticks": m.relaxed_ticks, "stopped_ticks": m.stopped_ticks,
            "fallback_ticks": m.fallback_ticks,
            "failed": float(m.failed), "sim_time_s": m.sim_time_s,
            "torque_saturations": m.torque_saturations,
        }


@dataclass(frozen=True)
class Interval:
    """A mean with its bootstrap confidence interval; n: the finite values used."""

    mean: float
    low: float
    high: float
    n: int

    def text(self, digits: int = 3) -> str:
        if math.isnan(self.mean):
            return "n/a"
        return f"{fmt(self.mean, digits)} [{fmt(self.low, digits)}, {fmt(self.high, digits)}]"


def bootstrap_mean(
    values: Sequence[float], rng: np.random.Generator, *,
    resamples: int = BOOTSTRAP_RESAMPLES, confidence: float = CONFIDENCE,
) -> Interval:
    """Mean of the finite ``values`` and its percentile-bootstrap interval."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Interval(math.nan, math.nan, math.nan, 0)
    means = v[rng.integers(0, v.size, (resamples, v.size))].mean(axis=1)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return Interval(float(v.mean()), float(low), float(high), int(v.size))


def paired_difference(
    shielded: Sequence[float], unshielded: Sequence[float], rng: np.random.Generator
) -> Interval:
    """Mean of ``shielded - unshielded`` over the episodes where both are finite."""
    diff = np.asarray(shielded, dtype=float) - np.asarray(unshielded, dtype=float)
    return bootstrap_mean(diff, rng)


@dataclass
class Comparison:
    """All episodes and their statistics."""

    config: CompareConfig
    records: list[EpisodeRecord] = field(default_factory=list)
    intervals: dict[str, dict[str, Interval]] = field(default_factory=dict)
    differences: dict[str, Interval] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)

    def values(self, arm: str, key: str) -> np.ndarray:
        rows = [r.row(self.config.policy.label) for r in self.records if r.arm == arm]
        return np.array([row[key] for row in sorted(rows, key=lambda r: r["episode"])], float)

    def compute_statistics(self) -> None:
        rng = np.random.default_rng(self.config.seed)
        self.intervals = {
            arm: {key: bootstrap_mean(self.values(arm, key), rng) for key, _ in METRICS}
            for arm in ARMS
        }
        self.differences = {
            key: paired_difference(
                self.values("shielded", key), self.values("unshielded", key), rng
            )
            for key, _ in METRICS
        }

    def table(self) -> str:
        headers = ["metric (mean [95% CI])", *ARMS, "shielded - unshielded"]
        rows = []
        for key, label in METRICS:
            cells = [self.intervals[arm][key] for arm in ARMS]
            if key == "completion_time_s":
                n = self.config.episodes
                label += f" (done {cells[0].n}/{n}, {cells[1].n}/{n})"
            rows.append([label, *(c.text() for c in cells), self.differences[key].text()])
        return format_table(headers, rows)

    def summary(self) -> dict[str, Any]:
        cfg = self.config
        return {
            "settings": {
                "policy": cfg.policy.label, "episodes": cfg.episodes, "seed": cfg.seed,
                "duration_s": cfg.duration_s, "policy_hz": POLICY_HZ,
                "human_jitter": list(HUMAN_JITTER),
                "terminate_on_contact": cfg.terminate_on_contact,
                "bootstrap_resamples": BOOTSTRAP_RESAMPLES, "confidence": CONFIDENCE,
            },
            **{
                arm: {key: vars(iv) for key, iv in self.intervals[arm].items()} for arm in ARMS
            },
            "shielded_minus_unshielded": {k: vars(iv) for k, iv in self.differences.items()},
        }


def run_episode(env: Any, spec: PolicySpec, seed: int, bar: Progress,
                label: str) -> EpisodeMetrics:
    """One episode; ``bar`` shows ``label`` and the simulated time after its count."""
    meter = EpisodeMeter(dt=control_period(env))
    cap = env.unwrapped.max_episode_time
    for step in rollout(env, spec.factory(seed), seed=seed):
        meter.update(step)
        bar.note(f"{label} t={step.info['t']:.0f}/{cap:.0f} s")
    return meter.result()


def compare(config: CompareConfig) -> Comparison:
    """Run the paired episodes, write episodes.csv, summary.json and compare.png."""
    from agents import plots

    result = Comparison(config)
    envs = {arm: make_env(config.env_config(arm == "shielded")) for arm in ARMS}
    try:
        # whole paired episodes (both arms); the running one is noted after the count
        with Progress(config.episodes, "paired episodes", enabled=config.progress,
                      unit="ep", decimals=0) as bar:
            for k in range(config.episodes):
                seed = config.seed + k
                for arm in ARMS:
                    metrics = run_episode(envs[arm], config.policy, seed, bar,
                                          f"seed {seed} {arm}")
                    result.records.append(EpisodeRecord(k, seed, arm, metrics))
                bar.update_to(k + 1)
    finally:
        for env in envs.values():
            env.close()
    result.compute_statistics()
    out = config.out
    rows = [r.row(config.policy.label) for r in result.records]
    title = (
        f"policy {config.policy.label!r}: {config.episodes} paired episodes, "
        f"means with {CONFIDENCE:.0%} bootstrap CIs"
    )
    interval_tuples = {
        arm: {k: (iv.mean, iv.low, iv.high) for k, iv in result.intervals[arm].items()}
        for arm in ARMS
    }
    result.files = {
        "episodes.csv": write_csv(out / "episodes.csv", rows, EPISODE_COLUMNS),
        "summary.json": write_json(out / "summary.json", result.summary()),
        "compare.png": plots.plot_comparison(
            METRICS,
            {k: result.values("unshielded", k) for k, _ in METRICS},
            {k: result.values("shielded", k) for k, _ in METRICS},
            interval_tuples, title, out / "compare.png",
        ),
    }
    return result
