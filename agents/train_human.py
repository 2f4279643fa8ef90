"""Train an adversarial human against the (shielded) robots, and evaluate robots against it.

The learner is the ``human`` agent of ``cooperative_transport_v0`` (walking
velocity, ``Box(-1.6, 1.6, (2,))``) with the adversarial reward
``-(F - F_min) / F_min``; the robots and the time scaler follow a fixed team
policy (default: the paper's controller, :class:`agents.policies.PaperController`),
behind :class:`shields.ParallelCBFShield` when ``shield=True``.
:class:`HumanAdversaryEnv` is that single-agent Gymnasium view of the parallel
env; :func:`train_human` trains stable-baselines3 PPO on it and saves
``out_dir/human_model.zip``; :func:`evaluate_against_human` runs a robot team
policy against a saved human (or the scripted one) and measures the field::

    from agents.train_human import evaluate_against_human, train_human

    result = train_human(20_000, "runs/human", seed=0, shield=True)
    learned = evaluate_against_human(result.model_path, shield=True)
    scripted = evaluate_against_human(None, shield=True)
    print(scripted.field_min - learned.field_min)

Episodes run through contacts (``terminate_on_contact=False``): with the
default termination a human minimising a mostly negative reward would learn to
end the episode by touching a robot, and the field would never be measured.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.errors import InputError
from agents.policies import PaperController
from hri_envs import cooperative_transport_v0 as ct
from hri_envs.cell import WorkCell

HUMAN_MODEL_FILE = "human_model.zip"
#: 15 s at the default 10 Hz policy rate: the default plan's first transport
#: (PS1 -> DS, t = 3-20 s) passes the human's side of the cell.
DEFAULT_MAX_CYCLES = 150
DEFAULT_N_STEPS = 512  # PPO rollout length (capped by the number of training steps)
DEFAULT_BATCH_SIZE = 64
MIN_N_STEPS = 8
# The learned human starts where the scripted one waits, at BS1 beside the first
# transport's path (the scripted one walks there from the north of the cell by t = 11 s);
# the scripted baseline keeps its whole schedule.
_BS1 = WorkCell().station("BS1")
LEARNED_HUMAN_START: list[tuple[float, float, float]] = [(0.0, float(_BS1[0]), float(_BS1[1]))]
ENV_DEFAULTS: dict[str, Any] = {"terminate_on_contact": False}


class HumanAdversaryEnv(gym.Env):
    """The human agent of ``cooperative_transport_v0`` as a single-agent Gymnasium env.

    Args:
        shield: put the robots' and the scaler's actions behind ParallelCBFShield.
        robot_policy: the team policy, SB3 ``predict`` on the team observation (119,)
            returning the Gymnasium env's 25-d action; default PaperController.
        human_reward: "adversarial" (the learner's objective) or "cooperative".
        max_cycles: episode length in policy steps.
        env_kwargs: further keyword arguments of ``cooperative_transport_v0.parallel_env``
            (``terminate_on_contact`` defaults to False here).

    ``info`` is the human agent's info (safety keys, ``shield`` when shielded).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        *,
        shield: bool = True,
        robot_policy: Any | None = None,
        human_reward: str = "adversarial",
        max_cycles: int = DEFAULT_MAX_CYCLES,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        kwargs = {**ENV_DEFAULTS, "human_schedule": LEARNED_HUMAN_START, **(env_kwargs or {})}
        for key in ("human", "human_reward", "max_cycles"):
            if key in kwargs:
                raise InputError(f"env_kwargs may not set {key!r}: it is fixed or an argument")
        penv = ct.parallel_env(
            human="agent", human_reward=human_reward, max_cycles=max_cycles, **kwargs
        )
        if shield:
            from shields import ParallelCBFShield  # local: agents imports shields lazily

            penv = ParallelCBFShield(penv)
        self.penv = penv
        self.shield = bool(shield)
        self.robot_policy = robot_policy if robot_policy is not None else PaperController()
        self.render_mode = kwargs.get("render_mode")
        self.observation_space = penv.observation_space(ct.HUMAN)
        self.action_space = penv.action_space(ct.HUMAN)
        self._team_obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, infos = self.penv.reset(seed=seed, options=options)
        self._team_obs = obs[ct.SCALER]
        return obs[ct.HUMAN], infos[ct.HUMAN]

    def step(self, action):
        team_action, _ = self.robot_policy.predict(self._team_obs, deterministic=True)
        actions = self.penv.unwrapped.split_team_action(team_action)
        actions[ct.HUMAN] = action
        obs, rewards, terminations, truncations, infos = self.penv.step(actions)
        self._team_obs = obs[ct.SCALER]
        return (
            obs[ct.HUMAN], rewards[ct.HUMAN], terminations[ct.HUMAN],
            truncations[ct.HUMAN], infos[ct.HUMAN],
        )

    def render(self):
        return self.penv.render()

    def close(self) -> None:
        self.penv.close()


@dataclass(frozen=True)
class TrainHumanResult:
    """What :func:`train_human` produced."""

    model_path: Path
    steps: int
    seed: int
    shield: bool
    wall_time_s: float


def train_human(
    steps: int,
    out_dir: str | Path,
    seed: int = 0,
    shield: bool = True,
    *,
    max_cycles: int = DEFAULT_MAX_CYCLES,
    robot_policy: Any | None = None,
    env_kwargs: dict[str, Any] | None = None,
    ppo_kwargs: dict[str, Any] | None = None,
    progress_bar: bool = False,
) -> TrainHumanResult:
    """Train the adversarial human with PPO and save ``out_dir/human_model.zip``.

    Args:
        steps: training timesteps (policy steps of the human); rounded up by PPO
            to a whole number of rollouts.
        out_dir: created if needed; the model is ``out_dir/human_model.zip``.
        seed: seeds PPO (torch, numpy) and the env.
        shield: train against robots behind ParallelCBFShield (else unfiltered).
        max_cycles: episode length in policy steps.
        robot_policy: the robots' team policy (default PaperController).
        env_kwargs: keyword arguments of ``cooperative_transport_v0.parallel_env``.
        ppo_kwargs: overrides of the PPO arguments (``n_steps``, ``learning_rate``, ...).
        progress_bar: show SB3's progress bar (needs tqdm and rich).

    Returns:
        :class:`TrainHumanResult` (model path, steps, wall time).

    Raises:
        InputError: non-positive ``steps`` or an unwritable ``out_dir``.
    """
    from stable_baselines3 import PPO  # local: importing torch is slow

    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise InputError(f"steps must be a positive integer, got {steps!r}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output directory {out}: {exc}") from exc
    env = HumanAdversaryEnv(
        shield=shield, robot_policy=robot_policy, max_cycles=max_cycles, env_kwargs=env_kwargs
    )
    n_steps = max(MIN_N_STEPS, min(DEFAULT_N_STEPS, steps))
    kwargs: dict[str, Any] = {
        "n_steps": n_steps, "batch_size": min(DEFAULT_BATCH_SIZE, n_steps),
        "seed": seed, "device": "cpu", "verbose": 0,
    }
    kwargs.update(ppo_kwargs or {})
    start = time.perf_counter()
    env.reset(seed=seed)
    model = PPO("MlpPolicy", env, **kwargs)
    model.learn(total_timesteps=steps, progress_bar=progress_bar)
    path = out / HUMAN_MODEL_FILE
    model.save(path)
    env.close()
    return TrainHumanResult(
        model_path=path, steps=int(model.num_timesteps), seed=seed, shield=bool(shield),
        wall_time_s=time.perf_counter() - start,
    )


@dataclass(frozen=True)
class HumanEvaluation:
    """A robot team against one human, over ``episodes`` episodes (seeds seed, seed + 1, ..).

    Attributes:
        human: "learned:<path>" or "scripted".
        field_min: lowest F-bar over every control tick.
        field_mean: mean of F-bar at the end of each policy step.
        violation_ticks, robot_caused_violation_ticks: control ticks with F < F_min,
            and those where the robots' own motion lowered F (DESIGN.md 5).
        contact_steps: policy steps ending in human-robot contact.
        min_distance: smallest human-robot distance (m; negative: penetration).
        human_return: mean episode return of the human's reward (learned human only).
        shield_fallbacks: protective stops (shielded runs).
        per_episode_field_min: field_min of each episode.
    """

    human: str
    shield: bool
    episodes: int
    field_min: float
    field_mean: float
    violation_ticks: int
    robot_caused_violation_ticks: int
    contact_steps: int
    min_distance: float
    human_return: float | None
    shield_fallbacks: int
    per_episode_field_min: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def load_human(model_path: str | Path):
    """A saved human (``human_model.zip`` or its directory) as an SB3 PPO model; or
    ``rllib:DIR``, the learned human of an RLlib self-play run (agents.rllib_policy)."""
    if str(model_path).startswith("rllib:"):
        from agents.rllib_policy import load_rllib_human

        return load_rllib_human(str(model_path))
    from stable_baselines3 import PPO

    path = Path(model_path)
    if path.is_dir():
        path = path / HUMAN_MODEL_FILE
    if not path.is_file():
        raise InputError(f"no human model at {path}")
    return PPO.load(path, device="cpu")


def evaluate_against_human(
    human_model: str | Path | None,
    robot_policy: Any | None = None,
    *,
    shield: bool = True,
    episodes: int = 1,
    seed: int = 0,
    max_cycles: int = DEFAULT_MAX_CYCLES,
    env_kwargs: dict[str, Any] | None = None,
    deterministic: bool = True,
) -> HumanEvaluation:
    """Run a robot team policy against a saved human, or the scripted one, and measure F-bar.

    Args:
        human_model: path of a saved human (file or directory); None for the
            scripted human of the default schedule (the baseline).
        robot_policy: SB3 ``predict`` on the team observation (119,) returning the
            Gymnasium env's 25-d action; default PaperController.
        shield: robots behind ParallelCBFShield.
        episodes: number of episodes, seeded seed, seed + 1, ...
        max_cycles: episode length in policy steps.
        env_kwargs: keyword arguments of ``cooperative_transport_v0.parallel_env``.
        deterministic: the human's deterministic action.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise InputError(f"episodes must be a positive integer, got {episodes!r}")
    from shields import ParallelCBFShield

    team = robot_policy if robot_policy is not None else PaperController()
    human = None if human_model is None else load_human(human_model)
    start = {} if human is None else {"human_schedule": LEARNED_HUMAN_START}
    kwargs = {**ENV_DEFAULTS, **start, **(env_kwargs or {})}
    penv = ct.parallel_env(
        human="scripted" if human is None else "agent", max_cycles=max_cycles, **kwargs
    )
    if shield:
        penv = ParallelCBFShield(penv)
    f_min_all, fields, returns = [], [], []
    totals = {"violations": 0, "robot_caused": 0, "contacts": 0, "fallbacks": 0}
    min_distance = np.inf
    for episode in range(episodes):
        obs, _ = penv.reset(seed=seed + episode)
        episode_min, episode_return = np.inf, 0.0
        while penv.agents:
            actions = penv.unwrapped.split_team_action(
                team.predict(obs[ct.SCALER], deterministic=True)[0]
            )
            if human is not None:
                actions[ct.HUMAN] = human.predict(obs[ct.HUMAN], deterministic=deterministic)[0]
            obs, rewards, _, _, infos = penv.step(actions)
            info = infos[ct.SCALER]
            episode_min = min(episode_min, info["safety_margin_min"] + info["safety_field_min"])
            fields.append(info["safety_field"])
            totals["violations"] += info["violation_ticks"]
            totals["robot_caused"] += info["robot_caused_violation_ticks"]
            totals["contacts"] += int(info["contact"])
            min_distance = min(min_distance, info["min_distance"])
            if shield:
                totals["fallbacks"] += info["shield"]["status_counts"]["fallback"]
            episode_return += rewards.get(ct.HUMAN, 0.0)
        f_min_all.append(float(episode_min))
        returns.append(episode_return)
    penv.close()
    return HumanEvaluation(
        human="scripted" if human_model is None else f"learned:{human_model}",
        shield=bool(shield), episodes=episodes,
        field_min=float(min(f_min_all)), field_mean=float(np.mean(fields)),
        violation_ticks=totals["violations"], robot_caused_violation_ticks=totals["robot_caused"],
        contact_steps=totals["contacts"], min_distance=float(min_distance),
        human_return=None if human is None else float(np.mean(returns)),
        shield_fallbacks=totals["fallbacks"], per_episode_field_min=f_min_all,
    )
