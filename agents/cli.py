"""The ``hri`` command line: ``reproduce``, ``compare``, ``render``, ``train``, ``train-human``.

Everything is written under ``--out``. Bad input (an unknown policy, a missing
model file, ``--episodes 0``, an unwritable ``--out``) gets a one-line message
on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

EXIT_OK = 0
EXIT_INPUT_ERROR = 2
EXIT_INTERRUPTED = 130
PROG = "hri"


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (no usage block), exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# ---------------------------------------------------------------------- argument types
def _number(text: str, cast: Callable[[str], float], what: str) -> float:
    try:
        return cast(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def positive_int(text: str) -> int:
    value = int(_number(text, int, "a whole number"))
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def seed_int(text: str) -> int:
    value = int(_number(text, int, "a whole number"))
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


SHIELD_NAMES = ("cbf", "ssm", "none")


def shield_list(text: str) -> tuple[str, ...]:
    """``--shield cbf,ssm,none``: a comma-separated list of shield names, each once."""
    names = tuple(n.strip() for n in text.split(","))
    bad = [n for n in names if n not in SHIELD_NAMES]
    if bad or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated list of {', '.join(SHIELD_NAMES)}, each once, "
            f"got {text!r}")
    return names


def positive_seconds(text: str) -> float:
    value = _number(text, float, "seconds")
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


# ---------------------------------------------------------------------- commands
def _load_simulator_quietly() -> None:
    """Import PyBullet with its start-up banner silenced (it would land in the table)."""
    from hri_envs.native_output import quiet_native_output

    with quiet_native_output():
        import hri_envs.sim  # noqa: F401  (the one module that imports pybullet)


RL_MODULES = ("torch", "stable_baselines3")


def _require_rl(what: str) -> None:
    """InputError, before --out is made, if the ``rl`` extra is not installed."""
    from agents.errors import InputError

    for name in RL_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:
            raise InputError(
                f"{what} needs the rl extra ({name} is missing): pip install 'hri-envs[rl]'"
            ) from None


def _print_files(files: dict[str, Path]) -> None:
    print("\nwrote:")
    for path in files.values():
        print(f"  {path}")


def cmd_reproduce(args: argparse.Namespace) -> int:
    from agents.output import prepare_out_dir

    out = prepare_out_dir(args.out)
    _load_simulator_quietly()
    from agents.reproduce import ReproduceConfig, reproduce, summary_table

    config = ReproduceConfig(
        out=out, duration_s=args.duration, seed=args.seed, progress=not args.no_progress,
        shields=args.shield, plant=args.plant,
    )
    result = reproduce(config)
    span = f"first {args.duration:g} s" if args.duration else "until the task completes"
    print(f"Paper scenario (Sec. VI), PaperController at 100 Hz, {span}:\n")
    print(summary_table(result.runs))
    _print_files(result.files)
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    from agents.output import prepare_out_dir

    if args.human is not None and not args.human.startswith("rllib:"):
        _require_rl("compare --human")
    out = prepare_out_dir(args.out)
    _load_simulator_quietly()
    from agents.compare import CompareConfig, compare
    from agents.policy_loading import resolve_policy

    if args.human is not None:
        return _compare_against_human(args, out, resolve_policy(args.policy))

    config = CompareConfig(
        policy=resolve_policy(args.policy), episodes=args.episodes, seed=args.seed, out=out,
        duration_s=args.duration, terminate_on_contact=args.terminate_on_contact,
        progress=not args.no_progress, shields=args.shield,
    )
    result = compare(config)
    print(
        f"policy {config.policy.label!r}, {config.episodes} paired episodes "
        f"(seeds {config.seed}..{config.seed + config.episodes - 1}):\n"
    )
    print(result.table())
    _print_files(result.files)
    return EXIT_OK


def _compare_against_human(args: argparse.Namespace, out: Path, policy) -> int:
    """``compare --human PATH``: the robot policy against a learned human and the scripted
    one, shielded and unshielded (PettingZoo env, agents.train_human)."""
    import json

    from agents.train_human import evaluate_against_human, load_human

    load_human(args.human)  # a missing or unloadable model fails here, in one line
    rows = {}
    for human in (args.human, None):
        for shield in (True, False):
            ev = evaluate_against_human(
                human, policy.factory(args.seed), shield=shield, episodes=args.episodes,
                seed=args.seed,
            )
            rows[f"{'learned' if human else 'scripted'}/{'shield' if shield else 'none'}"] = ev
    header = f"{'human / shield':<18}{'min F':>8}{'mean F':>9}{'viol':>7}{'robot':>7}{'min d':>8}"
    print(f"policy {policy.label!r} against {args.human} ({args.episodes} episodes):\n")
    print(header)
    for name, ev in rows.items():
        print(f"{name:<18}{ev.field_min:8.2f}{ev.field_mean:9.2f}{ev.violation_ticks:7d}"
              f"{ev.robot_caused_violation_ticks:7d}{ev.min_distance:8.2f}")
    path = out / "human_compare.json"
    path.write_text(json.dumps({k: v.to_dict() for k, v in rows.items()}, indent=2))
    _print_files({"summary": path})
    return EXIT_OK


def cmd_render(args: argparse.Namespace) -> int:
    from agents.output import prepare_out_dir
    from agents.render import RenderConfig, render_video, require_video_writer

    require_video_writer(args.format)  # before --out is made and anything is simulated
    out = prepare_out_dir(args.out)
    _load_simulator_quietly()
    config = RenderConfig(
        out=out, duration_s=args.duration, seed=args.seed, progress=not args.no_progress,
        format=args.format,
    )
    path = render_video(config)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return EXIT_OK


def cmd_train(args: argparse.Namespace) -> int:
    from agents.errors import InputError
    from agents.output import prepare_out_dir
    from agents.rllib_cli import check_engine_options, cmd_train_rllib

    check_engine_options(args)
    if args.engine == "rllib":
        return cmd_train_rllib(args)
    _require_rl("train")
    out = prepare_out_dir(args.out)
    _load_simulator_quietly()
    from agents.train import train

    try:
        result = train(
            algo=args.algo, shield=args.shield == "on", timesteps=args.timesteps,
            seed=args.seed, n_envs=args.n_envs, out_dir=out, progress_bar=not args.no_progress,
            residual=None if args.no_residual else "paper",
            env_kwargs=None if args.fidelity is None else {"fidelity": args.fidelity},
        )
    except ValueError as exc:  # the library's one-line checks of its arguments
        raise InputError(str(exc)) from None
    print(f"{args.algo.upper()} shield={args.shield}: {result.timesteps} steps in "
          f"{result.wall_time_s:.0f} s, {result.episodes} episodes, recent return "
          f"{result.recent_return:.2f}, violation ticks {result.violation_ticks} "
          f"(robot-caused {result.robot_caused_violation_ticks}, of them unavoidable "
          f"{result.unavoidable_violation_ticks}), contact ticks with moving robots "
          f"{result.moving_contact_ticks}")
    _print_files({"model": result.model_path, "safety": result.safety_csv_path})
    return EXIT_OK


def cmd_train_human(args: argparse.Namespace) -> int:
    from agents.errors import InputError
    from agents.output import prepare_out_dir

    _require_rl("train-human")
    out = prepare_out_dir(args.out)
    _load_simulator_quietly()
    from agents.train_human import train_human

    try:
        result = train_human(args.steps, out, seed=args.seed, shield=args.shield == "on",
                             progress_bar=not args.no_progress)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    print(f"trained the adversarial human for {args.steps} steps against the "
          f"{'shielded' if args.shield == 'on' else 'unshielded'} PaperController robots")
    _print_files({"model": result.model_path})
    return EXIT_OK


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The ``hri`` parser with its subcommands."""
    from agents.render import DEFAULT_DURATION_S, FORMATS
    from agents.rllib_cli import add_rllib_arguments

    def common(what_seeds: str) -> list[OneLineParser]:
        """--out, --seed (its help says what it seeds) and --no-progress."""
        p = OneLineParser(add_help=False)
        p.add_argument("--out", required=True, metavar="DIR",
                       help="directory for everything written (created if missing; "
                       "removed again if a failed command left it empty)")
        p.add_argument("--seed", type=seed_int, default=0, metavar="S",
                       help=f"{what_seeds} (default: 0)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        return [p]

    parser = OneLineParser(
        prog=PROG,
        description="Human-multi-robot safety: reproduce the paper, compare policies "
        "with and without the CBF shield, render the scenario.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    rep = sub.add_parser(
        "reproduce", parents=common("the env's reset seed"),
        help="the paper's Sec. VI scenario and Figs. 2-4",
        description="Run the paper's scenario with PaperController at 100 Hz, shielded and "
        "unshielded, and behind the SSM baseline shield; write per-tick CSVs, Figs. 2-4, "
        "fig5_ssm.png and summary.json to --out.",
    )
    rep.add_argument("--shield", type=shield_list, default=("cbf", "ssm", "none"),
                     metavar="LIST",
                     help="the runs: cbf (the CBF shield) and none are needed for Figs. 2-4, "
                     "ssm (speed-and-separation monitoring) is optional "
                     "(default: cbf,ssm,none)")
    rep.add_argument("--duration", type=positive_seconds, metavar="SECONDS",
                     help="stop after this many simulated seconds (default: until the task "
                     "completes: the plan's 63 s, longer where the shield slows it, ~71 s)")
    rep.add_argument("--plant", choices=("chain", "bullet"), default="chain",
                     help="who integrates the robots: the compiled rigid chain, PyBullet "
                     "stepping any period near a contact or a joint limit (default), or "
                     "PyBullet at every 1 kHz step (~2x slower, the same numbers to ~1e-11)")
    rep.set_defaults(handler=cmd_reproduce)

    cmp_ = sub.add_parser(
        "compare", parents=common("seed of the first episode (episode k: S + k; also the "
                                  "bootstrap's)"),
        help="paired episodes with and without the shield",
        description="Run N paired episodes (seeds S..S+N-1, scripted human with jitter) of "
        "a policy with and without the shield; write episodes.csv, summary.json and "
        "compare.png to --out and print means with 95 % bootstrap CIs.",
    )
    cmp_.add_argument("--policy", default="paper", metavar="POLICY",
                      help="paper, random, adversarial, the path of a stable-baselines3 "
                      "PPO/SAC model .zip (the rl extra), or rllib:DIR, the robot and "
                      "scaler policies of `hri train --engine rllib --out DIR` (the rllib "
                      "extra) (default: paper)")
    cmp_.add_argument("--episodes", type=positive_int, default=10, metavar="N",
                      help="paired episodes (default: 10)")
    cmp_.add_argument("--duration", type=positive_seconds, metavar="SECONDS",
                      help="truncate every episode after this many simulated seconds "
                      "(default: 150)")
    cmp_.add_argument("--human", metavar="PATH",
                      help="a learned human (hri train-human; or rllib:DIR, the human of a "
                      "self-play run): evaluate the policy against it and the scripted "
                      "human, shielded and unshielded (needs the rl or rllib extra)")
    cmp_.add_argument("--terminate-on-contact", action="store_true",
                      help="end an episode when the human touches a robot")
    cmp_.add_argument("--shield", type=shield_list, default=("cbf", "none"), metavar="LIST",
                      help="the arms, comma-separated: cbf (the CBF shield, 'shielded'), ssm "
                      "(speed-and-separation monitoring, ISO/TS 15066), none ('unshielded') "
                      "(default: cbf,none)")
    cmp_.set_defaults(handler=cmd_compare)

    ren = sub.add_parser(
        "render", parents=common("the env's reset seed"),
        help="a GIF or MP4 of the shielded reproduction",
        description="Film the shielded reproduction from a fixed camera, headless, one "
        "frame every 0.2 s; write reproduction.gif (or .mp4) to --out.",
    )
    ren.add_argument("--format", choices=FORMATS, default="gif",
                     help="gif, or mp4 (needs the video extra: pip install "
                     "'hri-envs[video]') (default: gif)")
    ren.add_argument("--duration", type=positive_seconds, default=DEFAULT_DURATION_S,
                     metavar="SECONDS",
                     help=f"simulated seconds to film (default: {DEFAULT_DURATION_S:g})")
    ren.set_defaults(handler=cmd_render)

    tra = sub.add_parser(
        "train", parents=common("seed of the envs and the model"),
        help="train a PPO/SAC agent behind the shield",
        description="Train a stable-baselines3 agent on CooperativeTransport-v0 with the "
        "shield inside every env (or without it); write the model, checkpoints, logs and "
        "training_safety.csv to --out. Needs the rl extra: pip install 'hri-envs[rl]'. "
        "With --engine rllib: multi-agent PPO (robots, scaler, optionally the human) on Ray "
        "RLlib behind the shield in every env runner (the rllib extra).",
    )
    tra.add_argument("--algo", choices=("ppo", "sac"), default="ppo",
                     help="the stable-baselines3 algorithm (default: ppo)")
    tra.add_argument("--timesteps", type=positive_int, required=True, metavar="N",
                     help="environment steps to train for")
    tra.add_argument("--shield", choices=("on", "off"), default="on",
                     help="the CBF shield in every training env (default: on)")
    tra.add_argument("--n-envs", type=positive_int, default=1, metavar="K",
                     help="parallel envs (SubprocVecEnv when > 1) (default: 1)")
    tra.add_argument("--fidelity", choices=("paper", "ideal"), default=None,
                     help="the envs' physics (README, Performance): paper (1 kHz computed "
                          "torque) or ideal (ideal actuators, ~2.3x faster behind the shield) "
                          "(default: paper with sb3, ideal with rllib)")
    tra.add_argument("--no-residual", action="store_true",
                     help="the agent's action is the env action (default: it is added to the "
                          "paper's controller's, so training starts from the baseline)")
    add_rllib_arguments(tra, positive_int)
    tra.set_defaults(handler=cmd_train)

    hum = sub.add_parser(
        "train-human", parents=common("seed of the envs and the model"),
        help="train an adversarial human (PPO)",
        description="Train the human agent of the PettingZoo env with PPO to lower the "
        "safety margin against the PaperController robots; write human_model.zip to --out. "
        "Needs the rl extra: pip install 'hri-envs[rl]'.",
    )
    hum.add_argument("--steps", type=positive_int, required=True, metavar="N",
                     help="environment steps to train for")
    hum.add_argument("--shield", choices=("on", "off"), default="on",
                     help="shield the robots (default: on)")
    hum.set_defaults(handler=cmd_train_human)
    return parser


def _library_errors() -> tuple[type[BaseException], ...]:
    """The exceptions that mean bad input or a bad environment, not a bug of ours."""
    from agents.errors import AgentsError
    from hri_envs.errors import HriEnvsError
    from shields.errors import ShieldError

    return (AgentsError, HriEnvsError, ShieldError, OSError)


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush cannot fail again."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hri`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error already printed
        return exc.code if isinstance(exc.code, int) else EXIT_INPUT_ERROR
    handler: Callable[[argparse.Namespace], int] = args.handler
    from agents.output import new_directories, remove_empty_directories

    created = new_directories(args.out) if getattr(args, "out", None) else []
    code: int | None = None
    try:
        code = _run(handler, args)
        return code
    finally:
        if code != EXIT_OK:  # a failed command leaves no empty --out behind
            remove_empty_directories(created)


def _run(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """The command's exit code; bad input and the library's errors in one line."""
    try:
        return handler(args)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `hri ... | head`: the reader left, nothing to report
        _silence_stdout()
        return EXIT_OK
    except _library_errors() as exc:
        print(f"{PROG} {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT_ERROR


if __name__ == "__main__":
    sys.exit(main())
