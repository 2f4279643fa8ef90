"""Policy steps per second of the env, plain and shielded, beside panda-gym, in one run.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_env.py [--repeats R] [--steps K]
        [--fidelity paper ideal]

Configurations (issue #14), each driven by PaperController (the paper's policy, eq. 37):

- ``rl``: agents.train.TRAIN_ENV_KWARGS (10 Hz policy, 100 Hz control, 1 kHz physics),
  built with ``gym.make`` as training builds it;
- ``paper``: the reproduction's rates (policy = control = 100 Hz, 1 kHz physics), built
  as ``hri reproduce`` builds it; its figure is also given as a multiple of real time.

Each runs plain and behind ``shields.CBFShield``, and with every ``--fidelity`` asked for
(``paper``: 1 kHz computed-torque physics, the default; ``ideal``: the ideal-actuator
mode, README "Performance"); the paper fidelity with every ``--plant`` asked for
(``chain``: the compiled plant, the default; ``bullet``: PyBullet steps every physics
step, hri_envs.sim). The anchor is panda-gym's ``PandaReach-v3`` with random
actions in the same run (the ``bench`` extra installs panda-gym; without it that column
is skipped with a note). Each row times R repeats of K policy steps (episodes reset
when they end, the reset time included) and prints the minimum and the median time per
step as steps/s, and the ratio to PandaReach's median; the timing of each hri row starts
``--start`` simulated seconds into the scenario (default 4 s: the robots carrying the
load, the human walking; the first seconds, everything at rest, run faster). The
machine's load average (``os.getloadavg``) is printed before and after: on a shared
machine compare ratios within one run, not figures across runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, as training runs an env
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo, uninstalled

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

REPEATS, STEPS = 5, 20
START_S = 4.0  # the timing starts with the robots carrying and the human walking
PANDA_ID = "PandaReach-v3"


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return (f"load average {one:.2f} {five:.2f} {fifteen:.2f} (1, 5, 15 min) "
            f"on {os.cpu_count()} cores")


def _time_steps(env: gym.Env, act: Callable[[np.ndarray], np.ndarray], repeats: int,
                steps: int, seed: int = 0, skip: int = 2) -> list[float]:
    """Seconds per policy step of each repeat (episodes reset when they end), after
    ``skip`` untimed steps (caches, compiled kernels, and the scenario's still start)."""
    obs, _ = env.reset(seed=seed)
    for _ in range(skip):
        obs, _, term, trunc, _ = env.step(act(obs))
        if term or trunc:
            obs, _ = env.reset()
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            obs, _, term, trunc, _ = env.step(act(obs))
            if term or trunc:
                obs, _ = env.reset()
        out.append((time.perf_counter() - start) / steps)
    return out


def _hri_env(config: str, shielded: bool, fidelity: str, plant: str = "chain") -> gym.Env:
    import hri_envs  # noqa: F401  (registers the env)
    from agents.train import TRAIN_ENV_KWARGS
    from hri_envs.transport_env import CooperativeTransportEnv
    from shields import CBFShield

    extra = {"plant": plant} if fidelity == "paper" else {"fidelity": fidelity}
    if config == "rl":
        env = gym.make("hri_envs/CooperativeTransport-v0", **TRAIN_ENV_KWARGS, **extra)
    else:  # as agents.rollout.make_env builds the reproduction's env
        env = CooperativeTransportEnv(policy_hz=100.0, terminate_on_contact=False,
                                      max_episode_time=150.0, **extra)
    return CBFShield(env) if shielded else env


def _paper_policy() -> Callable[[np.ndarray], np.ndarray]:
    from agents.policies import PaperController

    policy = PaperController()
    return lambda obs: policy.predict(obs)[0]


def _panda(repeats: int, steps: int) -> list[float] | None:
    try:
        import panda_gym  # noqa: F401  (registers the envs)
    except ImportError:
        return None
    env = gym.make(PANDA_ID)
    rng = np.random.default_rng(0)
    space = env.action_space
    actions = rng.uniform(space.low, space.high, size=(64,) + space.shape).astype(space.dtype)
    counter = iter(range(10**9))
    try:
        return _time_steps(env, lambda obs: actions[next(counter) % 64], repeats, steps)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=REPEATS)
    ap.add_argument("--steps", type=int, default=STEPS, help="policy steps per repeat")
    ap.add_argument("--fidelity", nargs="+", default=["paper", "ideal"],
                    choices=["paper", "ideal"])
    ap.add_argument("--plant", nargs="+", default=["chain"], choices=["chain", "bullet"],
                    help="who integrates the paper fidelity's plant")
    ap.add_argument("--configs", nargs="+", default=["rl", "paper"], choices=["rl", "paper"])
    ap.add_argument("--start", type=float, default=START_S,
                    help="simulated seconds run untimed first (robots and human under way)")
    args = ap.parse_args(argv)
    print(_load())
    panda = _panda(args.repeats, 10 * args.steps)
    panda_med = None if panda is None else statistics.median(panda)
    print(f"{'configuration':<34} {'min s/step':>11} {'steps/s min':>12} {'median':>8} "
          f"{'x PandaReach':>13} {'x real time':>12}")
    if panda is None:
        print(f"{PANDA_ID:<34} skipped: panda-gym is not installed "
              "(pip install 'hri-envs[bench]')")
    else:
        print(f"{PANDA_ID:<34} {min(panda):>11.5f} {1 / min(panda):>12.1f} "
              f"{1 / panda_med:>8.1f} {1.0:>13.3f} {'':>12}")
    policy = _paper_policy()
    for config in args.configs:
        policy_dt = 0.1 if config == "rl" else 0.01
        steps = args.steps if config == "rl" else 5 * args.steps
        runs = [(f, p) for f in args.fidelity for p in (args.plant if f == "paper" else [""])]
        for fidelity, plant in runs:
            for shielded in (False, True):
                env = _hri_env(config, shielded, fidelity, plant or "chain")
                try:
                    times = _time_steps(env, policy, args.repeats, steps,
                                        skip=max(2, round(args.start / policy_dt)))
                finally:
                    env.close()
                med = statistics.median(times)
                kind = f"{fidelity}/{plant}" if plant else fidelity
                name = f"{config}, {kind}, {'shielded' if shielded else 'plain'}"
                ratio = "" if panda_med is None else f"{panda_med / med:.3f}"
                print(f"{name:<34} {min(times):>11.5f} {1 / min(times):>12.1f} "
                      f"{1 / med:>8.1f} {ratio:>13} {policy_dt / med:>12.2f}", flush=True)
    print(_load())
    return 0


if __name__ == "__main__":
    sys.exit(main())
