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

Observation: ``Box(low, high, (119,), float32)``, in this order, every entry
clipped to its bound (finite bounds, ``hri_envs.views.team_observation_bounds``):

====================  ====  ================================================  ============
slice                 size  content                                           bound
====================  ====  ================================================  ============
``[0:18]``            18    arm joints j1..j6 of robots 0..2 (rad)            joint limits
``[18:24]``           6     platform x, y relative to the load centroid (m)   +-100
``[24:48]``           24    joint velocities (m/s, rad/s), robot-major        +-100
``[48:50]``           2     c / T (task progress), c_dot                      [-1, 2], +-10
``[50:68]``           18    task tracking error sigma_r - sigma (mm, mrad)    +-1e4
``[68:113]``          45    15 human points relative to the load centroid (m) +-100
``[113:115]``         2     human pelvis planar velocity (m/s)                +-10
``[115:116]``         1     safety margin (F - F_min) / F_min                 [-1, 10]
``[116:119]``         3     per-robot field F_i / F_min                       [0, 10]
====================  ====  ================================================  ============

Without a human the human entries are 0 and the margins their clip maxima.

Reward: the sum of the terms reported as ``info["reward_<name>"]``:
``progress`` (nominal seconds of the plan advanced in the step),
``violation`` (- weight * fraction of the step's ticks with F < F_min),
``effort`` (- weight * mean squared normalised delta_u), ``tracking``
(- weight * position tracking error in m), ``completion`` (bonus when the
task completes) and ``contact`` (penalty on human-robot contact).

Info (``reset`` and ``step``; a step's values cover all its control ticks, "last"
means its last tick). ``step`` adds ``reward_<name>`` for every reward term and the
shield wrappers add ``shield``:

================================  ======================================================
key                               content
================================  ======================================================
``t``                             simulated time (s)
``safety_field``                  F-bar at the last tick (inf without a human)
``safety_field_min``              F-bar_min
``safety_margin_min``             min over the ticks of F-bar - F-bar_min
``cost``                          1.0 if any tick violated F-bar >= F-bar_min, else 0.0
``violation_ticks``               number of violating ticks
``robot_caused_violation``        whether any violation was robot-caused (DESIGN.md 5)
``robot_caused_violation_ticks``  number of robot-caused violating ticks (robots' share of
                                  dF/dt below -1e-6 F_min per s, hri_envs.core.SafetySpec)
``unavoidable_violation_ticks``   the robot-caused ones that a braking oracle could not
                                  avoid either (ticks of a clean protective stop before
                                  rest; shields.supervisor, docs/SHIELD.md E)
``min_distance``                  min true human-robot surface distance (m, inf: no human)
``contact``                       human-robot contact at the last tick
``contact_ticks``                 ticks with contact
``moving_contact_ticks``          ticks with contact while some joint moves faster than
                                  0.01 m/s or rad/s (DESIGN.md 5)
``robots_stopped``                every joint speed <= 0.01 at the end of the step
``protective_stop_ticks``         ticks on which a shield's protective stop acted
``ssm_separation``                ISO/TS 15066 protective separation distance S_p at the
                                  last tick (m; hri_envs.ssm_metric, shields.SSMParams)
``ssm_margin``                    min over the ticks of min_distance - S_p (m)
``ssm_violation``                 whether any tick had min_distance < S_p
``ssm_violation_ticks``           number of such ticks
``ssm_moving_violation_ticks``    those of them with some joint faster than 0.01
``ssm_terms``                     S_p's terms at the last tick (s_h, s_r, s_s, intrusion,
                                  uncertainties, reaction and stop time, speeds)
``joint_positions``               q (N, 8) at the end of the step
``joint_velocities``              qd (N, 8) at the end of the step
``joint_accelerations``           measured qdd (N, 8), mean over the last tick
``joint_torques``                 applied torques (N, 8) at the last physics step
``torque_saturations``            number of (physics step, joint) torque clips
``c``                             time-scaling state c (s)
``c_dot``                         c_dot
``c_ddot``                        applied c_ddot at the last tick (after clipping / shield)
``task_progress``                 c / T, at most 1
``task_complete``                 whether c reached the end of the plan
``tracking_error_pos``            max |sigma_r - sigma| over position entries, last tick (m)
``tracking_error_rot``            the same over orientation entries, last tick (rad)
``control_ticks``                 control ticks run in the step (0 at reset)
================================  ======================================================

The cost: ``info["cost"]`` is binary per policy step, as Safety-Gymnasium and
OmniSafe count it against a cost threshold. Two continuous alternatives follow
from the same ``info``: the fraction of violating ticks,
``violation_ticks / control_ticks``, and the relative shortfall below F-bar_min,
``max(0, -safety_margin_min) / safety_field_min`` (0 while safe, larger the
deeper the violation). ``hri_envs.safe_rl.CostStepAdapter(env, cost=...)``
returns any of the three as a separate step value,
``(obs, reward, cost, terminated, truncated, info)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec

from hri_envs.cell import WorkCell
from hri_envs.checks import all_finite, check_env_numbers, check_jitter, check_number
from hri_envs.core import CELL_FIELD_MIN, Rates, SafetySpec, TickRecord, TransportCore
from hri_envs.errors import StateError
from hri_envs.perception import Perception
from hri_envs.sim import CameraSpec
from hri_envs.views import (
    DEFAULT_EPISODE_TIME_S,
    FIELD_CLIP,
    MARGIN_CLIP,
    N_ACTION,
    OBS_C_DOT,
    OBS_DIM,
    OBS_MARGIN,
    TRACKING_SCALE,
    RewardWeights,
    delta_u_scale,
    episode_steps,
    is_terminal,
    physical_to_team_action,
    run_policy_step,
    step_info,
    task_reward_terms,
    team_action_to_physical,
    team_observation,
    team_observation_bounds,
)
from shields.cbf import CBFParams

__all__ = [
    "FIELD_CLIP",
    "MARGIN_CLIP",
    "N_ACTION",
    "OBS_C_DOT",
    "OBS_DIM",
    "OBS_MARGIN",
    "TRACKING_SCALE",
    "CooperativeTransportEnv",
    "RewardWeights",
]


class CooperativeTransportEnv(gym.Env):
    """Human-multi-robot cooperative transport (see the module docstring).

    Args:
        render_mode: "rgb_array" (headless TinyRenderer) or "human" (PyBullet GUI;
            without a display it runs headless and shows nothing, with one
            ``hri_envs.errors.HeadlessGuiWarning``).
        physics_hz, control_hz, policy_hz: the three rates.
        fidelity: "paper" (computed torque at physics_hz, the default) or "ideal"
            (ideal actuators, for training; hri_envs.sim, README "Performance").
        plant: who integrates the paper fidelity's plant: "chain" (the default: the
            compiled rigid chain, PyBullet's numbers to rounding, PyBullet itself
            wherever a contact or a joint limit may act) or "bullet" (PyBullet at every
            physics step); hri_envs.sim.
        human: "scripted" (timed waypoints), "velocity" (set_human_velocity or
            ``human_policy(t, points) -> (vx, vy)``) or "none".
        human_schedule: [(t, x, y), ...] for the scripted human; default: the
            paper's (walk to BS1, wait, cross to BS2).
        human_jitter: (time jitter s, position jitter m) applied at each reset
            from ``self.np_random``; None for none.
        field_min: F-bar_min (default: this cell's calibrated 68; the paper's is 33).
        max_episode_time: truncate after this many simulated seconds, i.e. after
            ``max_episode_steps = ceil(max_episode_time * policy_hz)`` steps (also
            the ``spec.max_episode_steps`` that ``gym.make`` records).
        terminate_on_contact: end the episode when the human touches a robot (the
            human's body never pushes the robots; a touch is measured, not simulated).
        clamp_time_scaling: saturate c_ddot so that 0 <= c_dot <= 1 at every tick (the
            plan is never run backwards or faster than planned, so shielded and
            unshielded runs differ by safety alone); False leaves c_dot free.
        cell: the work cell layout.
        reward_weights: weights of the reward terms.
        perception: the person tracker between the human and the shield
            (:class:`hri_envs.Perception`: latency, noise, drops, rate); None or
            ``Perception()``: the shield reads the true human. The env's metrics stay on
            the true human either way.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    _spec: EnvSpec | None = None

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        physics_hz: float = 1000.0,
        fidelity: str = "paper",
        plant: str = "chain",
        control_hz: float = 100.0,
        policy_hz: float = 10.0,
        human: str = "scripted",
        human_schedule: list[tuple[float, float, float]] | None = None,
        human_jitter: tuple[float, float] | None = None,
        human_policy: Callable[[float, np.ndarray], np.ndarray] | None = None,
        field_min: float = CELL_FIELD_MIN,
        max_episode_time: float = DEFAULT_EPISODE_TIME_S,
        terminate_on_contact: bool = True,
        clamp_time_scaling: bool = True,
        cell: WorkCell | None = None,
        reward_weights: RewardWeights | None = None,
        camera: CameraSpec | None = None,
        perception: Perception | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        check_env_numbers(physics_hz=physics_hz, control_hz=control_hz, policy_hz=policy_hz,
                          field_min=field_min)
        check_number("max_episode_time", max_episode_time, low=0.0)
        human_jitter = check_jitter(human_jitter)
        self.render_mode = render_mode
        self.core = TransportCore(
            cell=cell,
            rates=Rates(physics_hz, control_hz, policy_hz),
            safety=SafetySpec(field_min=field_min),
            human=human,
            human_schedule=human_schedule,
            human_jitter=human_jitter,
            human_policy=human_policy,
            clamp_time_scaling=clamp_time_scaling,
            gui=render_mode == "human",
            fidelity=fidelity,
            plant=plant,
            perception=perception,
        )
        self.metadata = {**self.metadata, "render_fps": policy_hz}
        self.max_episode_time = float(max_episode_time)
        self.max_episode_steps = episode_steps(self.max_episode_time, policy_hz)
        self.terminate_on_contact = bool(terminate_on_contact)
        self.reward_weights = reward_weights or RewardWeights()
        self.camera = camera or CameraSpec()
        self._delta_u_max = delta_u_scale(self.core)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (N_ACTION,), np.float32)
        obs_low, obs_high = team_observation_bounds(self.core)
        self.observation_space = gym.spaces.Box(obs_low, obs_high, (OBS_DIM,), np.float32)
        self._episode_over = True
        self._started = False

    @property
    def spec(self) -> EnvSpec | None:
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        # The registration has no step limit (it depends on policy_hz, a keyword): the
        # spec gym.make sets records the derived one, for libraries that read it.
        if value is not None and value.max_episode_steps is None:
            value = dataclasses.replace(value, max_episode_steps=self.max_episode_steps)
        self._spec = value

    # ------------------------------------------------------------------ public helpers
    @property
    def stations(self) -> dict[str, tuple[float, float]]:
        """Station name -> (x, y) in m."""
        return dict(self.core.cell.stations)

    def action_to_physical(self, action: np.ndarray) -> tuple[float, np.ndarray]:
        """Normalised action (25,) -> (c_ddot, delta_u (N, 8)) in physical units."""
        return team_action_to_physical(self.core, self._check_action(action), self._delta_u_max)

    def physical_to_action(self, c_ddot: float, delta_u: np.ndarray) -> np.ndarray:
        """(c_ddot, delta_u (N, 8)) -> normalised action (25,), float32."""
        return physical_to_team_action(self.core, c_ddot, delta_u, self._delta_u_max)

    def shield_state(self):
        """The current control tick's ``shields.state.ShieldState``."""
        return self.core.shield_state()

    def safety_state(self) -> dict[str, np.ndarray]:
        """Arrays for ``shields.field.safety_field`` at the current tick."""
        return self.core.safety_state()

    def perception_bounds(self):
        """``shields.robust.PerceptionBounds`` of what the shield reads of the human
        (``perception=``), or None for perfect perception (the robust shield reads it)."""
        return self.core.perception_bounds()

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
        c_before = self.core.c
        records = run_policy_step(self.core, c_ddot, delta_u, self.terminate_on_contact)
        terminated = is_terminal(self.core, records[-1], self.terminate_on_contact)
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
        if not all_finite(a):
            raise ValueError("action contains NaN or inf")
        # the clip as np.clip computes it, without its wrapper (this runs every step)
        return np.minimum(np.maximum(a, -1.0), 1.0)

    def _reward_terms(self, records, c_before: float, terminated: bool) -> dict[str, float]:
        return task_reward_terms(
            self.core, records, c_before, self.reward_weights, self._delta_u_max
        )

    def _observation(self) -> np.ndarray:
        return team_observation(self.core)

    def _info(self, records: list[TickRecord], reward_terms: dict[str, float]) -> dict:
        return step_info(self.core, records, reward_terms)


def make_shielded(*, shield_params: CBFParams | None = None, **env_kwargs) -> gym.Env:
    """Entry point of ``hri_envs/CooperativeTransportShielded-v0``.

    :class:`CooperativeTransportEnv` with ``env_kwargs`` behind
    :class:`shields.CBFShield` with ``shield_params`` (default: the paper's)::

        gym.make("hri_envs/CooperativeTransportShielded-v0", policy_hz=20,
                 shield_params=CBFParams(gamma_F=0.3))
    """
    from shields import CBFShield

    return CBFShield(CooperativeTransportEnv(**env_kwargs), params=shield_params)
