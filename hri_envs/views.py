"""What the environments read from a :class:`~hri_envs.core.TransportCore`.

The Gymnasium env (``transport_env``) and the PettingZoo env
(``cooperative_transport_v0``) are thin adapters over the same core; the
policy step, the robot team's observation, the task reward terms and the
safety ``info`` live here once, so the two envs cannot drift apart. The
layouts are documented in ``hri_envs.transport_env``.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from hri_envs.checks import check_weights
from hri_envs.core import TickRecord, TransportCore
from hri_envs.ssm_metric import SSMSample, measure, ssm_info

N_ACTION = 25
OBS_DIM = 119
OBS_C_DOT = 49  # index of c_dot in the team observation
OBS_MARGIN = 115  # index of (F - F_min) / F_min
TRACKING_SCALE = 1000.0  # m -> mm, rad -> mrad in the observation
MARGIN_CLIP = (-1.0, 10.0)
FIELD_CLIP = (0.0, 10.0)
# Finite bounds of the team observation (its Box; every entry is clipped to them): far
# outside what a sane run produces, but finite so that env checkers and SB3 accept the box.
POSITION_BOUND = 100.0  # m, platform / human relative to the load (base joints span 60 m)
VELOCITY_BOUND = 100.0  # m/s, rad/s: PyBullet's default maxJointVelocity clamps every joint
PROGRESS_BOUND = (-1.0, 2.0)  # c / T (c < 0 only under a policy that reverses the plan)
C_DOT_BOUND = 10.0  # s/s, ten times the nominal speed
TRACKING_BOUND = 1.0e4  # mm, mrad
HUMAN_SPEED_BOUND = 10.0  # m/s, > any human's pelvis speed (MAX_WALKING_SPEED = 1.6)
DEFAULT_EPISODE_TIME_S = 150.0  # simulated seconds before truncation, both envs


def episode_steps(max_episode_time: float, policy_hz: float) -> int:
    """Policy steps in ``max_episode_time`` s at ``policy_hz``: the step at which the env
    truncates itself (its time reaches the limit; a partial last period counts)."""
    return max(1, math.ceil(max_episode_time * policy_hz - 1e-6))


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the task reward terms (see ``hri_envs.transport_env``)."""

    progress: float = 1.0
    violation: float = 1.0
    effort: float = 0.01
    tracking: float = 1.0
    completion: float = 10.0
    contact: float = 10.0

    def __post_init__(self) -> None:
        check_weights("reward_weights", self)


def delta_u_scale(core: TransportCore) -> np.ndarray:
    """Physical delta_u of a normalised action of 1, (N, 8)."""
    return np.tile(np.asarray(core.action_scale.delta_u_max), (core.n_robots, 1))


def team_action_to_physical(
    core: TransportCore, a: np.ndarray, du_scale: np.ndarray
) -> tuple[float, np.ndarray]:
    """Checked, clipped normalised team action (25,) -> (c_ddot, delta_u (N, 8))."""
    return float(a[0] * core.action_scale.c_ddot_max), a[1:].reshape(core.n_robots, 8) * du_scale


def physical_to_team_action(
    core: TransportCore, c_ddot: float, delta_u: np.ndarray, du_scale: np.ndarray
) -> np.ndarray:
    """(c_ddot, delta_u (N, 8)) -> normalised team action (25,), float32."""
    a = np.concatenate(
        [[c_ddot / core.action_scale.c_ddot_max], (np.asarray(delta_u) / du_scale).reshape(-1)]
    )
    return a.astype(np.float32)


def run_policy_step(
    core: TransportCore, c_ddot: float, delta_u: np.ndarray, terminate_on_contact: bool
) -> list[TickRecord]:
    """Hold one policy action for ``control_per_policy`` ticks; stop early when the episode ends."""
    records: list[TickRecord] = []
    for _ in range(core.rates.control_per_policy):
        rec = core.tick(c_ddot, delta_u, sample=measure)  # with its SSM sample (ssm_metric)
        records.append(rec)
        if (rec.contact and terminate_on_contact) or core.task_complete:
            break
    return records


def is_terminal(core: TransportCore, last: TickRecord, terminate_on_contact: bool) -> bool:
    """The episode ends on task completion, or on contact if asked to."""
    return bool((last.contact and terminate_on_contact) or core.task_complete)


def task_reward_terms(
    core: TransportCore,
    records: list[TickRecord],
    c_before: float,
    weights: RewardWeights,
    du_scale: np.ndarray,
) -> dict[str, float]:
    """The robot team's reward terms of one policy step (they sum to the reward)."""
    w = weights
    du = np.array([r.delta_u for r in records]) / du_scale
    last = records[-1]
    # the means as np.mean forms them (one pairwise sum, then the division), without
    # its wrapper's cost: this runs every policy step
    return {
        "progress": w.progress * float(core.c - c_before),
        "violation": -w.violation * (sum(r.violation for r in records) / len(records)),
        "effort": -w.effort * float((du * du).sum() / du.size),
        "tracking": -w.tracking * float(last.tracking_error_pos),
        "completion": w.completion * float(core.task_complete),
        "contact": -w.contact * float(last.contact),
    }


def team_observation_bounds(core: TransportCore) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the team observation, (119,) float32 each (see the constants above)."""
    n = core.n_robots
    lim = core.limits

    def block(size: int, low: float, high: float) -> tuple[np.ndarray, np.ndarray]:
        return np.full(size, low), np.full(size, high)

    blocks = [
        (np.tile(lim.q_min[2:], n), np.tile(lim.q_max[2:], n)),
        block(2 * n, -POSITION_BOUND, POSITION_BOUND),
        block(8 * n, -VELOCITY_BOUND, VELOCITY_BOUND),
        (np.array([PROGRESS_BOUND[0], -C_DOT_BOUND]), np.array([PROGRESS_BOUND[1], C_DOT_BOUND])),
        block(6 * n, -TRACKING_BOUND, TRACKING_BOUND),
        block(45, -POSITION_BOUND, POSITION_BOUND),
        block(2, -HUMAN_SPEED_BOUND, HUMAN_SPEED_BOUND),
        block(1, *MARGIN_CLIP),
        block(n, *FIELD_CLIP),
    ]
    low, high = (np.concatenate(side).astype(np.float32) for side in zip(*blocks))
    return low, high


def team_observation(core: TransportCore) -> np.ndarray:
    """The robot team's observation (119,), float32 (layout: ``hri_envs.transport_env``),
    clipped to :func:`team_observation_bounds`."""
    centroid = core.centroid
    h = core.human_state
    f_min = core.safety.field_min
    if h is None:
        human_rel, human_vel = np.zeros(45), np.zeros(2)
    else:
        human_rel = (h.positions - centroid).reshape(-1)
        human_vel = np.asarray(h.pelvis_velocity)
    obs = np.concatenate(
        [
            core.q[:, 2:].reshape(-1),
            (core.q[:, :2] - centroid[:2]).reshape(-1),
            core.qd.reshape(-1),
            [core.c / core.trajectory.duration, core.c_dot],
            TRACKING_SCALE * core.tracking_error,
            human_rel,
            human_vel,
            [min(max((core.field_value - f_min) / f_min, MARGIN_CLIP[0]), MARGIN_CLIP[1])],
            np.minimum(np.maximum(core.field_per_robot / f_min, FIELD_CLIP[0]), FIELD_CLIP[1]),
        ]
    )
    bounds = _BOUNDS.get(core)
    if bounds is None:  # fixed per core (its limits and size): built once, not per step
        bounds = _BOUNDS[core] = team_observation_bounds(core)
    return np.minimum(np.maximum(obs.astype(np.float32), bounds[0]), bounds[1])  # clip


_BOUNDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def step_info(
    core: TransportCore, records: list[TickRecord], reward_terms: dict[str, float]
) -> dict:
    """The safety and task ``info`` of one policy step (or of a reset: one record, no terms)."""
    last = records[-1]
    # the step's counts and minima in one pass over its ticks (this runs every step)
    violations = caused = unavoidable = contacts = moving = stops = saturated = 0
    field_min_seen, distance_min = records[0].safety_field, records[0].min_distance
    for r in records:  # (the minima as min() keeps them: the first, then any smaller)
        violations += r.violation
        caused += r.robot_caused_violation
        unavoidable += r.unavoidable_violation
        contacts += r.contact
        moving += r.moving_contact
        stops += r.protective_stop
        saturated += r.saturated
        if r.safety_field < field_min_seen:
            field_min_seen = r.safety_field
        if r.min_distance < distance_min:
            distance_min = r.min_distance
    info = {
        "t": core.t,
        "safety_field": float(last.safety_field),
        "safety_field_min": float(core.safety.field_min),
        "safety_margin_min": float(field_min_seen - core.safety.field_min),
        "cost": float(violations > 0),
        "violation_ticks": int(violations),
        "robot_caused_violation": bool(caused > 0),
        "robot_caused_violation_ticks": int(caused),
        "unavoidable_violation_ticks": int(unavoidable),
        "min_distance": float(distance_min),
        "contact": bool(last.contact),
        "contact_ticks": int(contacts),
        "moving_contact_ticks": int(moving),
        "robots_stopped": bool(last.robots_stopped),
        "protective_stop_ticks": int(stops),
        "joint_positions": core.q.copy(),
        "joint_velocities": core.qd.copy(),
        "joint_accelerations": last.qdd_measured.copy(),
        "joint_torques": last.torques.copy(),
        "torque_saturations": int(saturated),
        "c": float(core.c),
        "c_dot": float(core.c_dot),
        "c_ddot": float(last.c_ddot),
        "task_progress": float(min(core.c / core.trajectory.duration, 1.0)),
        "task_complete": bool(core.task_complete),
        "tracking_error_pos": float(last.tracking_error_pos),
        "tracking_error_rot": float(last.tracking_error_rot),
        "control_ticks": len(records) if reward_terms else 0,
    }
    info.update(ssm_info(_ssm_samples(core, records)))
    for name, value in reward_terms.items():
        info[f"reward_{name}"] = value
    return info


def _ssm_samples(core: TransportCore, records: list[TickRecord]) -> list[SSMSample]:
    """Each record's SSM sample; a record without one (a reset's) must be the present
    state's, measured now."""
    samples = [r.ssm for r in records[:-1]]
    if any(s is None for s in samples):
        raise ValueError("step_info: every tick but the last needs its SSM sample")
    last = records[-1].ssm
    return [*samples, last if last is not None else measure(core)]
