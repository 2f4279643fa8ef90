"""Paired episodes of one policy behind each shield, with bootstrap confidence intervals.

The arms are "shielded" (the CBF shield), "unshielded" and, on request, "ssm"
(speed-and-separation monitoring, ``shields.SSMShield``): ``--shield cbf,ssm,none``.
Tables keep the order shielded, unshielded, ssm whatever the order asked.
Episode k of each arm resets with seed ``S + k``: the scripted human gets the
same jitter (``HUMAN_JITTER``) in every arm, and a random policy the same seed,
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

from agents.errors import InputError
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
ARMS: tuple[str, ...] = ("shielded", "unshielded")  # the default arms, in table order
#: ``--shield`` name -> arm, in table order (today's two first).
SHIELD_ARMS: dict[str, str] = {"cbf": "shielded", "none": "unshielded", "ssm": "ssm"}
DEFAULT_SHIELDS: tuple[str, ...] = ("cbf", "none")


def arms_of(shields: Sequence[str]) -> tuple[str, ...]:
    """The arms of ``--shield`` names, in table order; ValueError naming a bad one."""
    names = [str(s).strip() for s in shields]
    unknown = [s for s in names if s not in SHIELD_ARMS]
    if unknown or not names:
        raise InputError(f"--shield takes a comma-separated list of {sorted(SHIELD_ARMS)}, "
                         f"got {','.join(names)!r}")
    return tuple(arm for name, arm in SHIELD_ARMS.items() if name in names)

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
    ("ssm_violation_ticks", "SSM violation ticks (distance < S_p)"),
    ("ssm_moving_violation_ticks", "  of them with moving robots"),
    ("min_ssm_margin", "min distance - S_p (m)"),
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
        shields: the ``--shield`` names of the arms ("cbf", "none", "ssm").
    """

    policy: PolicySpec
    episodes: int
    seed: int = 0
    out: Path = Path("results")
    duration_s: float | None = None
    terminate_on_contact: bool = False
    progress: bool = True
    shields: tuple[str, ...] = DEFAULT_SHIELDS

    def __post_init__(self) -> None:
        arms_of(self.shields)

    @property
    def arms(self) -> tuple[str, ...]:
        return arms_of(self.shields)

    def env_config(self, shielded: bool | str) -> EnvConfig:
        """The env of an arm ("shielded", "unshielded", "ssm"; or True / False)."""
        arm = shielded if isinstance(shielded, str) else (
            "shielded" if shielded else "unshielded")
        return EnvConfig(
            shielded=arm != "unshielded",
            shield="ssm" if arm == "ssm" else "cbf",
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
            "ssm_violation_ticks": m.ssm_violation_ticks,
            "ssm_moving_violation_ticks": m.ssm_moving_violation_ticks,
            "min_ssm_margin": m.min_ssm_margin,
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

    @property
    def pairs(self) -> tuple[tuple[str, str], ...]:
        """The paired differences reported: (a, b) for a - b, of the arms run."""
        arms = self.config.arms
        wanted = (("shielded", "unshielded"), ("ssm", "shielded"), ("ssm", "unshielded"))
        pairs = tuple((a, b) for a, b in wanted if a in arms and b in arms)
        return pairs[:2]   # ssm - unshielded only when the CBF arm is not run

    def compute_statistics(self) -> None:
        rng = np.random.default_rng(self.config.seed)
        self.intervals = {
            arm: {key: bootstrap_mean(self.values(arm, key), rng) for key, _ in METRICS}
            for arm in self.config.arms
        }
        self.differences = {}
        for a, b in self.pairs:
            for key, _ in METRICS:
                diff = paired_difference(self.values(a, key), self.values(b, key), rng)
                # today's key for shielded - unshielded; "a - b|key" for the others
                self.differences[key if (a, b) == ARMS else f"{a} - {b}|{key}"] = diff

    def difference(self, a: str, b: str, key: str) -> Interval:
        return self.differences[key if (a, b) == ARMS else f"{a} - {b}|{key}"]

    def table(self) -> str:
        arms = self.config.arms
        headers = ["metric (mean [95% CI])", *arms, *(f"{a} - {b}" for a, b in self.pairs)]
        rows = []
        for key, label in METRICS:
            cells = [self.intervals[arm][key] for arm in arms]
            if key == "completion_time_s":
                n = self.config.episodes
                label += " (done " + ", ".join(f"{c.n}/{n}" for c in cells) + ")"
            diffs = [self.difference(a, b, key).text() for a, b in self.pairs]
            rows.append([label, *(c.text() for c in cells), *diffs])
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
                "shields": list(cfg.shields),
            },
            **{
                arm: {key: vars(iv) for key, iv in self.intervals[arm].items()}
                for arm in cfg.arms
            },
            **{
                f"{a}_minus_{b}": {key: vars(self.difference(a, b, key)) for key, _ in METRICS}
                for a, b in self.pairs
            },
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
    arms = config.arms
    envs = {arm: make_env(config.env_config(arm)) for arm in arms}
    try:
        # whole paired episodes (every arm); the running one is noted after the count
        with Progress(config.episodes, "paired episodes", enabled=config.progress,
                      unit="ep", decimals=0) as bar:
            for k in range(config.episodes):
                seed = config.seed + k
                for arm in arms:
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
        for arm in arms
    }
    values = {arm: {k: result.values(arm, k) for k, _ in METRICS} for arm in arms}
    result.files = {
        "episodes.csv": write_csv(out / "episodes.csv", rows, EPISODE_COLUMNS),
        "summary.json": write_json(out / "summary.json", result.summary()),
        "compare.png": plots.plot_arms(METRICS, values, interval_tuples, title,
                                       out / "compare.png"),
    }
    return result
