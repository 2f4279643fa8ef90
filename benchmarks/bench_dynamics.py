"""Time the robots' dynamics: the rigid chain's compiled M(q), h(q, qd) and computed
torque (hri_envs.dynamics_kernel) against asking PyBullet for the same numbers.

Run from the repository root::

    python benchmarks/bench_dynamics.py [--robots 3] [--calls 2000]

Prints microseconds per call for all robots at once (best and median of several
repeats, so that other load on the machine inflates the figure as little as possible):

- M and h: ``mass_and_bias`` against one ``calculateMassMatrix`` and one
  ``calculateInverseDynamics`` per robot (what every control tick needs);
- one physics step's computed torque: ``computed_torque`` (inverse dynamics, clip,
  friction) against one ``calculateInverseDynamics`` per robot and the float loop
  around it (what every physics step of the paper fidelity needs);
- one control period of the paper loop (ten 1 kHz steps, the robots holding still, 6 m
  apart): ``BulletWorld.run_inner_loop`` with ``plant="bullet"`` (PyBullet steps, reads
  and torque writes) against ``plant="chain"`` (``plant_period`` and the contact check).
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
import pybullet  # noqa: E402

from hri_envs.dynamics import GRAVITY  # noqa: E402
from hri_envs.dynamics_kernel import computed_torque, mass_and_bias  # noqa: E402
from hri_envs.kinematics import forward_kinematics  # noqa: E402
from hri_envs.robot import DEFAULT_LIMITS, RobotDynamicsParams  # noqa: E402
from hri_envs.sim import BulletWorld  # noqa: E402

REPEATS = 7


def _time(fn, calls: int) -> tuple[float, float]:
    fn()  # compile or warm up outside the timing
    per_call = np.array(timeit.repeat(fn, number=calls, repeat=REPEATS)) / calls * 1e6
    return float(per_call.min()), float(np.median(per_call))


def bench(n_robots: int, calls: int, seed: int = 0) -> dict[str, tuple[float, float]]:
    """(best, median) microseconds per call of each way, for N robots."""
    rng = np.random.default_rng(seed)
    lim, friction = DEFAULT_LIMITS, RobotDynamicsParams().viscous_friction
    q = rng.uniform(np.maximum(lim.q_min, -3.0), np.minimum(lim.q_max, 3.0), (n_robots, 8))
    qd = rng.uniform(-1.0, 1.0, (n_robots, 8)) * lim.qd_max
    qdd = rng.uniform(-2.0, 2.0, (n_robots, 8))
    world = BulletWorld(n_robots=n_robots, tau_max=lim.tau_max, friction=friction)
    try:
        c, cid, bodies = world._chain, world.client_id, world.robots
        chain = (c.rot, c.pos, c.axis, c.prismatic, c.mass, c.com, c.inertia, GRAVITY)
        q_rows, qd_rows, qdd_rows = q.tolist(), qd.tolist(), qdd.tolist()
        zero = [0.0] * 8
        tau_max, fr = lim.tau_max.tolist(), friction.tolist()

        def pybullet_dynamics():  # as arrays, as the env used them
            mass = np.array([pybullet.calculateMassMatrix(b, qi, physicsClientId=cid)
                             for b, qi in zip(bodies, q_rows)])
            bias = np.array([pybullet.calculateInverseDynamics(b, qi, qdi, zero,
                                                               physicsClientId=cid)
                             for b, qi, qdi in zip(bodies, q_rows, qd_rows)])
            return mass, bias + friction * qd

        def pybullet_torque():  # the float loop of the paper fidelity before the chain
            for b, qi, qdi, ai in zip(bodies, q_rows, qd_rows, qdd_rows):
                tau = pybullet.calculateInverseDynamics(b, qi, qdi, ai, physicsClientId=cid)
                for j in range(8):
                    felt = fr[j] * qdi[j]
                    t = tau[j] + felt
                    min(max(t, -tau_max[j]), tau_max[j]) - felt

        torques, applied = np.empty(q.shape), np.empty(q.shape)
        saturated = np.zeros(q.shape, dtype=np.int64)
        return {
            "M and h, PyBullet": _time(pybullet_dynamics, calls),
            "M and h, chain kernel": _time(
                lambda: mass_and_bias(q, qd, friction, *chain), calls),
            "computed torque, PyBullet + floats": _time(pybullet_torque, calls),
            "computed torque, chain kernel": _time(
                lambda: computed_torque(q, qd, qdd, friction, lim.tau_max, *chain, torques,
                                        saturated, applied), calls),
        }
    finally:
        world.close()


def bench_period(n_robots: int, calls: int) -> dict[str, tuple[float, float]]:
    """(best, median) microseconds of one paper-loop control period, each plant."""
    lim, friction = DEFAULT_LIMITS, RobotDynamicsParams().viscous_friction
    q = np.zeros((n_robots, 8))
    q[:, 0] = 6.0 * np.arange(n_robots)
    q[:, 3] = 0.3
    qd, qdd = np.zeros(q.shape), np.zeros(q.shape)
    kin = forward_kinematics(q, qd)
    out = {}
    for plant in ("bullet", "chain"):
        world = BulletWorld(n_robots=n_robots, tau_max=lim.tau_max, friction=friction,
                            plant=plant)
        try:
            world.reset_robots(q, qd)
            out[f"paper period (10 steps), {plant}"] = _time(
                lambda w=world: w.run_inner_loop(qdd, 10, link_pos=kin.link_pos,
                                                 link_rot=kin.link_rot), calls // 10)
            assert world.plant_periods[plant] > 0  # each plant integrated its periods
        finally:
            world.close()
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=3)
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args(argv)
    rows = {**bench(args.robots, args.calls), **bench_period(args.robots, args.calls)}
    for name, (best, median) in rows.items():
        print(f"{name:36s} N={args.robots}: {best:6.1f} us/call best, {median:6.1f} us median")


if __name__ == "__main__":
    main()
