"""Turn a ``--policy`` argument into a policy: a built-in name or a stable-baselines3 model."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from agents.errors import InputError
from agents.rollout import Policy

BUILTIN_POLICIES: tuple[str, ...] = ("paper", "random", "adversarial")
MODEL_SUFFIX = ".zip"  # what stable-baselines3 saves, and appends when it is missing
SB3_ALGORITHMS: tuple[str, ...] = ("ppo", "sac")  # tried in this order
OBS_SHAPE = (119,)  # hri_envs.transport_env.OBS_DIM
ACTION_SHAPE = (25,)  # hri_envs.transport_env.N_ACTION

PolicyFactory = Callable[[int], Policy]


@dataclass(frozen=True)
class PolicySpec:
    """A resolved ``--policy``: a label and a factory ``seed -> policy`` (one per episode)."""

    label: str
    factory: PolicyFactory


def _looks_like_path(spec: str) -> bool:
    return os.sep in spec or "/" in spec or spec.endswith(MODEL_SUFFIX) or Path(spec).exists()


def model_file(spec: str) -> Path:
    """The model file ``spec`` names (with or without ``.zip``); InputError if there is none."""
    path = Path(spec).expanduser()
    for candidate in (path, path.with_name(path.name + MODEL_SUFFIX)):
        if candidate.is_file():
            return candidate
    raise InputError(f"model file not found: {spec}")


def load_sb3_model(path: Path) -> Policy:
    """Load ``path`` as a PPO, then a SAC model; check that its spaces fit the env.

    Goes through :func:`agents.saved_policy.load_policy`, which also applies the
    ``vecnormalize.pkl`` saved beside a trained model.
    """
    try:
        from agents.saved_policy import load_policy
    except ImportError as exc:
        raise InputError(
            f"loading a model needs stable-baselines3 and torch ({exc.name} is missing): "
            "pip install 'hri-envs[rl]'"
        ) from exc
    errors = []
    for algo in SB3_ALGORITHMS:
        try:
            policy = load_policy(path, algo=algo)
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 - SB3 raises many types on a foreign zip
            errors.append(f"{algo}: {type(exc).__name__}")
            continue
        model = policy.model
        obs_shape = tuple(model.observation_space.shape or ())
        act_shape = tuple(model.action_space.shape or ())
        if obs_shape != OBS_SHAPE or act_shape != ACTION_SHAPE:
            raise InputError(
                f"model {path} has observation shape {obs_shape} and action shape {act_shape}; "
                f"CooperativeTransport-v0 needs {OBS_SHAPE} and {ACTION_SHAPE}"
            )
        return policy
    raise InputError(f"cannot load {path} as a PPO or SAC model ({'; '.join(errors)})")


def resolve_policy(spec: str) -> PolicySpec:
    """``paper``, ``random``, ``adversarial``, the path of a saved SB3 PPO/SAC model, or
    ``rllib:DIR`` (an ``hri train --engine rllib`` run).

    Raises:
        InputError: an unknown name, a missing or unloadable model file.
    """
    from agents.policies import AdversarialPolicy, PaperController, RandomPolicy

    if spec == "paper":
        return PolicySpec("paper", lambda seed: PaperController())
    if spec == "random":
        return PolicySpec("random", lambda seed: RandomPolicy(seed=seed))
    if spec == "adversarial":
        return PolicySpec("adversarial", lambda seed: AdversarialPolicy())
    if spec.startswith("rllib:"):  # an RLlib run's robot + scaler policies (agents.rllib_policy)
        from agents.rllib_policy import load_rllib_policy

        team = load_rllib_policy(spec)
        return PolicySpec(spec, lambda seed: team)
    if not _looks_like_path(spec):
        raise InputError(
            f"unknown policy {spec!r}: choose {', '.join(BUILTIN_POLICIES)} "
            f"or the path of a stable-baselines3 model ({MODEL_SUFFIX})"
        )
    path = model_file(spec)
    model = load_sb3_model(path)
    return PolicySpec(str(path), lambda seed: model)
