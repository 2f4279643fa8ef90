"""Time hri_envs.kinematics.forward_kinematics, the hot path of every control tick.

Run from the repository root::

    python benchmarks/bench_kinematics.py [--robots 3] [--calls 2000]

Prints microseconds per call (best of several repeats, so that other load on the
machine inflates the figure as little as possible) for poses and velocities
drawn inside the joint limits.
"""

from __future__ import annotations

import argparse
import sys
import timeit
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))  # run from a checkout without `pip install -e .`

import numpy as np  # noqa: E402

from hri_envs.kinematics import forward_kinematics  # noqa: E402
from hri_envs.robot import DEFAULT_LIMITS  # noqa: E402

REPEATS = 7


def bench(n_robots: int, calls: int, seed: int = 0) -> tuple[float, float]:
    """Best and median microseconds per forward_kinematics call for N robots."""
    rng = np.random.default_rng(seed)
    lim = DEFAULT_LIMITS
    q = rng.uniform(np.maximum(lim.q_min, -3.0), np.minimum(lim.q_max, 3.0), (n_robots, 8))
    qd = rng.uniform(-1.0, 1.0, (n_robots, 8)) * lim.qd_max
    forward_kinematics(q, qd)  # build the per-geometry tables outside the timing
    times = timeit.repeat(lambda: forward_kinematics(q, qd), number=calls, repeat=REPEATS)
    per_call = np.array(times) / calls * 1e6
    return float(per_call.min()), float(np.median(per_call))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=3)
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args(argv)
    for n in sorted({1, args.robots}):
        best, median = bench(n, args.calls)
        print(f"forward_kinematics N={n}: {best:.1f} us/call best, {median:.1f} us median "
              f"(numpy {np.__version__})")


if __name__ == "__main__":
    main()
