"""Multi-agent PPO on Ray RLlib (new API stack), behind the shield in every env runner.

:func:`train_rllib` trains, on one machine or a Ray cluster, the policies of
``cooperative_transport_v0`` behind :class:`shields.ParallelCBFShield`: ``robot``
(shared by ``robot_0..2``), ``scaler`` and, with ``human="agent"``, an adversarial
``human`` learning at the same time (self-play: the human learns to provoke the
robots, the robots learn behind the shield). The env runners build their env from
the name :data:`agents.rllib_env.ENV_NAME` (:func:`agents.rllib_env.make_rllib_env`);
:class:`SafetyMetrics` counts every step's safety ``info`` in the runners through
RLlib's metrics logger, and the driver adds the runners' per-iteration sums to one
:class:`agents.safety_tally.SafetyTally`. What it writes in ``out_dir``::

    checkpoint/             the Algorithm checkpoint (latest; ``Algorithm.from_checkpoint``,
                            the modules under checkpoint/learner_group/learner/rl_module/)
    run.json                the env settings and policies (read by agents.rllib_policy)
    training_safety.csv     one row of cumulative counts per iteration (SB3's columns,
                            agents.safety_tally.COLUMNS), then the iteration's number,
                            env steps/s, and CPU seconds of the runners and the driver

Example::

    from agents.rllib_train import train_rllib
    result = train_rllib(20_000, "runs/rllib", human="agent", num_env_runners=4)
    print(result.checkpoint_dir, result.tally.robot_caused_violation_ticks)

Ray is the ``rllib`` extra (``pip install 'hri-envs[rllib]'``); import this module
only once :func:`require_rllib` passed.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ray.rllib.callbacks.callbacks import RLlibCallback

from agents.errors import InputError, check_int
from agents.rllib_env import (  # noqa: F401  (require_rllib: part of this module's API)
    CHECKPOINT_DIR,
    ENV_NAME,
    HUMAN_POLICY,
    ROBOT_POLICY,
    RUN_FILE,
    SCALER_POLICY,
    EnvSettings,
    make_rllib_env,
    policy_mapping_fn,
    require_rllib,
)
from agents.safety_tally import COLUMNS, COUNT_KEYS, SAFETY_CSV, SafetyTally, step_counts

METRICS_KEY = "hri_safety"  # the runners' safety metrics: result["env_runners"][METRICS_KEY]
EPISODE_RETURNS, EPISODE_PROGRESS = "episode_team_return", "episode_task_progress"
RUNNER_CPU = "runner_cpu_s"  # CPU seconds the runners spent (stepping, acting, syncing)
# per iteration: wall-clock rate, runners' CPU (all together), the driver's (its learner)
CSV_COLUMNS: tuple[str, ...] = (*COLUMNS, "iteration", "env_steps_per_s", RUNNER_CPU,
                                "driver_cpu_s")
DEFAULT_TRAIN_BATCH = 2000  # env steps per iteration (all runners together)
DEFAULT_MINIBATCH = 256
DEFAULT_EPOCHS = 10
DEFAULT_CHECKPOINT_EVERY = 10  # iterations
MODEL_HIDDEN = [64, 64]
CONNECT_TIMEOUT_S = 5.0  # --address HOST:PORT must accept a TCP connection within this
RUNNER_ENV_VARS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class SafetyMetrics(RLlibCallback):
    """Count each env step's safety ``info`` in the env runner that stepped it.

    Every step adds :func:`agents.safety_tally.step_counts` of the scaler's info (all
    agents' infos carry the same safety keys) under ``METRICS_KEY`` with
    ``reduce="sum"``: RLlib sums them over the iteration and over the runners. Each
    finished episode logs its team return and final task progress as an item series.
    The runner's CPU time between steps is summed too: unlike wall time it does not
    depend on what else shares the cores, so it prices an env step for scaling out.
    """

    _cpu: float | None = None  # this runner's process_time() at its previous step

    def on_episode_step(self, *, episode, metrics_logger=None, **kwargs) -> None:
        info = _scaler_info(episode)
        if info is None or metrics_logger is None:
            return
        now = time.process_time()
        if self._cpu is not None:
            metrics_logger.log_value((METRICS_KEY, RUNNER_CPU), now - self._cpu, reduce="sum")
        self._cpu = now
        for key, value in step_counts(info).items():
            metrics_logger.log_value((METRICS_KEY, key), value, reduce="sum")
        end = info.get("episode")
        if end is not None:
            metrics_logger.log_value((METRICS_KEY, EPISODE_RETURNS), float(end["r"]),
                                     reduce="item_series")
            metrics_logger.log_value((METRICS_KEY, EPISODE_PROGRESS),
                                     float(info.get("task_progress", math.nan)),
                                     reduce="item_series")


def _scaler_info(episode) -> dict[str, Any] | None:
    infos = episode.get_infos(-1)
    for agent, info in infos.items():
        if str(agent).startswith(SCALER_POLICY) and info:
            return info
    return next((info for info in infos.values() if info), None)


# ---------------------------------------------------------------------------- results
@dataclass(frozen=True)
class RLlibTrainResult:
    """What :func:`train_rllib` wrote and measured.

    Attributes:
        checkpoint_dir: the latest Algorithm checkpoint.
        safety_csv_path: ``training_safety.csv``.
        run_file: ``run.json``.
        timesteps: env steps sampled (all runners).
        iterations: training iterations.
        wall_time_s: wall time of the iterations (Ray start-up and building excluded).
        env_steps_per_s: timesteps / wall_time_s.
        tally: the cumulative safety counts (all runners).
        policies: the trained module ids.
        resources: the Ray cluster's resources when training started.
    """

    checkpoint_dir: Path
    safety_csv_path: Path
    run_file: Path
    timesteps: int
    iterations: int
    wall_time_s: float
    env_steps_per_s: float
    tally: SafetyTally
    policies: tuple[str, ...]
    resources: dict[str, float]


def policy_ids(human: str) -> tuple[str, ...]:
    """The module ids trained for ``human`` ("scripted" or "agent")."""
    return (ROBOT_POLICY, SCALER_POLICY, *((HUMAN_POLICY,) if human == "agent" else ()))


def build_config(settings: EnvSettings, *, num_env_runners: int, envs_per_runner: int,
                 seed: int, train_batch_size: int, minibatch_size: int, num_epochs: int,
                 ppo_kwargs: Mapping[str, Any] | None = None):
    """The PPOConfig: multi-agent, new API stack, torch, one learner on the driver."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    policies = policy_ids(settings.human)
    return (
        PPOConfig()
        .framework("torch")
        .environment(ENV_NAME, env_config=settings.to_config(), disable_env_checking=True)
        .env_runners(
            num_env_runners=num_env_runners, num_envs_per_env_runner=envs_per_runner,
            rollout_fragment_length="auto", sample_timeout_s=None,
        )
        .learners(num_learners=0)
        .multi_agent(policies=set(policies), policy_mapping_fn=policy_mapping_fn,
                     policies_to_train=list(policies))
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={
            p: RLModuleSpec(model_config=DefaultModelConfig(fcnet_hiddens=MODEL_HIDDEN))
            for p in policies
        }))
        .training(train_batch_size_per_learner=train_batch_size,
                  minibatch_size=minibatch_size, num_epochs=num_epochs,
                  **dict(ppo_kwargs or {}))
        .callbacks(SafetyMetrics)
        .debugging(seed=seed, log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=20)
    )


def check_env(settings: EnvSettings) -> None:
    """Build and reset the env once in the driver: a bad setting fails here in one line
    (in an env runner RLlib reports it only as an IndexError)."""
    from agents.rllib_env import build_parallel_env
    from hri_envs.errors import HriEnvsError
    from shields.errors import ShieldError

    try:
        env = build_parallel_env(settings)
        env.reset(seed=0)
        env.close()
    except (HriEnvsError, ShieldError, TypeError, ValueError) as exc:
        raise InputError(f"cannot build the training env: {_one_line(exc)}") from exc


# ---------------------------------------------------------------------------- ray
def start_ray(address: str | None, num_cpus: int | None, *, quiet: bool = True) -> dict:
    """Join the cluster at ``address`` ("auto", "HOST:PORT", "ray://HOST:PORT"), or start
    a local one with ``num_cpus`` (default: the machine's); return its resources.

    Raises:
        InputError: the cluster cannot be reached.
    """
    import logging

    import ray

    kwargs: dict[str, Any] = {
        "runtime_env": {"env_vars": RUNNER_ENV_VARS},
        "logging_level": logging.ERROR if quiet else logging.INFO,
        "log_to_driver": not quiet,
        "ignore_reinit_error": True,
    }
    if address is None:
        kwargs.update(num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False)
    else:
        check_reachable(address)
        kwargs["address"] = address
    if quiet:
        os.environ.setdefault("RAY_BACKEND_LOG_LEVEL", "fatal")  # C++ core notes on stderr
    if quiet:
        logging.getLogger("ray.rllib").setLevel(logging.ERROR)
    try:
        ray.init(**kwargs)
    except (ConnectionError, TimeoutError, ValueError, RuntimeError) as exc:
        where = address if address is not None else "a local Ray instance"
        raise InputError(f"cannot reach Ray at {where}: {_one_line(exc)}") from None
    return {k: float(v) for k, v in ray.cluster_resources().items()}


def check_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """InputError unless a TCP connection to a ``HOST:PORT`` address (also ``ray://``)
    opens within ``timeout_s`` ("auto" and other forms are left to ``ray.init``, which
    fails at once when it finds no cluster, but retries an unreachable address for
    minutes)."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        if address != "auto" and ":" in address:
            raise InputError(f"--address must be 'auto' or HOST:PORT, got {address!r}")
        return
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputError(f"cannot reach Ray at {address}: {reason} "
                         "(is `ray start --head` running there?)") from None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300] or type(exc).__name__


def _check_resources(resources: Mapping[str, float], num_env_runners: int) -> None:
    cpus = resources.get("CPU", 0.0)
    if num_env_runners > cpus:
        raise InputError(
            f"{num_env_runners} env runners need {num_env_runners} CPUs, the Ray cluster has "
            f"{cpus:g}: use --num-env-runners <= {int(cpus)} (or add nodes)"
        )


# ---------------------------------------------------------------------------- train
def train_rllib(
    timesteps: int,
    out_dir: str | os.PathLike[str],
    *,
    human: str = "scripted",
    shield: bool = True,
    residual: str | None = "paper",
    scale_obs: bool = True,
    num_env_runners: int = 2,
    envs_per_runner: int = 1,
    seed: int = 0,
    address: str | None = None,
    num_cpus: int | None = None,
    train_batch_size: int | None = None,
    minibatch_size: int = DEFAULT_MINIBATCH,
    num_epochs: int = DEFAULT_EPOCHS,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    env_kwargs: Mapping[str, Any] | None = None,
    ppo_kwargs: Mapping[str, Any] | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    shutdown: bool = True,
) -> RLlibTrainResult:
    """Train the team's (and the learned human's) policies with RLlib's multi-agent PPO.

    Args:
        timesteps: env steps to sample in all (>= 1); training stops at the first
            iteration that reaches it (an iteration samples ``train_batch_size``).
        out_dir: the run's directory (created); see the module docstring.
        human: "scripted" or "agent" (self-play against a learned adversarial human).
        shield: the shield in every env (False: the unfiltered robots, for comparison).
        residual: the team's actions are added to this base policy's ("paper"), or None.
        scale_obs: fixed observation scales for the team (agents.obs_scaling).
        num_env_runners: Ray actors sampling the env (>= 1; 1 CPU each).
        envs_per_runner: envs each runner steps (vectorised in the runner).
        seed: seeds RLlib (the modules, the runners' envs: worker- and env-indexed).
        address: a Ray cluster to join ("auto", "HOST:PORT"); None starts a local Ray.
        num_cpus: CPUs of the local Ray (default: ``os.cpu_count()``); ignored with address.
        train_batch_size: env steps per iteration (default: min(2000, timesteps), at
            least one per env).
        minibatch_size, num_epochs: PPO's SGD (the minibatch is capped by the batch).
        checkpoint_every: iterations between checkpoints (also one after the last).
        env_kwargs: ``cooperative_transport_v0.parallel_env`` keyword arguments over
            :data:`agents.rllib_env.RLLIB_ENV_KWARGS`.
        ppo_kwargs: further ``PPOConfig.training`` arguments (``lr``, ``gamma``, ...).
        progress: called with each iteration's csv row (dict).
        shutdown: ``ray.shutdown()`` at the end (keep False to train again in-process).

    Raises:
        InputError: bad arguments, an unreachable cluster, fewer CPUs than runners.
    """
    timesteps = check_int("timesteps", timesteps, 1)
    num_env_runners = check_int("num_env_runners", num_env_runners, 1)
    envs_per_runner = check_int("envs_per_runner", envs_per_runner, 1)
    seed = check_int("seed", seed, 0)
    checkpoint_every = check_int("checkpoint_every", checkpoint_every, 1)
    num_epochs = check_int("num_epochs", num_epochs, 1)
    minibatch_size = check_int("minibatch_size", minibatch_size, 1)
    if num_cpus is not None:
        num_cpus = check_int("num_cpus", num_cpus, 1)
    n_envs = num_env_runners * envs_per_runner
    if train_batch_size is None:
        train_batch_size = min(DEFAULT_TRAIN_BATCH, timesteps)
    train_batch_size = max(check_int("train_batch_size", train_batch_size, 1), n_envs)
    train_batch_size = -(-train_batch_size // n_envs) * n_envs  # whole fragments per env
    settings = EnvSettings(human=human, shield=bool(shield), residual=residual,
                           scale_obs=bool(scale_obs), env_kwargs=dict(env_kwargs or {}))
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create out_dir {str(out)!r}: {exc.strerror}") from exc

    if address is not None:  # first: an unreachable cluster fails in a second, not after the env
        check_reachable(address)
    check_env(settings)
    import ray
    from ray.tune.registry import register_env

    resources = start_ray(address, num_cpus)
    try:
        _check_resources(resources, num_env_runners)
        register_env(ENV_NAME, make_rllib_env)
        config = build_config(
            settings, num_env_runners=num_env_runners, envs_per_runner=envs_per_runner,
            seed=seed, train_batch_size=train_batch_size,
            minibatch_size=min(minibatch_size, train_batch_size), num_epochs=num_epochs,
            ppo_kwargs=ppo_kwargs,
        )
        run_file = _write_run_file(out, settings, config, resources, seed)
        algo = config.build_algo()
        try:
            return _train_loop(algo, out, timesteps, checkpoint_every, progress, settings,
                               run_file, resources)
        finally:
            algo.stop()
    finally:
        if shutdown:
            ray.shutdown()


def _write_run_file(out: Path, settings: EnvSettings, config, resources, seed: int) -> Path:
    import ray

    run = {
        "engine": "rllib", "ray_version": ray.__version__, "env_name": ENV_NAME,
        "env": settings.to_config(), "parallel_env_kwargs": settings.parallel_kwargs(),
        "policies": list(policy_ids(settings.human)),
        "seed": seed, "num_env_runners": config.num_env_runners,
        "envs_per_runner": config.num_envs_per_env_runner,
        "train_batch_size": config.train_batch_size_per_learner,
        "minibatch_size": config.minibatch_size, "num_epochs": config.num_epochs,
        "model_hidden": MODEL_HIDDEN, "cluster_resources": dict(resources),
        "checkpoint": CHECKPOINT_DIR,
    }
    path = out / RUN_FILE
    path.write_text(json.dumps(run, indent=2) + "\n")
    return path


def _train_loop(algo, out: Path, timesteps: int, checkpoint_every: int,
                progress: Callable[[dict[str, Any]], None] | None, settings: EnvSettings,
                run_file: Path, resources: dict[str, float]) -> RLlibTrainResult:
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

    tally = SafetyTally()
    csv_path = out / SAFETY_CSV
    with csv_path.open("w", newline="") as fh:
        csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS)).writeheader()
    checkpoint = out / CHECKPOINT_DIR
    sampled, iteration, wall = 0, 0, 0.0
    saved_at = -1
    while sampled < timesteps:
        start, cpu = time.perf_counter(), time.process_time()
        result = algo.train()  # the learner updates in this process (num_learners=0)
        elapsed, driver_cpu = time.perf_counter() - start, time.process_time() - cpu
        wall += elapsed
        iteration += 1
        runners = result.get(ENV_RUNNER_RESULTS, {})
        before = sampled
        sampled = int(runners.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, sampled))
        fold_iteration(tally, runners.get(METRICS_KEY, {}))
        row = {**tally.row(sampled), "iteration": iteration,
               "env_steps_per_s": (sampled - before) / elapsed if elapsed > 0 else math.nan,
               RUNNER_CPU: float(runners.get(METRICS_KEY, {}).get(RUNNER_CPU, math.nan)),
               "driver_cpu_s": driver_cpu}
        with csv_path.open("a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS)).writerow(row)
        if progress is not None:
            progress(row)
        if iteration % checkpoint_every == 0 or sampled >= timesteps:
            algo.save_to_path(str(checkpoint.resolve()))
            saved_at = iteration
    assert saved_at == iteration
    return RLlibTrainResult(
        checkpoint_dir=checkpoint, safety_csv_path=csv_path, run_file=run_file,
        timesteps=sampled, iterations=iteration, wall_time_s=wall,
        env_steps_per_s=sampled / wall if wall > 0 else math.nan, tally=tally,
        policies=policy_ids(settings.human), resources=resources,
    )


def fold_iteration(tally: SafetyTally, metrics: Mapping[str, Any]) -> None:
    """Add one iteration's runner sums (``result["env_runners"][METRICS_KEY]``) to ``tally``."""
    tally.add_counts({k: float(metrics[k]) for k in COUNT_KEYS if k in metrics})
    returns = _as_list(metrics.get(EPISODE_RETURNS))
    progress = _as_list(metrics.get(EPISODE_PROGRESS))
    if len(progress) != len(returns):
        progress = [math.nan] * len(returns)
    for r, p in zip(returns, progress):
        tally.add_episode(r, p)


def _as_list(value: Any) -> list[float]:
    if value is None:
        return []
    if isinstance(value, int | float):
        return [float(value)]
    return [float(v) for v in value]
