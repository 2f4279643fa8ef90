"""PettingZoo ``cooperative_transport_v0``: the cooperative transport as a multi-agent env.

A thin :class:`pettingzoo.ParallelEnv` adapter over the same
:class:`~hri_envs.core.TransportCore` as the Gymnasium env
``hri_envs/CooperativeTransport-v0``; the policy step, the team observation,
the task reward and the safety ``info`` are the shared helpers of
:mod:`hri_envs.views`, so the two envs agree by construction::

    from hri_envs import cooperative_transport_v0

    env = cooperative_transport_v0.parallel_env(human="agent", max_cycles=300)
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

``env(**kwargs)`` / ``raw_env(**kwargs)`` give the AEC form (``parallel_to_aec``).

Agents
------
=============  =======================  ===============================================
agent          action                   meaning
=============  =======================  ===============================================
``robot_i``    ``Box(-1, 1, (8,))``     delta_u of robot i, scaled by
                                        ``delta_u_max = [0.5, 0.5, 20, 20, 20, 35, 45, 45]``
``scaler_0``   ``Box(-1, 1, (1,))``     c_ddot, scaled by ``c_ddot_max = 10`` s/s^2
``human_0``    ``Box(-1.6, 1.6, (2,))`` planar walking velocity (m/s), norm-clipped to
                                        1.6 m/s; only with ``human="agent"``
=============  =======================  ===============================================

Agent names follow PettingZoo's ``<kind>_<number>`` (``SCALER``, ``HUMAN``; renamed
from ``scaler`` and ``human``, see CHANGELOG.md). Robot and scaler actions are scaled
exactly like the Gymnasium env's (``[scaler_0, robot_0, robot_1, robot_2]`` is
its 25-d action). Out-of-box
actions are clipped to the box; a missing or unknown agent, a wrong shape,
NaN or inf raise :class:`~hri_envs.errors.ConfigurationError` (a ValueError)
naming the agent. Actions are held for ``control_hz / policy_hz`` control
ticks; the human command is applied through ``TransportCore.set_human_velocity``
(``human="agent"`` is the core's ``"velocity"`` human).

Observations
------------
* ``scaler_0``: the Gymnasium env's observation (119,), same layout
  (``hri_envs.transport_env``), so a single-agent policy such as
  ``agents.policies.PaperController`` reads it unchanged.
* ``robot_i``: the same 119 entries followed by a one-hot robot index (3,)
  (a ``(122,)`` Box), so a policy shared by the robots can tell them apart.
* ``human_0`` (a ``(28,)`` Box), world frame, m and m/s:

  =============  ====  =====================================================
  slice          size  content
  =============  ====  =====================================================
  ``[0:2]``      2     pelvis x, y
  ``[2:4]``      2     pelvis planar velocity
  ``[4:7]``      3     load centroid relative to the pelvis ground point
  ``[7:13]``     6     platform centres x, y relative to the pelvis, robot-major
  ``[13:19]``    6     platform velocities, robot-major
  ``[19:21]``    2     goal station BS2 relative to the pelvis
  ``[21:23]``    2     task progress c / T, c_dot
  ``[23:24]``    1     safety margin (F - F_min) / F_min, clipped to [-1, 10]
  ``[24:27]``    3     per-robot field F_i / F_min, clipped to [0, 10]
  ``[27:28]``    1     min human-robot distance, clipped to [-1, 10]
  =============  ====  =====================================================

``state()`` (``state_space``, a ``(147,)`` Box) concatenates the team
observation and the human view (the scripted human's too; zeros without a human),
for centralised critics. Every box is finite: the team part uses the Gymnasium env's
bounds (``hri_envs.views.team_observation_bounds``), the one-hot [0, 1], the human
view bounds of the same kind (positions 100 m, speeds 10 m/s, the clips above),
and every observation is clipped to its box.

Rewards and infos
-----------------
The robots and the scaler share the Gymnasium env's task reward (the same
``info["reward_<term>"]``). The human's reward is ``human_reward``:

* ``"adversarial"``: minus the safety margin, ``-(F - F_min) / F_min`` averaged
  over the step's control ticks (clipped to [-1, 10] per tick);
* ``"cooperative"``: the metres walked towards BS2 in the step minus
  ``contact`` weight times the contact flag.

Every agent's ``info`` carries the Gymnasium env's keys (``safety_field``,
``safety_field_min``, ``cost``, ``min_distance``, ``robot_caused_violation``,
...); the human's adds ``human_command`` and ``reward_human_<term>``.

Episodes end for all agents at once: termination on task completion (and on
human-robot contact if ``terminate_on_contact``), truncation after exactly
``max_cycles`` steps (default: 150 s of simulated time,
``ceil(150 * policy_hz)``). The randomness (the scripted human's jitter) is drawn
from the generator seeded by ``reset(seed=...)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from hri_envs.cell import WorkCell
from hri_envs.checks import check_env_numbers, check_jitter, check_positive_int
from hri_envs.core import CELL_FIELD_MIN, Rates, SafetySpec, TickRecord, TransportCore
from hri_envs.errors import ConfigurationError, StateError
from hri_envs.human import MAX_WALKING_SPEED
from hri_envs.human_views import (
    HUMAN_GOAL_STATION,
    HUMAN_OBS_DIM,
    HumanRewardWeights,
    goal_distance,
    human_observation,
    human_observation_bounds,
    human_reward_terms,
)
from hri_envs.perception import Perception
from hri_envs.sim import CameraSpec
from hri_envs.views import (
    DEFAULT_EPISODE_TIME_S,
    N_ACTION,
    OBS_DIM,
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

__all__ = [
    "HUMAN",
    "HUMAN_MODES",
    "HUMAN_OBS_DIM",
    "HUMAN_REWARDS",
    "OBS_DIM",
    "ROBOT_OBS_DIM",
    "SCALER",
    "STATE_DIM",
    "CooperativeTransportParallelEnv",
    "HumanRewardWeights",
    "env",
    "parallel_env",
    "raw_env",
]

SCALER = "scaler_0"
HUMAN = "human_0"
HUMAN_MODES = ("scripted", "agent", "none")
HUMAN_REWARDS = ("adversarial", "cooperative")
_CORE_HUMAN = {"scripted": "scripted", "agent": "velocity", "none": "none"}
JOINTS_PER_ROBOT = 8
HUMAN_SPEED_MAX = MAX_WALKING_SPEED
N_ROBOTS_DEFAULT = 3
ROBOT_OBS_DIM = OBS_DIM + N_ROBOTS_DEFAULT
STATE_DIM = OBS_DIM + HUMAN_OBS_DIM


class CooperativeTransportParallelEnv(ParallelEnv):
    """Robots, time scaler and (optionally) human as PettingZoo agents (module docstring).

    Args:
        render_mode: "rgb_array" (headless TinyRenderer) or "human" (PyBullet GUI;
            without a display headless, with one HeadlessGuiWarning).
        physics_hz, control_hz, policy_hz: the three rates.
        fidelity: "paper" (computed torque at physics_hz, the default) or "ideal"
            (ideal actuators, for training; hri_envs.sim, README "Performance").
        plant: who integrates the paper fidelity's plant: "chain" (the default: the
            compiled rigid chain, PyBullet's numbers to rounding, PyBullet itself
            wherever a contact or a joint limit may act) or "bullet" (PyBullet at every
            physics step); hri_envs.sim.
        human: "scripted" (timed waypoints, no human agent), "agent" (the ``human_0``
            agent commands its walking velocity) or "none".
        human_reward: "adversarial" or "cooperative" (module docstring).
        human_schedule: [(t, x, y), ...]; the scripted human's waypoints, and the
            first point is the human agent's start. Default: the cell's schedule.
        human_jitter: (time jitter s, position jitter m) of the scripted human,
            drawn at each reset from the seeded generator; None for none.
        field_min: F-bar_min (default: this cell's calibrated 68; the paper's is 33).
        max_cycles: truncate after exactly this many steps; default: 150 s of
            simulated time at ``policy_hz``, as the Gymnasium env.
        terminate_on_contact: end the episode when the human touches a robot.
        clamp_time_scaling: saturate c_ddot so that 0 <= c_dot <= 1 (the plan is never
            run backwards or faster than planned); False leaves c_dot free.
        cell: the work cell layout.
        reward_weights: weights of the task reward (robots and scaler).
        human_reward_weights: weights of the cooperative human's reward.
        camera: the rgb_array camera.
        perception: the person tracker between the human and the shield
            (:class:`hri_envs.Perception`); None: the true human (as the Gymnasium env).
    """

    metadata = {
        "name": "cooperative_transport_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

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
        human_reward: str = "adversarial",
        human_schedule: list[tuple[float, float, float]] | None = None,
        human_jitter: tuple[float, float] | None = None,
        field_min: float = CELL_FIELD_MIN,
        max_cycles: int | None = None,
        terminate_on_contact: bool = True,
        clamp_time_scaling: bool = True,
        cell: WorkCell | None = None,
        reward_weights: RewardWeights | None = None,
        human_reward_weights: HumanRewardWeights | None = None,
        camera: CameraSpec | None = None,
        perception: Perception | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigurationError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if human not in HUMAN_MODES:
            raise ConfigurationError(f"human must be one of {HUMAN_MODES}, got {human!r}")
        if human_reward not in HUMAN_REWARDS:
            raise ConfigurationError(
                f"human_reward must be one of {HUMAN_REWARDS}, got {human_reward!r}"
            )
        check_env_numbers(physics_hz=physics_hz, control_hz=control_hz, policy_hz=policy_hz,
                          field_min=field_min)
        human_jitter = check_jitter(human_jitter)
        if max_cycles is None:
            max_cycles = episode_steps(DEFAULT_EPISODE_TIME_S, policy_hz)
        self.render_mode = render_mode
        self.human_mode = human
        self.human_reward = human_reward
        # A plain attribute, re-checked at reset: pettingzoo's parallel_api_test assigns it.
        self.max_cycles = _check_max_cycles(max_cycles)
        self.terminate_on_contact = bool(terminate_on_contact)
        self.reward_weights = reward_weights or RewardWeights()
        self.human_reward_weights = human_reward_weights or HumanRewardWeights()
        self.camera = camera or CameraSpec()
        self.core = TransportCore(
            cell=cell,
            rates=Rates(physics_hz, control_hz, policy_hz),
            safety=SafetySpec(field_min=field_min),
            human=_CORE_HUMAN[human],
            human_schedule=human_schedule,
            human_jitter=human_jitter,
            clamp_time_scaling=clamp_time_scaling,
            gui=render_mode == "human",
            fidelity=fidelity,
            plant=plant,
            perception=perception,
        )
        self.metadata = {**self.metadata, "render_fps": policy_hz}
        n = self.core.n_robots
        self.robot_agents: tuple[str, ...] = tuple(f"robot_{i}" for i in range(n))
        self.possible_agents: list[str] = [*self.robot_agents, SCALER]
        if human == "agent":
            self.possible_agents.append(HUMAN)
        self.agents: list[str] = []
        self._du_scale = delta_u_scale(self.core)
        self._goal = self.core.cell.station(HUMAN_GOAL_STATION)

        team_low, team_high = team_observation_bounds(self.core)
        robot_low = np.concatenate([team_low, np.zeros(n, np.float32)])
        robot_high = np.concatenate([team_high, np.ones(n, np.float32)])
        self._human_low, self._human_high = human_observation_bounds(self.core)
        self.observation_spaces: dict[str, spaces.Box] = {
            **{a: spaces.Box(robot_low, robot_high, (OBS_DIM + n,), np.float32)
               for a in self.robot_agents},
            SCALER: spaces.Box(team_low, team_high, (OBS_DIM,), np.float32),
        }
        self.action_spaces: dict[str, spaces.Box] = {
            **{a: spaces.Box(-1.0, 1.0, (JOINTS_PER_ROBOT,), np.float32)
               for a in self.robot_agents},
            SCALER: spaces.Box(-1.0, 1.0, (1,), np.float32),
        }
        if human == "agent":
            self.observation_spaces[HUMAN] = spaces.Box(
                self._human_low, self._human_high, (HUMAN_OBS_DIM,), np.float32
            )
            self.action_spaces[HUMAN] = spaces.Box(
                -HUMAN_SPEED_MAX, HUMAN_SPEED_MAX, (2,), np.float32
            )
        self.state_space = spaces.Box(
            np.concatenate([team_low, self._human_low]),
            np.concatenate([team_high, self._human_high]),
            (STATE_DIM,), np.float32,
        )
        self._one_hot = np.eye(n, dtype=np.float32)
        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._cycles = 0
        self._started = False

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation space (the same object on every call)."""
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Box:
        """The agent's action space (the same object on every call)."""
        return self.action_spaces[self._known(agent)]

    def _known(self, agent: str) -> str:
        if agent not in self.action_spaces:
            raise ConfigurationError(
                f"unknown agent {agent!r}; this env's agents are {self.possible_agents}"
            )
        return agent

    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator (seeded by ``reset(seed=...)``)."""
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    # ------------------------------------------------------------------ shield interface
    def shield_state(self):
        """The current control tick's ``shields.state.ShieldState``."""
        return self.core.shield_state()

    def perception_bounds(self):
        """``shields.robust.PerceptionBounds`` of what the shield reads of the human
        (``perception=``), or None for perfect perception (the robust shield reads it)."""
        return self.core.perception_bounds()

    def set_control_filter(self, fn) -> None:
        """Install a per-control-tick filter of the robots' and scaler's action (the shields)."""
        self.core.set_control_filter(fn)

    def action_to_physical(self, actions: Mapping[str, Any]) -> tuple[float, np.ndarray]:
        """The robots' and scaler's actions -> (c_ddot, delta_u (N, 8)) in physical units.

        Only the robot and scaler entries are read (a human entry is allowed and ignored).
        """
        team = [SCALER, *self.robot_agents]
        missing = [a for a in team if a not in actions]
        if missing:
            raise ConfigurationError(f"actions lack agent(s) {missing}; expected {team}")
        return team_action_to_physical(self.core, self.team_action(actions), self._du_scale)

    def physical_to_action(self, c_ddot: float, delta_u: np.ndarray) -> dict[str, np.ndarray]:
        """(c_ddot, delta_u (N, 8)) -> the scaler's and robots' normalised actions."""
        return self.split_team_action(
            physical_to_team_action(self.core, c_ddot, delta_u, self._du_scale)
        )

    def team_action(self, actions: Mapping[str, Any]) -> np.ndarray:
        """The Gymnasium env's 25-d action ``[scaler, robot_0, ..]`` from checked agent actions."""
        return np.concatenate(
            [self._check_agent_action(a, actions[a]) for a in (SCALER, *self.robot_agents)]
        )

    def split_team_action(self, action: np.ndarray) -> dict[str, np.ndarray]:
        """A Gymnasium-env action (25,) -> the scaler's and robots' actions (float32)."""
        a = np.asarray(action, dtype=np.float32)
        if a.shape != (N_ACTION,):
            raise ConfigurationError(f"a team action must have shape ({N_ACTION},), got {a.shape}")
        robots = a[1:].reshape(len(self.robot_agents), JOINTS_PER_ROBOT)
        split = {SCALER: a[:1].copy()}
        split.update({r: robots[i].copy() for i, r in enumerate(self.robot_agents)})
        return split

    # ------------------------------------------------------------------ PettingZoo API
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode; ``seed`` reseeds the generator (the human's jitter)."""
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        _check_max_cycles(self.max_cycles)
        record = self.core.reset(self.np_random)
        self.agents = list(self.possible_agents)
        self._cycles = 0
        self._started = True
        info = step_info(self.core, [record], {})
        return self._observations(), self._infos(info, {}, None)

    def step(
        self, actions: Mapping[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict],
    ]:
        """Advance one policy step with every live agent's action."""
        if not self._started:
            raise StateError("call reset() before step()")
        if not self.agents:
            raise StateError("the episode has ended: call reset() before step()")
        self._check_agents(actions)
        c_ddot, delta_u = self.action_to_physical(actions)
        command = None
        if HUMAN in self.agents:
            command = np.clip(
                self._check_agent_action(HUMAN, actions[HUMAN]), -HUMAN_SPEED_MAX, HUMAN_SPEED_MAX
            )
            command = self.core.set_human_velocity(command)  # norm-clipped to 1.6 m/s
        c_before, goal_before = self.core.c, self._goal_distance()
        records = run_policy_step(self.core, c_ddot, delta_u, self.terminate_on_contact)
        self._cycles += 1
        terminated = is_terminal(self.core, records[-1], self.terminate_on_contact)
        truncated = bool(not terminated and self._cycles >= self.max_cycles)

        terms = task_reward_terms(
            self.core, records, c_before, self.reward_weights, self._du_scale
        )
        team_reward = float(sum(terms.values()))
        human_terms = self._human_reward_terms(records, goal_before)
        rewards = {a: team_reward for a in self.agents}
        if HUMAN in rewards:
            rewards[HUMAN] = float(sum(human_terms.values()))
        observations = self._observations()
        infos = self._infos(step_info(self.core, records, terms), human_terms, command)
        terminations = dict.fromkeys(self.agents, terminated)
        truncations = dict.fromkeys(self.agents, truncated)
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state (147,): team observation then human view (module docstring)."""
        if not self._started:
            raise StateError("call reset() before state()")
        return np.concatenate([team_observation(self.core), self._human_view()])

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self.core.sim.render(self.camera)
        return None

    def close(self) -> None:
        self.core.close()
        self._started = False
        self.agents = []

    # ------------------------------------------------------------------ internals
    def _check_agents(self, actions: Mapping[str, Any]) -> None:
        if not isinstance(actions, Mapping):
            raise ConfigurationError(
                f"actions must be a dict agent -> action, got {type(actions).__name__}"
            )
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.agents]
        if missing or unknown:
            parts = []
            if missing:
                parts.append(f"lack agent(s) {missing}")
            if unknown:
                parts.append(f"hold unknown agent(s) {unknown}")
            raise ConfigurationError(
                f"actions {' and '.join(parts)}: expected one action for each of {self.agents}"
            )

    def _check_agent_action(self, agent: str, action: Any) -> np.ndarray:
        """The agent's action as float64, clipped to its box; ValueError names the agent."""
        space = self.action_spaces[agent]
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(
                f"action of agent {agent!r} must be a numeric array of shape {space.shape}"
            ) from exc
        if a.shape != space.shape:
            raise ConfigurationError(
                f"action of agent {agent!r} must have shape {space.shape}, got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ConfigurationError(
                f"action of agent {agent!r} contains NaN or inf: {a.tolist()}"
            )
        return np.clip(a, space.low, space.high)

    def _goal_distance(self) -> float:
        return goal_distance(self.core, self._goal)

    def _human_reward_terms(
        self, records: list[TickRecord], goal_before: float
    ) -> dict[str, float]:
        if HUMAN not in self.possible_agents:
            return {}
        return human_reward_terms(self.core, records, self.human_reward,
                                  self.human_reward_weights, self._goal, goal_before)

    def _human_view(self) -> np.ndarray:
        return human_observation(self.core, self._goal, self._human_low, self._human_high)

    def _observations(self) -> dict[str, np.ndarray]:
        team = team_observation(self.core)
        obs: dict[str, np.ndarray] = {
            r: np.concatenate([team, self._one_hot[i]]) for i, r in enumerate(self.robot_agents)
        }
        obs[SCALER] = team
        if HUMAN in self.possible_agents:
            obs[HUMAN] = self._human_view()
        return obs

    def _infos(
        self, info: dict, human_terms: dict[str, float], command: np.ndarray | None
    ) -> dict[str, dict]:
        infos = {a: dict(info) for a in self.possible_agents}
        if HUMAN in infos:
            infos[HUMAN]["human_command"] = (
                np.zeros(2) if command is None else np.asarray(command, dtype=float)
            )
            for name, value in human_terms.items():
                infos[HUMAN][f"reward_human_{name}"] = value
        return infos


def _check_max_cycles(max_cycles: Any) -> int:
    return check_positive_int("max_cycles", max_cycles)


def parallel_env(**kwargs: Any) -> CooperativeTransportParallelEnv:
    """The parallel env; keyword arguments as :class:`CooperativeTransportParallelEnv`."""
    return CooperativeTransportParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC form of :func:`parallel_env` (``pettingzoo.utils.parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(**kwargs))


env = raw_env
