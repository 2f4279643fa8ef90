"""The two physics fidelities on the paper's scenario: how far apart, and how fast.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_fidelity.py [--duration S]

Runs the reproduction's scenario (agents.reproduce: PaperController at policy = control
= 100 Hz, the scripted human on the paper's schedule, terminate_on_contact=False) behind
``shields.CBFShield`` and without it, once with ``fidelity="paper"`` (1 kHz computed-
torque physics, what ``hri reproduce`` runs) and once with ``fidelity="ideal"`` (ideal
actuators, hri_envs.sim), until the task completes (or ``--duration`` simulated
seconds), and prints per run: the completion time, F-bar's minimum margin, the
violating and contact ticks, the minimum distance and the wall time as a multiple of
real time; then the largest difference of the F-bar traces (absolute and relative to
F-bar_min) and of the c traces between the fidelities. Numbers for README,
"Performance".
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo, uninstalled

import numpy as np  # noqa: E402

CAP_S = 150.0


def run(fidelity: str, shielded: bool, duration: float) -> dict:
    from agents.policies import PaperController
    from hri_envs.transport_env import CooperativeTransportEnv
    from shields import CBFShield

    env = CooperativeTransportEnv(policy_hz=100.0, terminate_on_contact=False,
                                  max_episode_time=duration, fidelity=fidelity)
    if shielded:
        env = CBFShield(env)
    policy = PaperController()
    obs, info = env.reset(seed=0)
    field, c, contact, violation, dist = [], [], 0, 0, np.inf
    done_at = None
    start = time.perf_counter()
    while True:
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        field.append(info["safety_field"])
        c.append(info["c"])
        contact += bool(info["contact"])
        violation += info["violation_ticks"]
        dist = min(dist, info["min_distance"])
        if info["task_complete"] and done_at is None:
            done_at = info["t"]
        if term or trunc or done_at is not None:
            break
    wall = time.perf_counter() - start
    t_end = info["t"]
    field_min = env.unwrapped.core.safety.field_min
    env.close()
    return {"field": np.array(field), "c": np.array(c), "t": t_end, "done": done_at,
            "margin": float(np.min(field) - field_min), "field_min": field_min,
            "violations": violation, "contacts": contact, "min_distance": dist,
            "x_real_time": t_end / wall}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=CAP_S,
                    help="simulated seconds at most (default: until the task completes)")
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} (1 min) on {os.cpu_count()} cores")
    for shielded in (True, False):
        runs = {f: run(f, shielded, args.duration) for f in ("paper", "ideal")}
        label = "shielded" if shielded else "unshielded"
        for f, r in runs.items():
            done = "not done" if r["done"] is None else f"{r['done']:.2f} s"
            print(f"{label:10s} {f:5s}: completion {done}, min(F - F_min) {r['margin']:+.4f}, "
                  f"violating ticks {r['violations']}, contact ticks {r['contacts']}, "
                  f"min distance {r['min_distance']:.4f} m, {r['x_real_time']:.2f}x real time")
        a, b = runs["paper"], runs["ideal"]
        n = min(len(a["field"]), len(b["field"]))
        df = np.abs(a["field"][:n] - b["field"][:n])
        dc = np.abs(a["c"][:n] - b["c"][:n])
        print(f"{label:10s} ideal - paper over {n} ticks: max |dF| {df.max():.4g} "
              f"({df.max() / a['field_min']:.2e} of F_min), mean |dF| {df.mean():.3g}, "
              f"max |dc| {dc.max():.4g} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
