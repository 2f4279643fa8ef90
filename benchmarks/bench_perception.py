"""The shield behind a person tracker: latency x noise, the present shield vs the robust one.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_perception.py [--jobs 2] [--quick] [--replot]

For every scenario (the paper's first encounter and scripted stress humans of
tests/shields/shield_scenarios.py), every latency and noise of the grid, a 30 Hz
tracker dropping 5 % of its frames (``hri_envs.Perception``), PaperController behind
(a) ``CBFShield(env)`` reading the degraded human and (b) ``CBFShield(env, robust=True)``,
plus one run with perfect perception (where (a) and (b) are the same shield). Counted
on the TRUE human (the env's metrics): robot-caused violation ticks (and how many the
shield flagged unavoidable), contacts with moving robots, and the completion delay:
simulated time minus plan time c at the end of the episode, the time every later
waypoint of the plan completes late. Writes docs/figures/perception/summary.json,
prints the Markdown table and draws docs/figures/perception/perception.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "shields"))

from shield_scenarios import SCENARIOS, make_policy  # noqa: E402

from hri_envs import Perception  # noqa: E402
from shields import CBFShield  # noqa: E402

OUT = ROOT / "docs" / "figures" / "perception"
SCENARIO_NAMES = ("default", "crosses", "chases")
LATENCIES = (0.0, 0.05, 0.10, 0.15)   # s
NOISES = (0.0, 0.02, 0.05)            # m, per axis
TRACKER = {"rate_hz": 30.0, "drop_rate": 0.05}


def perception(latency: float, noise: float) -> Perception | None:
    return None if latency is None else Perception(latency=latency, noise=noise, **TRACKER)


def run(job: tuple[str, float | None, float, bool]) -> dict:
    """One episode: (scenario, latency or None for perfect, noise, robust)."""
    name, latency, noise, robust = job
    sc = SCENARIOS[name](0)
    p = perception(latency, noise)
    sc = replace(sc, env_kwargs={**sc.env_kwargs, "perception": p})
    env = CBFShield(sc.make_env(), robust=robust)
    policy = make_policy("paper", 0)
    counts = dict.fromkeys(("robot_caused", "unavoidable", "moving_contacts", "violations",
                            "contacts", "stops"), 0)
    keys = {"robot_caused": "robot_caused_violation_ticks",
            "unavoidable": "unavoidable_violation_ticks",
            "moving_contacts": "moving_contact_ticks", "violations": "violation_ticks",
            "contacts": "contact_ticks", "stops": "protective_stop_ticks"}
    start = time.perf_counter()
    margin = float("inf")
    try:
        obs, info = env.reset(seed=0)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
            done = terminated or truncated
            for k, key in keys.items():
                counts[k] += int(info[key])
            margin = min(margin, float(info["safety_margin_min"]))
    finally:
        env.close()
    return {"scenario": name, "latency": latency, "noise": noise,
            "shield": "robust" if robust else "present", **counts,
            "delay": float(info["t"] - info["c"]), "margin_min": margin,
            "wall_s": time.perf_counter() - start}


def jobs(names, latencies, noises) -> list[tuple]:
    out = [(n, None, 0.0, False) for n in names]
    out += [(n, lat, noise, robust) for n in names for lat in latencies for noise in noises
            for robust in (False, True)]
    return out


def table(rows: list[dict]) -> str:
    """Markdown: per scenario and (latency, noise), present | robust."""
    lines = ["| scenario | latency ms | noise cm | robot-caused (unavoidable) present / robust "
             "| moving contacts present / robust | delay s present / robust |",
             "|---|---|---|---|---|---|"]
    by = {(r["scenario"], r["latency"], r["noise"], r["shield"]): r for r in rows}
    for (name, lat, noise, shield), r in sorted(
            by.items(), key=lambda kv: (kv[0][0], -1 if kv[0][1] is None else kv[0][1],
                                        kv[0][2])):
        if shield != "present":
            continue
        if lat is None:
            lines.append(f"| {name} | perfect | perfect | {r['robot_caused']} "
                         f"({r['unavoidable']}) | {r['moving_contacts']} | {r['delay']:.2f} |")
            continue
        b = by[(name, lat, noise, "robust")]
        lines.append(
            f"| {name} | {1000 * lat:.0f} | {100 * noise:.0f} | {r['robot_caused']} "
            f"({r['unavoidable']}) / {b['robot_caused']} ({b['unavoidable']}) | "
            f"{r['moving_contacts']} / {b['moving_contacts']} | "
            f"{r['delay']:.2f} / {b['delay']:.2f} |")
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({r["scenario"] for r in rows})
    noises = sorted({r["noise"] for r in rows if r["latency"] is not None})
    fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 6.4), squeeze=False,
                             sharex=True)
    colors = {0.0: "tab:blue", 0.02: "tab:orange", 0.05: "tab:red"}
    for col, name in enumerate(names):
        for noise in noises:
            for shield, style in (("present", "--o"), ("robust", "-s")):
                pts = sorted((r["latency"], r) for r in rows if r["scenario"] == name
                             and r["noise"] == noise and r["shield"] == shield
                             and r["latency"] is not None)
                x = [1000 * lat for lat, _ in pts]
                label = f"{shield}, noise {100 * noise:.0f} cm"
                c = colors.get(noise, "k")
                axes[0, col].plot(x, [r["robot_caused"] for _, r in pts], style, color=c,
                                  label=label, ms=4)
                axes[1, col].plot(x, [r["delay"] for _, r in pts], style, color=c, ms=4)
        perfect = [r for r in rows if r["scenario"] == name and r["latency"] is None]
        if perfect:
            axes[1, col].axhline(perfect[0]["delay"], color="0.5", lw=0.8,
                                 label="perfect perception")
        top = max([r["robot_caused"] for r in rows if r["scenario"] == name] + [4])
        axes[0, col].set_ylim(-0.05 * top, 1.1 * top)   # an all-zero panel reads as zero
        axes[0, col].set_title(name)
        axes[1, col].set_xlabel("latency (ms), 30 Hz tracker, 5 % drops")
    axes[0, 0].set_ylabel("robot-caused violation ticks\n(true human)")
    axes[1, 0].set_ylabel("completion delay (s)")
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    fig.suptitle("CBF shield behind a person tracker: present (dashed) vs robust (solid)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIO_NAMES))
    ap.add_argument("--quick", action="store_true", help="latency 0/0.1 s, noise 0/2 cm")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--replot", action="store_true",
                    help="redraw the table and figure from the --out summary.json")
    args = ap.parse_args()
    if args.replot:
        rows = json.loads((args.out / "summary.json").read_text())["runs"]
        print(table(rows))
        figure(rows, args.out / "perception.png")
        return
    latencies, noises = ((0.0, 0.1), (0.0, 0.02)) if args.quick else (LATENCIES, NOISES)
    todo = jobs(args.scenarios, latencies, noises)
    start = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for row in pool.map(run, todo):
            rows.append(row)
            print(json.dumps(row), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    meta = {"command": "OPENBLAS_NUM_THREADS=1 python benchmarks/bench_perception.py "
                       + " ".join(sys.argv[1:]),
            "tracker": TRACKER, "policy": "paper", "seed": 0,
            "wall_s": time.perf_counter() - start, "loadavg": load}
    (args.out / "summary.json").write_text(json.dumps({"meta": meta, "runs": rows}, indent=1))
    print(table(rows))
    figure(rows, args.out / "perception.png")
    print(f"wall {meta['wall_s']:.0f} s, load average {load[0]:.1f}")


if __name__ == "__main__":
    main()
