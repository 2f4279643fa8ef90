"""One shield tick on REAL env states, a solver comparison on the logged QPs, and the env tick.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_shield_tick.py [--duration 14]

1. A shielded run (the charging-human scenario of tests/shields/shield_scenarios.py,
   AdversarialPolicy: the safety row, torque and action-box rows are all active at
   times) logs every control tick's ShieldState, policy action and QP. Timed per tick:
   state assembly (``env.unwrapped.shield_state()``, timed once per policy step on the
   live env), then, replayed on the logged states, the whole ``SafetyFilter.filter``
   call and its QP solve. The env evaluates the field once per tick for its own
   ``info`` and attaches it to the state (``ShieldState.field``), behind the shield
   with the two frozen fields the filter reads in the same pass
   (``ShieldState.frozen_field``, ``lower_field``), so the filter does not evaluate
   them again; that pass is timed apart (``evaluate_fields`` on the arrays, as the
   env calls it), and "assembly + field + filter" is the shield's whole tick.
2. The env tick with and without the shield (same scenario; the unshielded run uses
   PaperController, as the adversarial policy saturates the torques at once), so the
   shield's share is visible.
3. Every qpsolvers backend on the logged QPs that need a solver (the others are met
   by the unconstrained minimiser, the filter's fast path): median / p99 solve time,
   failures, worst |z - z_piqp| and worst hard-row residual.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, as the shield runs
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))                            # the repo, uninstalled
sys.path.insert(0, str(ROOT / "tests" / "shields"))      # the shared scenario builders

import numpy as np  # noqa: E402
import qpsolvers  # noqa: E402
from shield_scenarios import SCENARIOS, make_policy  # noqa: E402

from shields.cbf import CBFParams  # noqa: E402
from shields.field import evaluate_field, evaluate_fields  # noqa: E402
from shields.filter import SafetyFilter  # noqa: E402
from shields.qp import SOLVER_OPTIONS, residual  # noqa: E402
from shields.wrappers import CBFShield  # noqa: E402

SOLVERS = ("piqp", "daqp", "osqp", "proxqp", "clarabel")
REFERENCE_SOLVER = "daqp"


class LoggingShield(CBFShield):
    """CBFShield that logs (state, policy action, QP) of every control tick."""

    def __init__(self, env, **kwargs) -> None:
        super().__init__(env, **kwargs)
        self.log: list[tuple] = []

    def _on_control_tick(self, state, c_ddot, delta_u):
        out = super()._on_control_tick(state, c_ddot, delta_u)
        self.log.append((state, float(c_ddot), np.array(delta_u), self.filter.last.qp))
        return out


def us(samples) -> str:
    arr = 1e6 * np.asarray(samples, dtype=float)
    return f"{np.median(arr):10.1f} {np.percentile(arr, 99):10.1f} {arr.min():10.1f}"


def run(scenario: str, policy: str, duration: float, *, shielded: bool):
    """Run; return (ticks, step wall times / tick, state-assembly times, log)."""
    env = SCENARIOS[scenario](0, duration=duration).make_env()
    if shielded:
        env = LoggingShield(env)
    pol = make_policy(policy, 0)
    per_tick, assembly = [], []
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        t = time.perf_counter()
        env.unwrapped.shield_state()
        assembly.append(time.perf_counter() - t)
        action, _ = pol.predict(obs)
        t = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        per_tick.append((time.perf_counter() - t) / max(info["control_ticks"], 1))
        done = terminated or truncated
    log = env.log if shielded else []
    env.close()
    return per_tick, assembly, log


def env_field(state) -> None:
    """The env's field pass for this state: the real field alone, or with the frozen
    gated and ungated fields when it attached them (hri_envs.core)."""
    args = (state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1, state.human_p)
    if getattr(state, "frozen_field", None) is None:  # (code before the shared pass)
        evaluate_field(*args, state.human_v, state.human_a, m_h=state.m_h, f_min=state.f_min)
        return
    still = np.zeros_like(state.human_v)
    evaluate_fields(*args, ((state.human_v, state.human_a, True), (still, still, True),
                            (still, still, False)), m_h=state.m_h, f_min=state.f_min)


def bench_tick(log, assembly, tick_shield, tick_bare) -> None:
    shield = SafetyFilter(CBFParams())
    field_t, total, solve, statuses = [], [], [], {}
    for state, c_ddot, delta_u, _ in log:
        t = time.perf_counter()
        env_field(state)
        field_t.append(time.perf_counter() - t)
        result = shield.filter(state, c_ddot, delta_u)
        total.append(result.report.filter_time_s)
        solve.append(result.report.solve_time_s)
        statuses[result.report.status] = statuses.get(result.report.status, 0) + 1
    med_assembly, med_total = np.median(assembly), np.median(total)
    print(f"\n1. one shield tick on {len(log)} logged env states (daqp)     median        p99"
          "        min [us]")
    print(f"   state assembly env.unwrapped.shield_state()     {us(assembly)}")
    print(f"   QP solve (fast path or qpsolvers + daqp)        {us(solve)}")
    rest = np.asarray(total) - np.asarray(solve)
    print(f"   rows, QP build, checks, report                  {us(rest)}")
    print(f"   whole SafetyFilter.filter call                  {us(total)}")
    tick_us = 1e6 * (med_assembly + med_total)
    print(f"   shield tick = assembly + filter (medians)       {tick_us:10.1f}")
    print(f"   (the env's field pass: F-bar + affine rate      {us(field_t)})")
    whole = 1e6 * (med_assembly + np.asarray(field_t) + np.asarray(total))
    print(f"   assembly (median) + field pass + filter / tick  {us(whole / 1e6)}")
    print(f"   statuses: {statuses}")
    print("\n2. env control tick (env.step / ticks)                 median        p99        min"
          " [us]")
    print(f"   without the shield                              {us(tick_bare)}")
    print(f"   with CBFShield                                  {us(tick_shield)}")
    share = (med_assembly + med_total) / np.median(tick_shield)
    extra = np.median(tick_shield) - np.median(tick_bare)
    print(f"   shield tick / shielded env tick (medians): {100 * share:.0f} %;"
          f" shielded - unshielded median: {1e6 * extra:.0f} us")


def bench_solvers(log) -> None:
    qps = []
    for *_, qp in log:
        if not qp.holds(qp.unconstrained()):
            qps.append(qp)
    names = [s for s in SOLVERS if s in qpsolvers.available_solvers]
    results = {}
    for name in names:
        times, zs = [], []
        for qp in qps:
            problem = qp.problem()
            t = time.perf_counter()
            sol = qpsolvers.solve_problem(problem, solver=name, **SOLVER_OPTIONS.get(name, {}))
            times.append(time.perf_counter() - t)
            zs.append(sol.x if sol.found else None)
        results[name] = (times, zs)
    ref = results[REFERENCE_SOLVER][1]
    print(f"\n3. solvers on the {len(qps)} of {len(log)} logged QPs that need one"
          f" (the rest: fast path)")
    print(f"   {'solver':<10}     median        p99        min [us]   failed"
          f"   max|z - z_{REFERENCE_SOLVER}|   max hard residual")
    for name in names:
        times, zs = results[name]
        fails = sum(z is None for z in zs)
        diff = max((float(np.max(np.abs(z - r))) for z, r in zip(zs, ref, strict=True)
                    if z is not None and r is not None), default=float("nan"))
        resid = max((residual(qp, z) for qp, z in zip(qps, zs, strict=True)
                     if z is not None), default=float("nan"))
        print(f"   {name:<10} {us(times)}   {fails:6d}   {diff:16.1e}   {resid:17.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="charges_load_cell", choices=sorted(SCENARIOS))
    parser.add_argument("--policy", default="adversarial")
    parser.add_argument("--duration", type=float, default=14.0, help="simulated seconds")
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # solver chatter (sparse conversions, osqp status)
    tick_shield, assembly, log = run(args.scenario, args.policy, args.duration, shielded=True)
    tick_bare, _, _ = run(args.scenario, "paper", args.duration, shielded=False)
    print(f"scenario {args.scenario}, policy {args.policy}, {args.duration:g} s simulated, "
          f"{len(log)} control ticks (unshielded timing: PaperController)")
    bench_tick(log, assembly, tick_shield, tick_bare)
    bench_solvers(log)


if __name__ == "__main__":
    main()
