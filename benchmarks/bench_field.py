"""Speed of the safety field (shields/field.py) for N = 3 robots, L = 8 links, n_o = 15.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_field.py [--repeats R] [--number K]

prints microseconds per call, the minimum and the median over R timeit repeats of K
calls each, of evaluate_field + rate (the single pass the shield runs every control
tick: F-bar, F-bar_i and the affine form of its rate, applied to the accelerations;
issue #14 asks for at most 40 us in every regime) through the compiled kernel (the
default) and the numpy reference, of the other two fields a shield tick evaluates (the
human frozen, and ungated with the human frozen) and of the three in one batched call,
and of the thin wrappers, for three scenes: the typical
one (robots carrying the load at full speed, every robot point faster than m_h), the
one around m_h (robots slowed down so that their points cross m_h, one robot still),
and a human point 5 cm from a link. The minimum is the figure to compare; on a shared
machine the median shows the noise. Not collected by the normal test run; with
pytest-benchmark, ``pytest benchmarks/bench_field.py`` times the same call.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import timeit
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, as the shield runs
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo, uninstalled

import numpy as np  # noqa: E402

from shields.field import (  # noqa: E402
    evaluate_field,
    evaluate_fields,
    safety_field,
    safety_field_rate,
)

BASES = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.7]])  # platform centres, m
LINKS = np.array([1.0, 0.8, 0.45, 0.59, 0.13, 0.65, 0.1, 0.1])  # segment lengths, m
REPEATS, NUMBER = 30, 100
SCENES = {  # name: (kind, what it is)
    "typical": ("moving", "every robot point faster than m_h"),
    "around m_h": ("slow", "points crossing m_h, one robot still"),
    "close": ("close", "a hand 5 cm from a link"),
}


def scene(kind: str = "moving", seed: int = 0) -> tuple[np.ndarray, ...]:
    """Three mobile manipulators (8 segments each, arm poses random) with rigid-body
    velocities, and a 15-point human walking past robot 0."""
    rng = np.random.default_rng(seed)
    n, n_seg, n_o = len(BASES), len(LINKS), 15
    p0, p1 = np.zeros((n, n_seg, 3)), np.zeros((n, n_seg, 3))
    for i, (x, y) in enumerate(BASES):
        centre = np.array([x, y, 0.3])
        p0[i, 0], p1[i, 0] = centre - [0.5, 0, 0], centre + [0.5, 0, 0]  # platform
        p0[i, 1], p1[i, 1] = centre - [0, 0.4, 0], centre + [0, 0.4, 0]
        tip = centre
        for li in range(2, n_seg):  # column, arm and tool as a random chain
            step = rng.normal(size=3) + (li == 2) * np.array([0.0, 0.0, 3.0])
            p0[i, li], tip = tip, tip + step / np.linalg.norm(step) * LINKS[li]
            p1[i, li] = tip
    speed = {"moving": 1.0, "slow": 0.25, "close": 1.0}[kind]
    v0, v1, a0, a1 = (np.zeros((n, n_seg, 3)) for _ in range(4))
    for i in range(n):
        v_base = speed * np.array([0.15, 0.05, 0.0]) * (1 + 0.3 * i)
        omega, alpha = speed * rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.5
        centre = 0.5 * (p0[i, 0] + p1[i, 0])
        for p, v, a in ((p0, v0, a0), (p1, v1, a1)):
            r = p[i] - centre
            v[i] = v_base + np.cross(omega, r) * (np.arange(n_seg) >= 2)[:, None]
            a[i] = rng.normal(size=3) * 0.2 + np.cross(alpha, r)
    if kind == "slow":
        v0[2] = v1[2] = a0[2] = a1[2] = 0.0  # robot 2 waits
    human = np.array([1.0, -1.2, 0.0]) + np.column_stack([
        rng.uniform(-0.25, 0.25, n_o), rng.uniform(-0.2, 0.2, n_o), np.linspace(0.1, 1.75, n_o)])
    if kind == "close":  # a hand 5 cm from the middle of robot 0's forearm
        mid = 0.5 * (p0[0, 5] + p1[0, 5])
        normal = np.cross(p1[0, 5] - p0[0, 5], [0.0, 0.0, 1.0])
        human[8] = mid + 0.05 * normal / np.linalg.norm(normal)
    human_v = np.array([0.0, 0.9, 0.0]) + rng.normal(size=(n_o, 3)) * 0.2
    human_a = rng.normal(size=(n_o, 3)) * 0.5
    return p0, p1, v0, v1, a0, a1, human, human_v, human_a


def calls(cfg: tuple[np.ndarray, ...]) -> dict[str, Callable[[], object]]:
    p0, p1, v0, v1, a0, a1, hp, hv, ha = cfg
    return {
        "evaluate_field + rate": lambda: evaluate_field(p0, p1, v0, v1, hp, hv, ha).rate(a0, a1),
        "  numpy reference": lambda: evaluate_field(
            p0, p1, v0, v1, hp, hv, ha, backend="numpy").rate(a0, a1),
        "  human frozen": lambda: evaluate_field(p0, p1, v0, v1, hp, 0 * hv, 0 * ha).rate(a0, a1),
        "  ungated, frozen": lambda: evaluate_field(
            p0, p1, v0, v1, hp, 0 * hv, 0 * ha, gated=False).rate(a0, a1),
        "  all three, batched": lambda: evaluate_fields(
            p0, p1, v0, v1, hp, ((hv, ha, True), (0 * hv, 0 * ha, True),
                                 (0 * hv, 0 * ha, False))),
        "safety_field": lambda: safety_field(p0, p1, v0, v1, hp, hv),
        "safety_field_rate": lambda: safety_field_rate(p0, p1, v0, v1, a0, a1, hp, hv, ha),
    }


def per_call_us(fn: Callable[[], object], repeats: int, number: int) -> tuple[float, float]:
    """(minimum, median) microseconds per call over the repeats."""
    fn()  # warm the caches
    times = [t / number * 1e6 for t in timeit.repeat(fn, number=number, repeat=repeats)]
    return min(times), statistics.median(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=REPEATS)
    parser.add_argument("--number", type=int, default=NUMBER)
    args = parser.parse_args(argv)
    print(f"safety field, N = 3, L = 8, n_o = 15, OPENBLAS_NUM_THREADS = "
          f"{os.environ.get('OPENBLAS_NUM_THREADS')}: us per call, min / median of "
          f"{args.repeats} x {args.number} calls")
    for name, (kind, what) in SCENES.items():
        cfg = scene(kind)
        ev = evaluate_field(*cfg[:4], *cfg[6:])
        print(f"  {name} ({what}): F-bar = {ev.value:.3f}, {ev.n_nodes} nodes")
        for label, fn in calls(cfg).items():
            best, median = per_call_us(fn, args.repeats, args.number)
            print(f"    {label:22s} {best:7.1f} / {median:7.1f}")


def test_bench_evaluate_field(benchmark) -> None:  # pytest-benchmark, opt-in
    benchmark(calls(scene("moving"))["evaluate_field + rate"])


def test_bench_evaluate_field_around_m_h(benchmark) -> None:
    benchmark(calls(scene("slow"))["evaluate_field + rate"])


if __name__ == "__main__":
    main()
