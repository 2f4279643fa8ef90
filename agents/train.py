"""Train stable-baselines3 agents on ``CooperativeTransport-v0``, behind the shield or not.

:func:`train` builds vectorised envs (``DummyVecEnv`` for one env,
``SubprocVecEnv`` for more), each ``gym.make`` -> :class:`shields.CBFShield`
-> ``Monitor`` through the picklable :class:`EnvFactory`, so the shield's QP
runs inside every env on every control tick. Optionally the envs are wrapped
in ``VecNormalize``. It trains PPO or SAC on the CPU with an ``EvalCallback``
on a separate env, a ``CheckpointCallback``, the
:class:`~agents.training_safety.SafetyCallback` (``training_safety.csv``) and
a progress bar, and logs through SB3's logger (TensorBoard if installed, csv
always). What it writes in ``out_dir``::

    model.zip               the final model (``PPO.load`` / ``SAC.load``)
    vecnormalize.pkl        the observation/return statistics (when normalize=True)
    training_safety.csv     violations, shield interventions, returns vs timesteps
    monitor/                one Monitor csv per training env
    eval/, best/            EvalCallback's evaluations.npz and best_model.zip
    checkpoints/            CheckpointCallback's models
    logs/                   SB3 logger output (progress.csv, TensorBoard events)

:func:`load_policy` turns a saved run back into an object with SB3's
``predict`` that takes raw env observations (it applies the saved
normalisation), for :mod:`agents.rollout` and the comparison.

Example::

    from agents import train
    result = train(algo="ppo", shield=True, timesteps=50_000, out_dir="runs/ppo",
                   env_kwargs=TRAIN_ENV_KWARGS)
    print(result.model_path, result.robot_caused_violation_ticks)
"""

from __future__ import annotations

import importlib.util
import math
import numbers
import os
import pickle
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
)
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from agents.errors import InputError
from agents.residual import (
    BASE_POLICIES,
    ResidualAction,
    make_base_policy,
    read_residual_base,
    residual_sum,
    write_residual_file,
)
from agents.training_safety import DEFAULT_LOG_FREQ, SAFETY_CSV, SafetyCallback

DEFAULT_ENV_ID = "hri_envs/CooperativeTransport-v0"
ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}
MAX_ENVS_PER_CPU = 4  # n_envs above os.cpu_count() * this is refused
EVAL_SEED_OFFSET = 10_000  # the evaluation env's seed is seed + this
DEFAULT_EVAL_EPISODES = 3
MONITOR_INFO_KEYS = ("task_progress",)  # copied into the Monitor csv at each episode end

# Short episodes at the default rates: 20 s of simulated time, 200 policy steps.
# The first transport passes the human of the default schedule at BS1 at
# t ~ 9-18 s, so every episode contains the encounter the shield exists for.
# The episode goes on through a contact (penalised every step by the env's contact
# term), so a policy that touches the human still meets the rest of the episode.
TRAIN_ENV_KWARGS: dict[str, Any] = {
    "max_episode_time": 20.0, "policy_hz": 10.0, "terminate_on_contact": False,
}

# Fixed observation scales (divide) per slice of the CooperativeTransport-v0 layout
# (hri_envs.transport_env): everything of order 1 for the MLP, inside the policy, so
# a saved model runs on raw env observations with nothing but ``PPO.load``.
OBS_SCALE_SLICES: tuple[tuple[int, int, float], ...] = (
    (0, 18, 1.0),  # arm joints (rad)
    (18, 24, 1.0),  # platform x, y relative to the load centroid (m)
    (24, 48, 1.0),  # joint velocities
    (48, 50, 1.0),  # c / T, c_dot
    (50, 68, 50.0),  # tracking error (mm, mrad)
    (68, 113, 3.0),  # human points relative to the load centroid (m)
    (113, 115, 1.0),  # human pelvis velocity (m/s)
    (115, 119, 3.0),  # safety margin and per-robot field ratios (clipped to <= 10)
)
OBS_CLIP = 10.0  # scaled observations are clipped to +-OBS_CLIP

# PPO's initial Gaussian has std exp(LOG_STD_INIT) around a near-zero mean. A zero
# action holds c_dot = 1 (the nominal plan) and delta_u = 0, so a small initial
# std starts exploration near the paper's controller instead of a c_dot random walk.
LOG_STD_INIT = -1.5
PPO_DEFAULTS: dict[str, Any] = {
    "n_steps": 512,
    "batch_size": 128,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "policy_kwargs": {"net_arch": [64, 64], "log_std_init": LOG_STD_INIT},
}
SAC_DEFAULTS: dict[str, Any] = {
    "buffer_size": 100_000,
    "learning_starts": 1_000,
    "batch_size": 256,
    "train_freq": 1,
    "gradient_steps": 1,
    "policy_kwargs": {"net_arch": [256, 256]},
}
ALGO_DEFAULTS: dict[str, dict[str, Any]] = {"ppo": PPO_DEFAULTS, "sac": SAC_DEFAULTS}
TRANSPORT_OBS_SHAPE = (OBS_SCALE_SLICES[-1][1],)
MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.pkl"


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` wrote and measured.

    Attributes:
        algo, env_id, shielded, seed, n_envs: the run's configuration.
        timesteps: env steps actually taken (all envs, a multiple of the rollout size).
        model_path: the final model, loadable with ``PPO.load`` / ``SAC.load``.
        vecnormalize_path: the VecNormalize statistics, or None without normalisation.
        safety_csv_path: ``training_safety.csv``.
        out_dir: the run's directory.
        wall_time_s: training wall time.
        episodes: training episodes finished.
        mean_return: mean return of all training episodes (NaN without any).
        recent_return: mean return of the last training episodes (NaN without any).
        violation_ticks, robot_caused_violation_ticks: control ticks with F < F_min
            during training, all and robot-caused.
        intervention_steps: training steps on which the shield changed the action.
        mean_correction: mean per-step shield correction (NaN without the shield).
        eval_mean_reward: the last EvalCallback mean return (NaN if it never ran).
    """

    algo: str
    env_id: str
    shielded: bool
    seed: int
    n_envs: int
    timesteps: int
    model_path: Path
    vecnormalize_path: Path | None
    safety_csv_path: Path
    out_dir: Path
    wall_time_s: float
    episodes: int
    mean_return: float
    recent_return: float
    violation_ticks: int
    robot_caused_violation_ticks: int
    intervention_steps: int
    mean_correction: float
    eval_mean_reward: float


@dataclass(frozen=True)
class EnvFactory:
    """A picklable ``() -> gym.Env``: ``gym.make`` -> optional CBFShield -> Monitor.

    Attributes:
        env_id: a registered Gymnasium id (``hri_envs`` ids are registered on import).
        shield: wrap in :class:`shields.CBFShield` (inside the Monitor, so the
            Monitor's returns are those of the filtered actions).
        env_kwargs: keyword arguments of ``gym.make``.
        shield_kwargs: keyword overrides of :class:`shields.cbf.CBFParams`.
        monitor_path: the Monitor csv prefix, or None for no file.
        monitor_keys: ``info`` keys the Monitor copies at each episode end.
        residual: a base policy name (``"paper"``): the agent's action is added to
            that policy's (:class:`agents.residual.ResidualAction`, outside the
            shield, so the shield filters the sum); None: the agent's action as is.
    """

    env_id: str = DEFAULT_ENV_ID
    shield: bool = True
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    shield_kwargs: dict[str, Any] = field(default_factory=dict)
    monitor_path: str | None = None
    monitor_keys: tuple[str, ...] = MONITOR_INFO_KEYS
    residual: str | None = None

    def __call__(self) -> gym.Env:
        import hri_envs  # noqa: F401  (registers the ids in a fresh subprocess)
        from shields import CBFShield

        env = gym.make(self.env_id, **self.env_kwargs)
        if self.shield:
            env = CBFShield(env, **self.shield_kwargs)
        if self.residual is not None:
            env = ResidualAction(env, self.residual)
        return Monitor(env, filename=self.monitor_path, info_keywords=self.monitor_keys)


# ---------------------------------------------------------------------------- validation
def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise InputError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def max_envs() -> int:
    """The largest ``n_envs`` accepted: ``os.cpu_count() * MAX_ENVS_PER_CPU``."""
    return (os.cpu_count() or 1) * MAX_ENVS_PER_CPU


def check_train_args(algo: str, timesteps: Any, n_envs: Any, eval_freq: Any,
                     checkpoint_freq: Any, env_id: str) -> str:
    """Validate :func:`train`'s arguments; return the algorithm's lower-case name.

    Raises:
        InputError (a ValueError): with a one-line message.
    """
    name = str(algo).lower()
    if name not in ALGORITHMS:
        raise InputError(f"unknown algorithm {algo!r}; choose one of: {', '.join(ALGORITHMS)}")
    _check_int("timesteps", timesteps, 1)
    n = _check_int("n_envs", n_envs, 1)
    if n > max_envs():
        raise InputError(
            f"n_envs={n} is more than {max_envs()} ({MAX_ENVS_PER_CPU} per CPU core "
            f"on this machine's {os.cpu_count()})"
        )
    _check_int("eval_freq", eval_freq, 0)
    _check_int("checkpoint_freq", checkpoint_freq, 0)
    import hri_envs  # noqa: F401

    if env_id not in gym.registry:
        raise InputError(f"unknown env id {env_id!r}")
    return name


# ---------------------------------------------------------------------------- policy
def transport_obs_scale() -> tuple[float, ...]:
    """The per-entry divisors of :data:`OBS_SCALE_SLICES` as one tuple (length 119)."""
    scale = np.ones(TRANSPORT_OBS_SHAPE[0])
    for start, stop, value in OBS_SCALE_SLICES:
        scale[start:stop] = value
    return tuple(float(v) for v in scale)


class ScaledObservation(BaseFeaturesExtractor):
    """Features = clip(obs / scale, -clip, +clip): fixed scaling inside the policy.

    Unlike ``VecNormalize``'s running statistics, the scaling is part of the
    saved model, so ``PPO.load(path).predict(raw_obs)`` is the trained policy.

    Args:
        observation_space: a flat Box.
        scale: one positive divisor per observation entry.
        clip: bound of the scaled features.
    """

    def __init__(self, observation_space: gym.spaces.Box, scale: tuple[float, ...],
                 clip: float = OBS_CLIP) -> None:
        n = int(np.prod(observation_space.shape))
        super().__init__(observation_space, features_dim=n)
        divisors = np.asarray(scale, dtype=np.float32)
        if divisors.shape != (n,) or not np.all(divisors > 0):
            raise ValueError(f"scale must hold {n} positive numbers, got shape {divisors.shape}")
        self.register_buffer("inv_scale", th.as_tensor(1.0 / divisors))
        self.clip = float(clip)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        scaled = th.flatten(observations, start_dim=1) * self.inv_scale
        return th.clamp(scaled, -self.clip, self.clip)


# ---------------------------------------------------------------------------- building
def make_vec_env(factories: list[EnvFactory], seed: int) -> VecEnv:
    """DummyVecEnv for one factory, SubprocVecEnv for several; env i seeded ``seed + i``."""
    vec: VecEnv = DummyVecEnv(factories) if len(factories) == 1 else SubprocVecEnv(factories)
    vec.seed(seed)
    return vec


def _logger_formats(verbose: int) -> list[str]:
    formats = ["csv"]
    if verbose > 0:
        formats.insert(0, "stdout")
    if importlib.util.find_spec("tensorboard") is not None:
        formats.append("tensorboard")
    return formats


def _sb3_progress_bar_available() -> bool:
    return all(importlib.util.find_spec(m) is not None for m in ("tqdm", "rich"))


class TqdmProgressCallback(BaseCallback):
    """A plain tqdm progress bar (SB3's own needs ``rich`` as well)."""

    def __init__(self) -> None:
        super().__init__()
        self._bar = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        total = self.locals["total_timesteps"] - self.model.num_timesteps
        self._bar = tqdm(total=total, unit="step")

    def _on_step(self) -> bool:
        self._bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self._bar.refresh()
        self._bar.close()


def start_at_nominal(model: BaseAlgorithm) -> None:
    """Zero the actor's output layer: the initial mean action is 0 exactly.

    With a residual agent (the default) the zero action is the base policy, the
    paper's controller; without, in ``CooperativeTransport-v0`` it holds c_dot at
    its initial 1 and adds no delta_u: the nominal plan. Exploration then starts
    around it instead of around a random bias (the default init gives a mean
    c_ddot of a few tenths of a s/s^2, a drift of c_dot by several units over an
    episode).
    """
    policy = model.policy
    head = policy.action_net if hasattr(policy, "action_net") else policy.actor.mu
    with th.no_grad():
        head.weight.zero_()
        head.bias.zero_()


def _build_model(name: str, env: VecEnv, seed: int, algo_kwargs: Mapping[str, Any] | None,
                 scale_obs: bool, nominal_init: bool, verbose: int) -> BaseAlgorithm:
    kwargs = {**ALGO_DEFAULTS[name], **dict(algo_kwargs or {})}
    policy_kwargs = dict(kwargs.get("policy_kwargs") or {})
    if scale_obs and env.observation_space.shape == TRANSPORT_OBS_SHAPE:
        policy_kwargs.setdefault("features_extractor_class", ScaledObservation)
        policy_kwargs.setdefault("features_extractor_kwargs", {"scale": transport_obs_scale()})
    kwargs["policy_kwargs"] = policy_kwargs
    if name == "ppo":
        # a rollout of n_steps * n_envs samples must hold at least one minibatch
        kwargs["batch_size"] = min(kwargs["batch_size"], kwargs["n_steps"] * env.num_envs)
    model = ALGORITHMS[name]("MlpPolicy", env, seed=seed, device="cpu", verbose=verbose, **kwargs)
    if nominal_init:
        start_at_nominal(model)
    return model


def _callbacks(out: Path, eval_env: VecEnv | None, *, n_envs: int, eval_freq: int,
               n_eval_episodes: int, checkpoint_freq: int, safety_log_freq: int,
               normalize: bool, progress_bar: bool) -> tuple[list[BaseCallback], bool]:
    """The callback list, and whether SB3's own progress bar should be requested."""
    callbacks: list[BaseCallback] = [SafetyCallback(out / SAFETY_CSV, log_freq=safety_log_freq)]
    if eval_env is not None:
        callbacks.append(EvalCallback(
            eval_env, n_eval_episodes=n_eval_episodes, eval_freq=max(eval_freq // n_envs, 1),
            log_path=str(out / "eval"), best_model_save_path=str(out / "best"),
            deterministic=True, verbose=0,
        ))
    if checkpoint_freq > 0:
        callbacks.append(CheckpointCallback(
            save_freq=max(checkpoint_freq // n_envs, 1), save_path=str(out / "checkpoints"),
            name_prefix="model", save_vecnormalize=normalize,
        ))
    sb3_bar = progress_bar and _sb3_progress_bar_available()
    if progress_bar and not sb3_bar:
        callbacks.append(TqdmProgressCallback())
    return callbacks, sb3_bar


# ---------------------------------------------------------------------------- train
def train(
    env_id: str = DEFAULT_ENV_ID,
    algo: str = "ppo",
    *,
    shield: bool = True,
    timesteps: int,
    seed: int = 0,
    n_envs: int = 1,
    out_dir: str | os.PathLike[str],
    env_kwargs: Mapping[str, Any] | None = None,
    shield_kwargs: Mapping[str, Any] | None = None,
    algo_kwargs: Mapping[str, Any] | None = None,
    residual: str | None = "paper",
    scale_obs: bool = True,
    nominal_init: bool = True,
    normalize_obs: bool = False,
    normalize_reward: bool = True,
    eval_freq: int = 10_000,
    n_eval_episodes: int = DEFAULT_EVAL_EPISODES,
    checkpoint_freq: int = 25_000,
    safety_log_freq: int = DEFAULT_LOG_FREQ,
    progress_bar: bool = True,
    torch_threads: int | None = None,
    verbose: int = 0,
) -> TrainResult:
    """Train a stable-baselines3 agent (CPU) with the shield inside every env.

    Args:
        env_id: a Gymnasium id providing the shield interface when ``shield``.
        algo: "ppo" or "sac" (case-insensitive).
        shield: wrap every env (training and evaluation) in :class:`shields.CBFShield`.
        timesteps: total env steps over all envs (> 0).
        seed: seeds the model and the envs (env i: ``seed + i``; evaluation:
            ``seed + EVAL_SEED_OFFSET``).
        n_envs: parallel training envs, 1 <= n_envs <= :func:`max_envs`;
            SubprocVecEnv above 1.
        out_dir: the run's directory (created); see the module docstring.
        env_kwargs: ``gym.make`` keyword arguments, e.g. :data:`TRAIN_ENV_KWARGS`.
        shield_kwargs: :class:`shields.cbf.CBFParams` overrides.
        algo_kwargs: overrides of :data:`PPO_DEFAULTS` / :data:`SAC_DEFAULTS`.
        residual: the base policy the agent corrects (``"paper"``, default: the
            agent starts as the paper's controller, see :mod:`agents.residual`), or
            None for actions used as they are. Recorded in ``residual.json``.
        scale_obs: put :class:`ScaledObservation` (fixed scales of the transport
            observation, :data:`OBS_SCALE_SLICES`) in the policy; ignored for
            other observation shapes.
        nominal_init: start from the zero mean action (:func:`start_at_nominal`).
        normalize_obs: normalise observations with ``VecNormalize`` running
            statistics (then the policy needs ``vecnormalize.pkl``: use :func:`load_policy`).
        normalize_reward: scale returns with ``VecNormalize`` during training
            (training only: the saved policy does not need it).
        eval_freq: env steps between evaluations (0: no EvalCallback).
        n_eval_episodes: episodes per evaluation.
        checkpoint_freq: env steps between checkpoints (0: none).
        safety_log_freq: steps between ``training_safety.csv`` rows for off-policy
            algorithms (PPO writes one per rollout).
        progress_bar: show a progress bar (SB3's if ``rich`` is installed, else tqdm).
        torch_threads: ``torch.set_num_threads`` for the run (None: leave it).
        verbose: SB3 verbosity; 0 keeps the logger off stdout.

    Returns:
        The :class:`TrainResult`.

    Raises:
        InputError (ValueError): unknown algorithm or env id, timesteps <= 0,
            n_envs < 1 or > :func:`max_envs`, negative frequencies, an unknown
            residual base policy.
    """
    name = check_train_args(algo, timesteps, n_envs, eval_freq, checkpoint_freq, env_id)
    if residual is not None and residual not in BASE_POLICIES:
        raise InputError(
            f"unknown residual base policy {residual!r}; choose one of: "
            f"{', '.join(BASE_POLICIES)} or None"
        )
    _check_int("n_eval_episodes", n_eval_episodes, 1)
    out = Path(out_dir)
    try:
        (out / "monitor").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create out_dir {str(out)!r}: {exc.strerror}") from exc
    if torch_threads is not None:
        import torch

        torch.set_num_threads(_check_int("torch_threads", torch_threads, 1))

    common = {"env_id": env_id, "shield": bool(shield), "env_kwargs": dict(env_kwargs or {}),
              "shield_kwargs": dict(shield_kwargs or {}), "residual": residual}
    eval_env = None
    if eval_freq > 0:
        eval_env = make_vec_env([EnvFactory(**common)], seed + EVAL_SEED_OFFSET)
    train_env = make_vec_env(
        [EnvFactory(**common, monitor_path=str(out / "monitor" / f"env{i}"))
         for i in range(n_envs)],
        seed,
    )
    normalize = normalize_obs or normalize_reward
    if normalize:
        train_env = VecNormalize(train_env, norm_obs=normalize_obs, norm_reward=normalize_reward)
        if eval_env is not None:
            eval_env = VecNormalize(eval_env, training=False, norm_obs=normalize_obs,
                                    norm_reward=False)
    try:
        model = _build_model(
            name, train_env, seed, algo_kwargs, scale_obs, nominal_init, verbose
        )
        model.set_logger(configure(str(out / "logs"), _logger_formats(verbose)))
        callbacks, sb3_bar = _callbacks(
            out, eval_env, n_envs=n_envs, eval_freq=eval_freq, n_eval_episodes=n_eval_episodes,
            checkpoint_freq=checkpoint_freq, safety_log_freq=safety_log_freq,
            normalize=normalize, progress_bar=progress_bar,
        )
        start = time.perf_counter()
        model.learn(total_timesteps=int(timesteps), callback=CallbackList(callbacks),
                    progress_bar=sb3_bar)
        wall = time.perf_counter() - start
        return _save(model, out, name, common, seed, n_envs, normalize, callbacks, wall)
    finally:
        train_env.close()
        if eval_env is not None:
            eval_env.close()


def _save(model: BaseAlgorithm, out: Path, name: str, common: dict[str, Any], seed: int,
          n_envs: int, normalize: bool, callbacks: list[BaseCallback],
          wall: float) -> TrainResult:
    model_path = out / MODEL_FILE
    model.save(model_path)
    if common["residual"] is not None:
        write_residual_file(out, common["residual"])
    vn_path = None
    if normalize:
        vn_path = out / VECNORMALIZE_FILE
        model.get_vec_normalize_env().save(str(vn_path))
    safety = next(c for c in callbacks if isinstance(c, SafetyCallback))
    evals = [c for c in callbacks if isinstance(c, EvalCallback)]
    eval_reward = float(evals[0].last_mean_reward) if evals else math.nan
    tally = safety.tally
    return TrainResult(
        algo=name, env_id=common["env_id"], shielded=common["shield"], seed=seed,
        n_envs=n_envs, timesteps=int(model.num_timesteps), model_path=model_path,
        vecnormalize_path=vn_path, safety_csv_path=safety.csv_path, out_dir=out,
        wall_time_s=wall, episodes=tally.episodes, mean_return=tally.mean_return,
        recent_return=tally.recent_return, violation_ticks=tally.violation_ticks,
        robot_caused_violation_ticks=tally.robot_caused_violation_ticks,
        intervention_steps=tally.intervention_steps, mean_correction=tally.mean_correction,
        eval_mean_reward=eval_reward if math.isfinite(eval_reward) else math.nan,
    )


# ---------------------------------------------------------------------------- load
class TrainedPolicy:
    """A saved SB3 model as a policy on raw env observations (SB3's ``predict``).

    Applies the saved ``VecNormalize`` observation statistics, if any, before
    the model, and adds the base policy's action (on the raw observation) for a
    residual model; the model itself stays reachable as ``.model``.
    """

    def __init__(self, model: BaseAlgorithm, obs_normalizer: VecNormalize | None = None,
                 residual_base: str | None = None) -> None:
        self.model = model
        self.obs_normalizer = obs_normalizer
        self.residual_base = residual_base
        self._base = None if residual_base is None else make_base_policy(residual_base)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        raw = np.asarray(observation, dtype=np.float32)
        obs = raw
        if self.obs_normalizer is not None:
            obs = self.obs_normalizer.normalize_obs(raw).astype(np.float32)
        action, state = self.model.predict(obs, state, episode_start, deterministic)
        if self._base is not None:
            space = self.model.action_space
            action = residual_sum(self._base.predict(raw)[0], action, space.low, space.high)
        return action, state


def load_policy(model_path: str | os.PathLike[str], algo: str = "ppo",
                vecnormalize_path: str | os.PathLike[str] | None = None) -> TrainedPolicy:
    """Load a model saved by :func:`train` (its normalisation, its residual base) as a policy.

    Args:
        model_path: ``model.zip`` (or a checkpoint / ``best_model.zip``).
        algo: "ppo" or "sac".
        vecnormalize_path: ``vecnormalize.pkl``; None looks for one beside the model
            and in its parent directory (for ``best/`` and ``checkpoints/``).

    Raises:
        InputError: unknown algorithm or a missing file.
    """
    name = str(algo).lower()
    if name not in ALGORITHMS:
        raise InputError(f"unknown algorithm {algo!r}; choose one of: {', '.join(ALGORITHMS)}")
    path = Path(model_path)
    if not path.is_file():
        raise InputError(f"no model file at {str(path)!r}")
    model = ALGORITHMS[name].load(path, device="cpu")
    if vecnormalize_path:
        vn_path = Path(vecnormalize_path)
    else:  # beside model.zip, or one level up for best/ and checkpoints/
        candidates = [d / VECNORMALIZE_FILE for d in (path.parent, path.parent.parent)]
        vn_path = next((c for c in candidates if c.is_file()), candidates[0])
    normalizer = None
    if vn_path.is_file():
        with vn_path.open("rb") as fh:
            normalizer = pickle.load(fh)  # VecNormalize without its venv: statistics only
    elif vecnormalize_path:
        raise InputError(f"no VecNormalize file at {str(vn_path)!r}")
    try:
        base = read_residual_base(path)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return TrainedPolicy(model, normalizer, residual_base=base)
