"""Gymnasium environment ``hri_envs/CooperativeTransport-v0``.

Three mobile manipulators carry two loads (PS1 -> DS, back to PS2, PS2 -> DS)
along a planned path while a human walks in the cell. The policy chooses the
time-scaling acceleration c_ddot and a joint acceleration delta_u added to the
CLIK law (eq. 10); the environment applies them unfiltered. Wrap it in
``shields.CBFShield`` to filter any policy's action.

Action: ``Box(-1, 1, (25,), float32)`` = ``[c_ddot, delta_u (3 robots x 8)]``,
scaled affinely to ``c_ddot = 10 a[0]`` s/s^2 and
``delta_u[i, j] = a[1 + 8 i + j] * delta_u_max[j]`` with
``delta_u_max = [0.5, 0.5, 20, 20, 20, 35, 45, 45]`` (m/s^2, rad/s^2).
Out-of-range actions are clipped to the box; NaN, inf or a wrong shape raise
ValueError. The action is held for ``control_hz / policy_hz`` control ticks.

Observation: ``Box(-inf, inf, (119,), float32)``, in this order:

====================  ====  ==================================================
slice                 size  content
====================  ====  ==================================================
``[0:18]``            18    arm joints j1..j6 of robots 0..2 (rad)
``[18:24]``           6     platform x, y relative to the load centroid (m)
``[24:48]``           24    joint velocities (m/s, rad/s), robot-major
``[48:50]``           2     c / T (task progress), c_dot
``[50:68]``           18    task tracking error sigma_r - sigma (mm, mrad)
``[68:113]``          45    15 human points relative to the load centroid (m)
``[113:115]``         2     human pelvis planar velocity (m/s)
``[115:116]``         1     safety margin (F - F_min) / F_min, clipped to [-1, 10]
``[116:119]``         3     per-robot field F_i / F_min, clipped to [0, 10]
====================  ====  ==================================================

Without a human the human entries are 0 and the margins their clip maxima.

Reward: the sum of the terms reported as ``info["reward_<name>"]``:
``progress`` (nominal seconds of the plan advanced in the step),
``violation`` (- weight * fraction of the step's ticks with F < F_min),
``effort`` (- weight * mean squared normalised delta_u), ``tracking``
(- weight * position tracking error in m), ``completion`` (bonus when the
task completes) and ``contact`` (penalty on human-robot contact).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from hri_envs.cell import WorkCell
from hri_envs.core import Rates, SafetySpec, TickRecord, TransportCore
from hri_envs.errors import StateError
from hri_envs.sim import CameraSpec

N_ACTION = 25
OBS_DIM = 119
OBS_C_DOT = 49  # index of c_dot in the observation (see the table above)
OBS_MARGIN = 115  # index of (F - F_min) / F_min
TRACKING_SCALE = 1000.0  # m -> mm, rad -> mrad in the observation
MARGIN_CLIP = (-1.0, 10.0)
FIELD_CLIP = (0.0, 10.0)


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the module docstring)."""

    progress: float = 1.0
    violation: float = 1.0
    effort: float = 0.01
    tracking: float = 1.0
    completion: float = 10.0
    contact: float = 10.0


class CooperativeTransportEnv(gym.Env):
    """Human-multi-robot cooperative transport (see the module docstring).

    Args:
        render_mode: "rgb_array" (headless TinyRenderer) or "human" (PyBullet GUI).
        physics_hz, control_hz, policy_hz: the three rates.
        human: "scripted" (timed waypoints), "velocity" (set_human_velocity or
            ``human_policy(t, points) -> (vx, vy)``) or "none".
        human_schedule: [(t, x, y), ...] for the scripted human; default: the
            paper's (walk to BS1, wait, cross to BS2).
        human_jitter: (time jitter s, position jitter m) applied at each reset
            from ``self.np_random``; None for none.
        field_min: F-bar_min (paper: 33).
        max_episode_time: truncate after this many simulated seconds.
        terminate_on_contact: end the episode when the human touches a robot (the
            human's body never pushes the robots; a touch is measured, not simulated).
        cell: the work cell layout.
        reward_weights: weights of the reward terms.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        physics_hz: float = 1000.0,
        control_hz: float = 100.0,
        policy_hz: float = 10.0,
        human: str = "scripted",
        human_schedule: list[tuple[float, float, float]] | None = None,
        human_jitter: tuple[float, float] | None = None,
        human_policy: Callable[[float, np.ndarray], np.ndarray] | None = None,
        field_min: float = 33.0,
        max_episode_time: float = 150.0,
        terminate_on_contact: bool = True,
        cell: WorkCell | None = None,
        reward_weights: RewardWeights | None = None,
        camera: CameraSpec | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if not np.isfinite(max_episode_time) or max_episode_time <= 0:
            raise ValueError(f"max_episode_time must be positive, got {max_episode_time}")
        self.render_mode = render_mode
        self.core = TransportCore(
            cell=cell,
            rates=Rates(physics_hz, control_hz, policy_hz),
            safety=SafetySpec(field_min=field_min),
            human=human,
            human_schedule=human_schedule,
            human_jitter=human_jitter,
            human_policy=human_policy,
            gui=render_mode == "human",
        )
        self.metadata = {**self.metadata, "render_fps": policy_hz}
        self.max_episode_time = float(max_episode_time)
        self.terminate_on_contact = bool(terminate_on_contact)
        self.reward_weights = reward_weights or RewardWeights()
        self.camera = camera or CameraSpec()
        scale = self.core.action_scale
        self._delta_u_max = np.tile(np.asarray(scale.delta_u_max), (self.core.n_robots, 1))
        self.action_space = gym.spaces.Box(-1.0, 1.0, (N_ACTION,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self._episode_over = True
        self._started = False

    # ------------------------------------------------------------------ public helpers
    @property
    def stations(self) -> dict[str, tuple[float, float]]:
        """Station name -> (x, y) in m."""
        return dict(self.core.cell.stations)

    def action_to_physical(self, action: np.ndarray) -> tuple[float, np.ndarray]:
        """Normalised action (25,) -> (c_ddot, delta_u (N, 8)) in physical units."""
        a = self._check_action(action)
        return float(a[0] * self.core.action_scale.c_ddot_max), a[1:].reshape(
            self.core.n_robots, 8
        ) * self._delta_u_max

    def physical_to_action(self, c_ddot: float, delta_u: np.ndarray) -> np.ndarray:
        """(c_ddot, delta_u (N, 8)) -> normalised action (25,), float32."""
        a = np.concatenate(
            [[c_ddot / self.core.action_scale.c_ddot_max],
             (np.asarray(delta_u) / self._delta_u_max).reshape(-1)]
        )
        return a.astype(np.float32)

    def shield_state(self):
        """The current control tick's ``shields.state.ShieldState``."""
        return self.core.shield_state()

    def safety_state(self) -> dict[str, np.ndarray]:
        """Arrays for ``shields.field.safety_field`` at the current tick."""
        return self.core.safety_state()

    def set_control_filter(self, fn) -> None:
        """Install a per-control-tick action filter (used by the shields)."""
        self.core.set_control_filter(fn)

    def set_human_velocity(self, velocity: np.ndarray) -> None:
        """Command the velocity-driven human (m/s, clipped to 1.6 m/s)."""
        self.core.set_human_velocity(velocity)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        record = self.core.reset(self.np_random)
        self._episode_over = False
        self._started = True
        info = self._info([record], reward_terms={})
        return self._observation(), info

    def step(self, action: np.ndarray):
        if not self._started:
            raise StateError("call reset() before step()")
        if self._episode_over:
            raise StateError("the episode has ended: call reset() before step()")
        c_ddot, delta_u = self.action_to_physical(action)
        records: list[TickRecord] = []
        c_before = self.core.c
        for _ in range(self.core.rates.control_per_policy):
            rec = self.core.tick(c_ddot, delta_u)
            records.append(rec)
            if (rec.contact and self.terminate_on_contact) or self.core.task_complete:
                break
        last = records[-1]
        terminated = bool((last.contact and self.terminate_on_contact) or self.core.task_complete)
        truncated = bool(not terminated and self.core.t >= self.max_episode_time - 1e-9)
        terms = self._reward_terms(records, c_before, terminated)
        self._episode_over = terminated or truncated
        reward = float(sum(terms.values()))
        return self._observation(), reward, terminated, truncated, self._info(records, terms)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.core.sim.render(self.camera)
        return None

    def close(self) -> None:
        self.core.close()
        self._started = False
        self._episode_over = True

    # ------------------------------------------------------------------ internals
    def _check_action(self, action: np.ndarray) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (N_ACTION,):
            raise ValueError(f"action must have shape ({N_ACTION},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action contains NaN or inf")
        return np.clip(a, -1.0, 1.0)

    def _reward_terms(self, records, c_before: float, terminated: bool) -> dict[str, float]:
        w = self.reward_weights
        du = np.array([r.delta_u / self._delta_u_max for r in records])
        last = records[-1]
        return {
            "progress": w.progress * float(self.core.c - c_before),
            "violation": -w.violation * float(np.mean([r.violation for r in records])),
            "effort": -w.effort * float(np.mean(du**2)),
            "tracking": -w.tracking * float(last.tracking_error_pos),
            "completion": w.completion * float(self.core.task_complete),
            "contact": -w.contact * float(last.contact),
        }

    def _observation(self) -> np.ndarray:
        core = self.core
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
                [np.clip((core.field_value - f_min) / f_min, *MARGIN_CLIP)],
                np.clip(core.field_per_robot / f_min, *FIELD_CLIP),
            ]
        )
        return obs.astype(np.float32)

    def _info(self, records: list[TickRecord], reward_terms: dict[str, float]) -> dict:
        core = self.core
        last = records[-1]
        info = {
            "t": core.t,
            "safety_field": float(last.safety_field),
            "safety_field_min": float(core.safety.field_min),
            "safety_margin_min": float(
                min(r.safety_field for r in records) - core.safety.field_min
            ),
            "cost": float(any(r.violation for r in records)),
            "violation_ticks": int(sum(r.violation for r in records)),
            "robot_caused_violation": bool(any(r.robot_caused_violation for r in records)),
            "robot_caused_violation_ticks": int(
                sum(r.robot_caused_violation for r in records)
            ),
            "min_distance": float(min(r.min_distance for r in records)),
            "contact": bool(last.contact),
            "joint_positions": core.q.copy(),
            "joint_velocities": core.qd.copy(),
            "joint_accelerations": last.qdd_measured.copy(),
            "joint_torques": last.torques.copy(),
            "torque_saturations": int(sum(r.saturated for r in records)),
            "c": float(core.c),
            "c_dot": float(core.c_dot),
            "c_ddot": float(last.c_ddot),
            "task_progress": float(min(core.c / core.trajectory.duration, 1.0)),
            "task_complete": bool(core.task_complete),
            "tracking_error_pos": float(last.tracking_error_pos),
            "tracking_error_rot": float(last.tracking_error_rot),
            "control_ticks": len(records) if reward_terms else 0,
        }
        for name, value in reward_terms.items():
            info[f"reward_{name}"] = value
        return info
