"""Build the environments the agents tools use, run episodes, measure them.

:func:`rollout` runs one episode and yields one :class:`Step` per ``env.step``
(optionally with the :class:`~shields.state.ShieldState` at the START of the
step); :class:`EpisodeMeter` folds the steps into :class:`EpisodeMetrics`.
Both the reproduction (one step = one control tick) and the comparison
(one step = ``control_hz / policy_hz`` ticks) use them.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from agents.errors import InputError
from agents.windows import C_DOT_SLOW_TOL
from hri_envs.native_output import quiet_native_output
from shields.filter import STATUSES
from shields.state import ShieldState

NO_SHIELD_STATUS = "none"
#: The shields an EnvConfig can put in front of the env (``shield``).
SHIELD_KINDS: tuple[str, ...] = ("cbf", "ssm")


class Policy(Protocol):
    """The stable-baselines3 ``predict`` interface."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


@dataclass(frozen=True)
class EnvConfig:
    """How to build one ``CooperativeTransport-v0`` (defaults: the env's own).

    Attributes:
        shielded: wrap the env in a shield (``shield``).
        shield: which: "cbf" (:class:`shields.CBFShield`, the default) or "ssm"
            (:class:`shields.SSMShield`, speed-and-separation monitoring).
        policy_hz: policy rate; 100 Hz makes one step one control tick.
        human_jitter: (time s, position m) jitter of the scripted human per reset.
        terminate_on_contact: end the episode when the human touches a robot.
        max_episode_time: simulated seconds before truncation.
        render_mode: None or "rgb_array" (headless).
        camera: a ``hri_envs.sim.CameraSpec`` for rendering, or None for the default.
        plant: who integrates the paper fidelity's plant, "chain" (the env's default) or
            "bullet" (PyBullet at every physics step; hri_envs.sim).
    """

    shielded: bool
    policy_hz: float = 10.0
    human_jitter: tuple[float, float] | None = None
    terminate_on_contact: bool = True
    max_episode_time: float = 150.0
    render_mode: str | None = None
    camera: Any = None
    shield: str = "cbf"
    plant: str = "chain"

    def __post_init__(self) -> None:
        if self.shield not in SHIELD_KINDS:
            raise InputError(f"shield must be one of {SHIELD_KINDS}, got {self.shield!r}")
        from hri_envs.sim import PLANTS  # (imports PyBullet, as make_env will)

        if self.plant not in PLANTS:
            raise InputError(f"plant must be one of {PLANTS}, got {self.plant!r}")


def make_env(config: EnvConfig) -> gym.Env:
    """The env of ``config``, built directly (not through ``gym.make``).

    No ``gym.make`` wrappers: the env truncates itself after ``max_episode_time``.
    """
    from hri_envs.transport_env import CooperativeTransportEnv
    from shields import CBFShield, SSMShield

    with quiet_native_output():
        env = CooperativeTransportEnv(
            render_mode=config.render_mode,
            policy_hz=config.policy_hz,
            human_jitter=config.human_jitter,
            terminate_on_contact=config.terminate_on_contact,
            max_episode_time=config.max_episode_time,
            camera=config.camera,
            plant=config.plant,
        )
    # timings: the reproduction reports the shield's time per tick from info["shield"]
    if not config.shielded:
        return env
    return (SSMShield if config.shield == "ssm" else CBFShield)(env, timings=True)


def control_period(env: gym.Env) -> float:
    """The control period of ``env`` in s."""
    return float(env.unwrapped.core.dt)


@dataclass(frozen=True)
class Step:
    """One ``env.step``: what went in, what came out, and optionally the state before it."""

    index: int
    action: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]
    state_before: ShieldState | None = None

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def rollout(
    env: gym.Env, policy: Policy, *, seed: int, record_state: bool = False
) -> Iterator[Step]:
    """Run one episode of ``policy`` in ``env`` from ``reset(seed=seed)``, yielding each step.

    Args:
        record_state: also capture ``env.unwrapped.shield_state()`` before each step
            (M, h, limits at the start of the step's first control tick).
    """
    obs, _ = env.reset(seed=seed)
    index = 0
    done = False
    while not done:
        state = env.unwrapped.shield_state() if record_state else None
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        step = Step(
            index, np.asarray(action), float(reward), bool(terminated), bool(truncated),
            info, state,
        )
        yield step
        done = step.done
        index += 1


class ShieldReportError(RuntimeError):
    """A step's ``info["shield"]`` does not account for the step's control ticks."""


def shield_status_counts(info: dict[str, Any]) -> dict[str, int]:
    """Ticks per shield status in one step; ``{"none": ticks}`` without a shield.

    Raises ShieldReportError when the shield saw fewer ticks than the env ran (a shield
    whose hook is not installed would otherwise read as all "optimal").
    """
    shield = info.get("shield")
    ticks = int(info["control_ticks"])
    if shield is None:
        return {NO_SHIELD_STATUS: ticks}
    counts = {s: int(shield["status_counts"][s]) for s in STATUSES}
    if sum(counts.values()) != ticks:
        raise ShieldReportError(
            f"info['shield'] counts {sum(counts.values())} shield ticks for {ticks} control "
            "ticks: the shield's control hook is not installed on this env"
        )
    return counts


@dataclass(frozen=True)
class EpisodeMetrics:
    """Safety and task metrics of one episode.

    Attributes:
        episode_return: sum of the rewards.
        completion_time_s: simulated time at which the task completed, NaN if it did not.
        sim_time_s: simulated time of the episode.
        violation_ticks: control ticks with F-bar < F-bar_min.
        robot_caused_violation_ticks: violation ticks the robots' own motion caused.
        unavoidable_violation_ticks: the robot-caused ones a braking oracle has too.
        contact_ticks, moving_contact_ticks: ticks with human-robot contact; those of
            them with some joint faster than 0.01 (DESIGN.md 5).
        min_field_margin: min over ticks of F-bar - F-bar_min.
        min_distance_m: min human-robot distance (m).
        ssm_violation_ticks: control ticks with min_distance < S_p (ISO/TS 15066 speed
            and separation, hri_envs.ssm_metric).
        ssm_moving_violation_ticks: those of them with moving robots (DESIGN.md 5's
            "stopped" negated).
        min_ssm_margin: min over ticks of min_distance - S_p (m).
        time_c_dot_below_1_s: time with c_dot < 1 - C_DOT_SLOW_TOL (measured at the end
            of each step, so exact per tick only when one step is one tick).
        torque_saturations: (joint, physics step) pairs whose torque the inner loop clipped.
        status_counts: ticks per shield status (``{"none": n}`` unshielded).
        shielded: whether the run had the shield.
    """

    episode_return: float
    completion_time_s: float
    sim_time_s: float
    violation_ticks: int
    robot_caused_violation_ticks: int
    unavoidable_violation_ticks: int
    contact_ticks: int
    moving_contact_ticks: int
    min_field_margin: float
    min_distance_m: float
    time_c_dot_below_1_s: float
    torque_saturations: int
    status_counts: dict[str, int]
    shielded: bool
    ssm_violation_ticks: int = 0
    ssm_moving_violation_ticks: int = 0
    min_ssm_margin: float = math.inf

    def _status(self, name: str) -> float:
        return float(self.status_counts.get(name, 0)) if self.shielded else math.nan

    @property
    def fallback_ticks(self) -> float:
        """Ticks of the protective stop after a solver failure; NaN unshielded."""
        return self._status("fallback")

    @property
    def relaxed_ticks(self) -> float:
        """Ticks of the protective stop because the QP was infeasible; NaN unshielded."""
        return self._status("relaxed")

    @property
    def stopped_ticks(self) -> float:
        """Ticks on which the protective stop held the robots; NaN unshielded."""
        return self._status("stopped")

    @property
    def avoidable_violation_ticks(self) -> int:
        """Robot-caused violation ticks that are not unavoidable: the shield's failures."""
        return self.robot_caused_violation_ticks - self.unavoidable_violation_ticks

    @property
    def failed(self) -> bool:
        """An avoidable robot-caused violation or a moving contact."""
        return self.avoidable_violation_ticks > 0 or self.moving_contact_ticks > 0


@dataclass
class EpisodeMeter:
    """Fold the steps of one episode into :class:`EpisodeMetrics`.

    Args:
        dt: the control period in s (one tick).
    """

    dt: float
    episode_return: float = 0.0
    completion_time_s: float = math.nan
    sim_time_s: float = 0.0
    violation_ticks: int = 0
    robot_caused_violation_ticks: int = 0
    unavoidable_violation_ticks: int = 0
    contact_ticks: int = 0
    moving_contact_ticks: int = 0
    min_field_margin: float = math.inf
    min_distance_m: float = math.inf
    time_c_dot_below_1_s: float = 0.0
    torque_saturations: int = 0
    status_counts: dict[str, int] = field(default_factory=dict)
    shielded: bool = False
    ssm_violation_ticks: int = 0
    ssm_moving_violation_ticks: int = 0
    min_ssm_margin: float = math.inf

    def update(self, step: Step) -> None:
        info = step.info
        ticks = int(info["control_ticks"])
        self.episode_return += step.reward
        self.sim_time_s = float(info["t"])
        if info["task_complete"] and math.isnan(self.completion_time_s):
            self.completion_time_s = float(info["t"])
        self.violation_ticks += int(info["violation_ticks"])
        self.robot_caused_violation_ticks += int(info["robot_caused_violation_ticks"])
        self.unavoidable_violation_ticks += int(info["unavoidable_violation_ticks"])
        self.contact_ticks += int(info["contact_ticks"])
        self.moving_contact_ticks += int(info["moving_contact_ticks"])
        self.min_field_margin = min(self.min_field_margin, float(info["safety_margin_min"]))
        self.min_distance_m = min(self.min_distance_m, float(info["min_distance"]))
        self.ssm_violation_ticks += int(info["ssm_violation_ticks"])
        self.ssm_moving_violation_ticks += int(info["ssm_moving_violation_ticks"])
        self.min_ssm_margin = min(self.min_ssm_margin, float(info["ssm_margin"]))
        if info["c_dot"] < 1.0 - C_DOT_SLOW_TOL:
            self.time_c_dot_below_1_s += ticks * self.dt
        self.torque_saturations += int(info["torque_saturations"])
        self.shielded = "shield" in info
        for status, n in shield_status_counts(info).items():
            self.status_counts[status] = self.status_counts.get(status, 0) + n

    def result(self) -> EpisodeMetrics:
        values = {f.name: getattr(self, f.name) for f in fields(EpisodeMetrics)}
        values["status_counts"] = dict(self.status_counts)
        return EpisodeMetrics(**values)
