"""The paper's Sec. VI scenario (Figs. 2-4), shielded and unshielded, and behind the SSM
baseline shield (speed-and-separation monitoring, ``shields.SSMShield``).

The env runs with its defaults (scripted human on the paper's schedule,
F-bar_min = 33) and PaperController at policy_hz = control_hz = 100 Hz, so one
``env.step`` is one control tick, with ``terminate_on_contact=False`` so both
runs cover the whole scenario.

Acceleration bounds (the paper's Fig. 4). With the torques ``tau = M qdd + h``
and ``|tau_j| <= tau_max_j``, joint j's acceleration, given the measured
accelerations ``qdd_k`` of the other joints of the same robot, lies in::

    [(-tau_max_j - h_j - sum_{k != j} M_jk qdd_k) / M_jj,
     ( tau_max_j - h_j - sum_{k != j} M_jk qdd_k) / M_jj]

with M, h from ``env.unwrapped.shield_state()`` at the START of the tick and qdd
the acceleration measured over that tick (``info["joint_accelerations"]``).
This is the exact per-joint slice of the torque rows the shield enforces (the
shield keeps a reserve of ``CBFParams.torque_margin`` of tau_max).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from agents.errors import InputError
from agents.output import write_csv, write_json
from agents.policies import PaperController
from agents.progress import Progress, expected_end_s
from agents.rollout import (
    C_DOT_SLOW_TOL,
    NO_SHIELD_STATUS,
    EnvConfig,
    EpisodeMeter,
    EpisodeMetrics,
    Step,
    control_period,
    make_env,
    rollout,
)
from agents.tables import fmt, format_table
from agents.windows import slowdown_windows, time_windows

CONTROL_HZ = 100.0  # the env's default control rate; the policy runs at it here
SCENARIO_TIME_CAP_S = 150.0  # the env's default truncation: the "until complete" safety net
BASE_JOINTS: tuple[str, ...] = ("base_x", "base_y")
JOINT_NAMES: tuple[str, ...] = ("base_x", "base_y", "j1", "j2", "j3", "j4", "j5", "j6")
# A measured acceleration counts as outside its bound when it passes it by more than
# ACCEL_TOL_FRACTION of the bound's half-width tau_max_j / M_jj (0.5 % of tau_max in
# torque terms): the bound uses M, h at the tick's start, while they drift over the
# tick's physics steps and the measurement is the tick's mean acceleration.
ACCEL_TOL_FRACTION = 5e-3
# "At its bound": the implied torque is at least this fraction of tau_max (the shield
# itself stops at 1 - torque_margin = 98 %).
AT_BOUND_FRACTION = 0.95
# F-bar "sits at" F-bar_min while F-bar - F-bar_min < this fraction of F-bar_min.
AT_FIELD_MIN_FRACTION = 0.05
RUN_NAMES: tuple[str, ...] = ("shielded", "unshielded", "ssm")
#: ``--shield`` names -> run names (agents.compare's arms); cbf and none are required.
SHIELD_RUNS: dict[str, str] = {"cbf": "shielded", "none": "unshielded", "ssm": "ssm"}
DEFAULT_SHIELDS: tuple[str, ...] = ("cbf", "ssm", "none")
SECONDS_PER_MS = 1e-3
P99 = 99.0

TICK_COLUMNS: tuple[str, ...] = (
    "t", "safety_field", "safety_field_min", "c", "c_dot", "c_ddot", "min_distance", "cost",
    "violation", "robot_caused_violation", "unavoidable_violation", "contact",
    "moving_contact", "task_progress", "tracking_error_pos",
    "torque_saturations", "shield_status", "shield_slack", "shield_correction",
    "shield_filter_time_s", "shield_active", "shield_reason",
    "ssm_separation", "ssm_margin", "ssm_violation",
)


def accel_columns(n_robots: int) -> tuple[str, ...]:
    """qdd_<r>_<j>, qdd_min_<r>_<j>, qdd_max_<r>_<j> for the base joints of every robot."""
    return tuple(
        f"{kind}_{r}_{joint}"
        for r in range(n_robots)
        for joint in BASE_JOINTS
        for kind in ("qdd", "qdd_min", "qdd_max")
    )


def acceleration_bounds(
    mass_matrix: np.ndarray, bias: np.ndarray, tau_max: np.ndarray, qdd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint acceleration interval from the torque limits (module docstring).

    Args:
        mass_matrix: M per robot, (N, J, J).
        bias: h per robot, (N, J).
        tau_max: symmetric torque limits, (J,).
        qdd: the accelerations of the other joints, (N, J).

    Returns:
        (qdd_min, qdd_max), each (N, J).
    """
    diag = np.diagonal(mass_matrix, axis1=1, axis2=2)  # (the numbers, no copy)
    coupling = np.matmul(mass_matrix, qdd[..., None])[..., 0] - diag * qdd
    return (-tau_max - bias - coupling) / diag, (tau_max - bias - coupling) / diag


@dataclass(frozen=True)
class AccelBoundStats:
    """How the measured accelerations sit in their torque bounds over a run.

    Attributes:
        violations: (tick, robot, joint) samples outside the bound by more than the
            tolerance, over all 8 joints.
        base_violations: the same for the base joints only.
        max_excess_fraction: the largest excess over a bound, as a fraction of its
            half-width (negative: never reached).
        base_at_bound_ticks: ticks with a base joint at >= AT_BOUND_FRACTION of tau_max.
        tolerance_fraction: the tolerance, a fraction of the half-width tau_max / M_jj.
    """

    violations: int
    base_violations: int
    max_excess_fraction: float
    base_at_bound_ticks: int
    tolerance_fraction: float = ACCEL_TOL_FRACTION


def accel_bound_stats(qdd: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> AccelBoundStats:
    """Statistics of measured ``qdd`` against ``[lo, hi]``, arrays (ticks, N, J)."""
    half = 0.5 * (hi - lo)
    excess = np.maximum(qdd - hi, lo - qdd) / half
    outside = excess > ACCEL_TOL_FRACTION
    base = slice(0, len(BASE_JOINTS))
    torque_fraction = np.abs(qdd - 0.5 * (hi + lo)) / half  # |tau_j| / tau_max_j
    at_bound = (torque_fraction[:, :, base] >= AT_BOUND_FRACTION).any(axis=(1, 2))
    return AccelBoundStats(
        violations=int(outside.sum()),
        base_violations=int(outside[:, :, base].sum()),
        max_excess_fraction=float(excess.max()) if excess.size else math.nan,
        base_at_bound_ticks=int(at_bound.sum()),
    )


@dataclass(frozen=True)
class ReproduceConfig:
    """Settings of ``hri reproduce``.

    Attributes:
        out: output directory (must exist and be writable).
        duration_s: truncate the scenario after this many simulated seconds;
            None runs until the task completes.
        seed: the env's reset seed.
        progress: draw progress bars.
        shields: the runs by ``--shield`` name: "cbf" and "none" (the paper's figures)
            and, by default, "ssm".
        plant: who integrates the paper fidelity's plant: "chain" (the default) or
            "bullet" (PyBullet at every physics step; hri_envs.sim).
    """

    out: Path
    duration_s: float | None = None
    seed: int = 0
    progress: bool = True
    shields: tuple[str, ...] = DEFAULT_SHIELDS
    plant: str = "chain"

    def __post_init__(self) -> None:
        names = set(self.shields)
        if not names <= set(SHIELD_RUNS) or not {"cbf", "none"} <= names:
            raise InputError(
                f"reproduce runs cbf and none (the paper's figures) and optionally ssm; "
                f"got --shield {','.join(self.shields)!r}")

    @property
    def runs(self) -> tuple[str, ...]:
        """The run names, in table order (shielded, unshielded, ssm)."""
        return tuple(SHIELD_RUNS[n] for n in SHIELD_RUNS if n in self.shields)

    def env_config(self, shielded: bool | str) -> EnvConfig:
        """The env of a run ("shielded", "unshielded", "ssm"; or True / False)."""
        name = shielded if isinstance(shielded, str) else RUN_NAMES[0 if shielded else 1]
        return EnvConfig(
            shielded=name != "unshielded",
            shield="ssm" if name == "ssm" else "cbf",
            policy_hz=CONTROL_HZ,
            terminate_on_contact=False,
            max_episode_time=self.duration_s or SCENARIO_TIME_CAP_S,
            plant=self.plant,
        )


@dataclass(frozen=True)
class RunResult:
    """One run of the scenario: its per-tick rows, its metrics and timings."""

    name: str
    rows: list[dict[str, Any]]
    metrics: EpisodeMetrics
    accel: AccelBoundStats
    shield_time_mean_ms: float
    shield_time_p99_ms: float
    wall_time_s: float
    n_robots: int

    def column(self, name: str) -> np.ndarray:
        """One numeric column of the tick rows."""
        return np.array([row[name] for row in self.rows], dtype=float)

    def slowdown_windows(self) -> list[tuple[float, float]]:
        """(start, end) of the stretches with c_dot < 1."""
        return slowdown_windows(self.column("t"), self.column("c_dot"))

    def at_field_min(self) -> np.ndarray:
        """Per tick: F-bar within AT_FIELD_MIN_FRACTION of F-bar_min (below it included)."""
        f, f_min = self.column("safety_field"), self.column("safety_field_min")
        return f - f_min < AT_FIELD_MIN_FRACTION * f_min

    def at_field_min_windows(self) -> list[tuple[float, float]]:
        """(start, end) of the stretches where F-bar sits at F-bar_min."""
        return time_windows(self.column("t"), self.at_field_min())

    def summary(self) -> dict[str, Any]:
        m = self.metrics
        dt = float(np.diff(self.column("t")[:2])[0]) if len(self.rows) > 1 else 0.0
        return {
            "task_completion_time_s": m.completion_time_s,
            "sim_time_s": m.sim_time_s,
            "ticks": len(self.rows),
            "min_field_margin": m.min_field_margin,
            "violation_ticks": m.violation_ticks,
            "robot_caused_violation_ticks": m.robot_caused_violation_ticks,
            "unavoidable_violation_ticks": m.unavoidable_violation_ticks,
            "contact_ticks": m.contact_ticks,
            "moving_contact_ticks": m.moving_contact_ticks,
            "min_distance_m": m.min_distance_m,
            "ssm_violation_ticks": m.ssm_violation_ticks,
            "ssm_moving_violation_ticks": m.ssm_moving_violation_ticks,
            "min_ssm_margin": m.min_ssm_margin,
            "time_c_dot_below_1_s": m.time_c_dot_below_1_s,
            "slowdown_windows_s": self.slowdown_windows(),
            "time_at_field_min_s": float(self.at_field_min().sum() * dt),
            "at_field_min_windows_s": self.at_field_min_windows(),
            "accel_bound_violations": self.accel.violations,
            "accel_bound_base_violations": self.accel.base_violations,
            "accel_bound_max_excess_fraction": self.accel.max_excess_fraction,
            "base_at_bound_ticks": self.accel.base_at_bound_ticks,
            "torque_saturations": m.torque_saturations,
            "shield_status_counts": m.status_counts,
            "shield_tick_time_mean_ms": self.shield_time_mean_ms,
            "shield_tick_time_p99_ms": self.shield_time_p99_ms,
            "episode_return": m.episode_return,
            "wall_time_s": self.wall_time_s,
        }


def tick_row(step: Step) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray]:
    """The CSV row of one control tick, and its (qdd, qdd_min, qdd_max) arrays (N, J)."""
    info, state = step.info, step.state_before
    if state is None:
        raise ValueError("tick_row needs the state at the start of the tick")
    shield = info.get("shield")
    qdd = np.asarray(info["joint_accelerations"], dtype=float)
    lo, hi = acceleration_bounds(state.mass_matrix, state.bias, state.tau_max, qdd)
    row: dict[str, Any] = {
        "t": info["t"],
        "safety_field": info["safety_field"],
        "safety_field_min": info["safety_field_min"],
        "c": info["c"],
        "c_dot": info["c_dot"],
        "c_ddot": info["c_ddot"],
        "min_distance": info["min_distance"],
        "cost": info["cost"],
        "violation": int(info["violation_ticks"] > 0),
        "robot_caused_violation": int(info["robot_caused_violation"]),
        "unavoidable_violation": int(info["unavoidable_violation_ticks"] > 0),
        "contact": int(info["contact_ticks"] > 0),
        "moving_contact": int(info["moving_contact_ticks"] > 0),
        "task_progress": info["task_progress"],
        "tracking_error_pos": info["tracking_error_pos"],
        "torque_saturations": info["torque_saturations"],
        "shield_status": NO_SHIELD_STATUS if shield is None else shield["status"],
        "shield_slack": math.nan if shield is None else shield["slack"],
        "shield_correction": math.nan if shield is None else shield["correction"],
        "shield_filter_time_s": math.nan if shield is None else shield["filter_time_s"],
        "shield_active": "" if shield is None else ";".join(shield["active"]),
        "shield_reason": "" if shield is None else (shield["reason"] or ""),
        "ssm_separation": info["ssm_separation"],
        "ssm_margin": info["ssm_margin"],
        "ssm_violation": int(info["ssm_violation_ticks"] > 0),
    }
    values = (qdd.tolist(), lo.tolist(), hi.tolist())
    for r, keys in enumerate(_qdd_keys(qdd.shape[0])):
        for j, (k_qdd, k_min, k_max) in enumerate(keys):
            row[k_qdd] = values[0][r][j]
            row[k_min] = values[1][r][j]
            row[k_max] = values[2][r][j]
    return row, qdd, lo, hi


@lru_cache(maxsize=8)
def _qdd_keys(n_robots: int) -> tuple[tuple[tuple[str, str, str], ...], ...]:
    """The base-joint acceleration columns of tick_row, per robot and joint (built once:
    the rows are built every tick)."""
    return tuple(tuple((f"qdd_{r}_{joint}", f"qdd_min_{r}_{joint}", f"qdd_max_{r}_{joint}")
                       for joint in BASE_JOINTS) for r in range(n_robots))


def run_scenario(
    config: ReproduceConfig, shielded: bool | str, *,
    on_step: Callable[[Step], None] | None = None,
) -> RunResult:
    """Run the scenario once and collect one row per control tick.

    ``shielded``: a run name ("shielded", "unshielded", "ssm") or True / False.
    """
    name = shielded if isinstance(shielded, str) else RUN_NAMES[0 if shielded else 1]
    if name not in RUN_NAMES:
        raise InputError(f"run must be one of {RUN_NAMES}, got {name!r}")
    shielded = name != "unshielded"
    env = make_env(config.env_config(name))
    start = time.perf_counter()
    try:
        meter = EpisodeMeter(dt=control_period(env))
        duration = env.unwrapped.core.trajectory.duration
        total = config.duration_s or duration
        rows, qdds, los, his = [], [], [], []
        with Progress(total, name, enabled=config.progress) as bar:
            for step in rollout(env, PaperController(), seed=config.seed, record_state=True):
                meter.update(step)
                row, qdd, lo, hi = tick_row(step)
                rows.append(row)
                qdds.append(qdd)
                los.append(lo)
                his.append(hi)
                if on_step is not None:
                    on_step(step)
                # Simulated time; an until-complete run's end moves out while it is slowed.
                t = step.info["t"]
                bar.update_to(t, None if config.duration_s else
                              expected_end_s(t, step.info["c"], duration))
        n_robots = int(env.unwrapped.core.n_robots)
    finally:
        env.close()
    wall = time.perf_counter() - start
    times = np.array([row["shield_filter_time_s"] for row in rows], dtype=float)
    has_times = shielded and times.size > 0
    return RunResult(
        name=name,
        rows=rows,
        metrics=meter.result(),
        accel=accel_bound_stats(np.array(qdds), np.array(los), np.array(his)),
        shield_time_mean_ms=float(times.mean() / SECONDS_PER_MS) if has_times else math.nan,
        shield_time_p99_ms=(
            float(np.percentile(times, P99) / SECONDS_PER_MS) if has_times else math.nan
        ),
        wall_time_s=wall,
        n_robots=n_robots,
    )


@dataclass(frozen=True)
class Reproduction:
    """The runs and the files written (ssm None when it was not run)."""

    shielded: RunResult
    unshielded: RunResult
    files: dict[str, Path]
    ssm: RunResult | None = None

    @property
    def runs(self) -> tuple[RunResult, ...]:
        """The runs, in table order."""
        return tuple(r for r in (self.shielded, self.unshielded, self.ssm) if r is not None)


def summary_dict(config: ReproduceConfig, runs: tuple[RunResult, ...]) -> dict[str, Any]:
    """The content of summary.json."""
    settings: dict[str, Any] = {"duration_s": config.duration_s, "seed": config.seed,
                                "shields": list(config.shields)}
    settings.update(
        policy="paper", policy_hz=CONTROL_HZ, control_hz=CONTROL_HZ,
        human="scripted", terminate_on_contact=False,
        field_min=float(runs[0].column("safety_field_min")[0]) if runs[0].rows else None,
    )
    return {
        "settings": settings,
        "tolerances": {
            "accel_bound_fraction_of_half_width": ACCEL_TOL_FRACTION,
            "at_bound_fraction_of_tau_max": AT_BOUND_FRACTION,
            "c_dot_slow_below": 1.0 - C_DOT_SLOW_TOL,
            "at_field_min_fraction": AT_FIELD_MIN_FRACTION,
        },
        **{run.name: run.summary() for run in runs},
    }


def _windows_text(windows: list[tuple[float, float]]) -> str:
    return " ".join(f"{a:.1f}-{b:.1f}" for a, b in windows) or "-"


def _status_text(counts: dict[str, int]) -> str:
    return " ".join(f"{k}={v}" for k, v in counts.items() if v or k == NO_SHIELD_STATUS)


def _stop_text(run: RunResult) -> str:
    m = run.metrics
    if not m.shielded:
        return "-"
    return f"{m.relaxed_ticks:.0f} / {m.stopped_ticks:.0f} / {m.fallback_ticks:.0f}"


def summary_table(runs: tuple[RunResult, ...]) -> str:
    """The printed table: one metric per line, one column per run."""
    lines: list[tuple[str, Callable[[RunResult], str]]] = [
        ("task completion time (s)", lambda r: fmt(r.metrics.completion_time_s, 2)),
        ("simulated time (s)", lambda r: fmt(r.metrics.sim_time_s, 2)),
        ("min F-bar - F-bar_min", lambda r: fmt(r.metrics.min_field_margin, 3)),
        ("violation ticks", lambda r: fmt(r.metrics.violation_ticks)),
        ("robot-caused violation ticks", lambda r: fmt(r.metrics.robot_caused_violation_ticks)),
        ("  of them unavoidable", lambda r: fmt(r.metrics.unavoidable_violation_ticks)),
        ("contact ticks (with moving robots)",
         lambda r: f"{r.metrics.contact_ticks} ({r.metrics.moving_contact_ticks})"),
        ("min human-robot distance (m)", lambda r: fmt(r.metrics.min_distance_m, 3)),
        ("SSM violation ticks (with moving robots)",
         lambda r: f"{r.metrics.ssm_violation_ticks} ({r.metrics.ssm_moving_violation_ticks})"),
        ("min distance - S_p (m)", lambda r: fmt(r.metrics.min_ssm_margin, 3)),
        ("time with c_dot < 1 (s)", lambda r: fmt(r.metrics.time_c_dot_below_1_s, 2)),
        ("  windows (s)", lambda r: _windows_text(r.slowdown_windows())),
        (f"F-bar <= (1 + {AT_FIELD_MIN_FRACTION:g}) F-bar_min (s)",
         lambda r: _windows_text(r.at_field_min_windows())),
        ("accel-bound violations", lambda r: fmt(r.accel.violations)),
        ("ticks with a base joint at bound", lambda r: fmt(r.accel.base_at_bound_ticks)),
        ("torque-clipped joint-steps", lambda r: fmt(r.metrics.torque_saturations)),
        ("shield relaxed / stopped / fallback ticks", _stop_text),
        ("shield status counts", lambda r: _status_text(r.metrics.status_counts)),
        ("shield tick time mean (ms)", lambda r: fmt(r.shield_time_mean_ms, 2)),
        ("shield tick time p99 (ms)", lambda r: fmt(r.shield_time_p99_ms, 2)),
        ("wall time (s)", lambda r: fmt(r.wall_time_s, 1)),
    ]
    rows = [[label, *(get(run) for run in runs)] for label, get in lines]
    return format_table(["metric", *(run.name for run in runs)], rows)


def reproduce(config: ReproduceConfig) -> Reproduction:
    """Run the scenario per shield, write the CSVs, the figures and summary.json."""
    from agents import plots  # matplotlib only when needed

    results = {name: run_scenario(config, name) for name in config.runs}
    shielded, unshielded, ssm = (results.get(n) for n in RUN_NAMES)
    runs = tuple(results.values())
    columns = (*TICK_COLUMNS, *accel_columns(shielded.n_robots))
    out = config.out
    files = {
        **{f"{r.name}.csv": write_csv(out / f"{r.name}.csv", r.rows, columns) for r in runs},
        "fig2_safety_field.png": plots.plot_safety_field(
            shielded, unshielded, out / "fig2_safety_field.png"
        ),
        "fig3_scaling.png": plots.plot_scaling(shielded, out / "fig3_scaling.png"),
        "fig4_accelerations.png": plots.plot_accelerations(
            shielded, out / "fig4_accelerations.png"
        ),
        "fig5_ssm.png": plots.plot_ssm(runs, out / "fig5_ssm.png"),
        "summary.json": write_json(out / "summary.json", summary_dict(config, runs)),
    }
    return Reproduction(shielded=shielded, unshielded=unshielded, ssm=ssm, files=files)
