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

The model's pieces (algorithms, defaults, the observation scaling inside the
policy) are in :mod:`agents.sb3_model`; :func:`load_policy`
(:mod:`agents.saved_policy`, also importable from here) turns a saved run back
into an object with SB3's ``predict`` on raw env observations.

Example::

    from agents import train
    result = train(algo="ppo", shield=True, timesteps=50_000, out_dir="runs/ppo",
                   env_kwargs=TRAIN_ENV_KWARGS)
    print(result.model_path, result.robot_caused_violation_ticks)
"""

from __future__ import annotations

import importlib.util
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
)
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from agents.errors import InputError, check_int
from agents.residual import (
    BASE_POLICIES,
    ResidualAction,
    write_residual_file,
)
from agents.saved_policy import (  # noqa: F401  (load_policy: part of this module's API)
    MODEL_FILE,
    VECNORMALIZE_FILE,
    TrainedPolicy,
    load_policy,
)
from agents.sb3_model import (  # noqa: F401  (re-exported: saved models name agents.train's)
    ALGO_DEFAULTS,
    ALGORITHMS,
    LOG_STD_INIT,
    OBS_CLIP,
    OBS_SCALE_SLICES,
    PPO_DEFAULTS,
    SAC_DEFAULTS,
    TRANSPORT_OBS_SHAPE,
    ScaledObservation,
    build_model,
    start_at_nominal,
    transport_obs_scale,
)
from agents.training_safety import DEFAULT_LOG_FREQ, SAFETY_CSV, SafetyCallback

DEFAULT_ENV_ID = "hri_envs/CooperativeTransport-v0"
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
        violation_ticks, robot_caused_violation_ticks, unavoidable_violation_ticks:
            control ticks with F < F_min during training: all, robot-caused, and the
            robot-caused ones a braking oracle has too (DESIGN.md 5).
        moving_contact_ticks: contact ticks with some joint faster than 0.01.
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
    unavoidable_violation_ticks: int
    moving_contact_ticks: int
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
    check_int("timesteps", timesteps, 1)
    n = check_int("n_envs", n_envs, 1)
    if n > max_envs():
        raise InputError(
            f"n_envs={n} is more than {max_envs()} ({MAX_ENVS_PER_CPU} per CPU core "
            f"on this machine's {os.cpu_count()})"
        )
    check_int("eval_freq", eval_freq, 0)
    check_int("checkpoint_freq", checkpoint_freq, 0)
    import hri_envs  # noqa: F401

    if env_id not in gym.registry:
        raise InputError(f"unknown env id {env_id!r}")
    return name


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
    torch_threads: int | None = 1,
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
        torch_threads: ``torch.set_num_threads`` for the run, restored after it
            (None: leave torch's own). One thread by default: the small MLP gains
            nothing from more, and more fight the env processes for the cores (two
            envs on two cores: 106 -> 146 steps/s with one thread, README
            "Performance").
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
    check_int("n_eval_episodes", n_eval_episodes, 1)
    out = Path(out_dir)
    try:
        (out / "monitor").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create out_dir {str(out)!r}: {exc.strerror}") from exc
    threads = None if torch_threads is None else check_int("torch_threads", torch_threads, 1)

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
    threads_before = None
    if threads is not None:
        import torch

        threads_before = torch.get_num_threads()
        torch.set_num_threads(threads)
    try:
        model = build_model(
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
        if threads_before is not None:
            import torch

            torch.set_num_threads(threads_before)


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
        unavoidable_violation_ticks=tally.unavoidable_violation_ticks,
        moving_contact_ticks=tally.moving_contact_ticks,
        intervention_steps=tally.intervention_steps, mean_correction=tally.mean_correction,
        eval_mean_reward=eval_reward if math.isfinite(eval_reward) else math.nan,
    )
