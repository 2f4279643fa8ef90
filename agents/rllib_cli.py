"""``hri train --engine rllib``: the command line of :mod:`agents.rllib_train`.

:func:`add_rllib_arguments` adds the engine's options to the ``train`` parser and
:func:`cmd_train_rllib` runs it; neither imports ray until the command runs, so the
``hri`` command starts (and ``--help`` works) without the ``rllib`` extra.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

ENGINES = ("sb3", "rllib")
DEFAULT_ENV_RUNNERS = 2
# option -> its default: given with --engine sb3 they are an error, not silently ignored
RLLIB_ONLY = {"address": None, "num_env_runners": None, "envs_per_runner": 1,
              "human": "scripted"}


def add_rllib_arguments(parser: argparse.ArgumentParser, positive_int) -> None:
    """The ``--engine rllib`` options of ``hri train``."""
    parser.add_argument("--engine", choices=ENGINES, default="sb3",
                        help="sb3: stable-baselines3 on this machine; rllib: multi-agent PPO "
                        "on Ray RLlib, a local Ray or a cluster (the rllib extra: pip install "
                        "'hri-envs[rllib]') (default: sb3)")
    group = parser.add_argument_group("--engine rllib")
    group.add_argument("--address", metavar="ADDR",
                       help="join this Ray cluster ('auto', HOST:PORT; see `ray start "
                       "--head`) (default: start a local Ray with this machine's CPUs)")
    group.add_argument("--num-env-runners", type=positive_int, metavar="N",
                       help=f"Ray actors sampling the env, 1 CPU each "
                       f"(default: {DEFAULT_ENV_RUNNERS})")
    group.add_argument("--envs-per-runner", type=positive_int, default=1, metavar="K",
                       help="envs each runner steps (default: 1)")
    group.add_argument("--human", choices=("scripted", "agent"), default="scripted",
                       help="scripted: the cell's human; agent: a learned adversarial human "
                       "trained at the same time (self-play) (default: scripted)")


def check_engine_options(args: argparse.Namespace) -> None:
    """InputError when an ``--engine rllib`` option is given to ``--engine sb3`` (and the
    reverse: ``--n-envs``, ``--algo sac``)."""
    from agents.errors import InputError

    if args.engine == "sb3":
        given = [k for k, default in RLLIB_ONLY.items() if getattr(args, k) != default]
        if given:
            flags = ", ".join("--" + k.replace("_", "-") for k in given)
            raise InputError(f"{flags} need(s) --engine rllib")
        return
    if args.algo != "ppo":
        raise InputError(f"--engine rllib trains PPO only, got --algo {args.algo}")
    if args.n_envs != 1:
        raise InputError("--n-envs is for --engine sb3; with rllib use --num-env-runners "
                         "and --envs-per-runner")


def _print_row(row: dict[str, Any]) -> None:
    ret = row["recent_return"]
    print(f"iteration {row['iteration']}: {row['timesteps']} env steps "
          f"({row['env_steps_per_s']:.1f}/s), {row['episodes']} episodes"
          f"{'' if math.isnan(ret) else f', recent team return {ret:.2f}'}, violation ticks "
          f"{row['violation_ticks']} (robot-caused {row['robot_caused_violation_ticks']}, "
          f"unavoidable {row['unavoidable_violation_ticks']}), moving contacts "
          f"{row['moving_contact_ticks']}", flush=True)


def cmd_train_rllib(args: argparse.Namespace) -> int:
    """Run ``hri train --engine rllib``; exit code 0 (errors: InputError, one line)."""
    from agents.output import prepare_out_dir
    from agents.rllib_env import require_rllib
    from hri_envs.native_output import quiet_native_output

    require_rllib("train --engine rllib")  # before --out is made
    out = prepare_out_dir(args.out)
    with quiet_native_output():
        import hri_envs.sim  # noqa: F401  (PyBullet's banner would land in the output)
    from agents.rllib_train import train_rllib

    result = train_rllib(
        args.timesteps, out, human=args.human, shield=args.shield == "on",
        residual=None if args.no_residual else "paper",
        num_env_runners=args.num_env_runners or DEFAULT_ENV_RUNNERS,
        envs_per_runner=args.envs_per_runner, seed=args.seed, address=args.address,
        progress=None if args.no_progress else _print_row,
        env_kwargs=None if args.fidelity is None else {"fidelity": args.fidelity},
    )
    t = result.tally
    print(f"RLlib PPO shield={args.shield} human={args.human} policies "
          f"{', '.join(result.policies)}: {result.timesteps} env steps in "
          f"{result.iterations} iterations, {result.wall_time_s:.0f} s "
          f"({result.env_steps_per_s:.1f} env steps/s, {result.resources.get('CPU', 0):g} CPUs), "
          f"{t.episodes} episodes, violation ticks {t.violation_ticks} (robot-caused "
          f"{t.robot_caused_violation_ticks}, of them unavoidable "
          f"{t.unavoidable_violation_ticks}), contact ticks with moving robots "
          f"{t.moving_contact_ticks}")
    print("\nwrote:")
    for path in (result.checkpoint_dir, result.run_file, result.safety_csv_path):
        print(f"  {path}")
    return 0
