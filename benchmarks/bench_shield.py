"""Shield speed: one filter call, a solver comparison, and the reduced vs unreduced QP.

Run from the repo root (single-threaded BLAS, as in the env's control loop)::

    OPENBLAS_NUM_THREADS=1 python -m benchmarks.bench_shield [--states 200]

1. One ``SafetyFilter.filter`` call on representative states (field, rows,
   QP, solve, checks; building the ShieldState is excluded).
2. Every installed qpsolvers backend on the same logged QPs: median / p99
   solve time, failures, worst disagreement with daqp (active set, exact).
3. The reduced QP (8 unknowns: c_ddot, w in R^6, slack) against the paper's
   unreduced one (26: c_ddot, delta_u in R^24, slack, with J delta_u = 0).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import qpsolvers
import scipy.linalg

from shields.barriers import field_rate, field_rows
from shields.cbf import CBFParams, build_hard_rows, identity_basis, null_space_basis
from shields.filter import SafetyFilter, evaluate_tick_fields
from shields.qp import QpsolversSolve, build_qp
from shields.state import ShieldState

N, J, L, N_O = 3, 8, 8, 15
Q_MIN = np.array([-30, -30, -2.97, -3.00, -1.57, -3.70, -2.27, -44.0])
Q_MAX = np.array([30, 30, 2.97, 1.13, 1.40, 3.70, 2.27, 50.0])
QD_MAX = np.array([2, 2, 2.4, 2.8, 3.0, 7.85, 6.5, 9.5])
TAU_MAX = np.array([500, 500, 877, 1460, 558, 46, 58, 46.0])
DU_MAX = np.array([0.5, 0.5, 20, 20, 20, 35, 45, 45.0])
LINK_MASS = np.array([600.0, 600.0, 60.0, 40.0, 20.0, 5.0, 3.0, 1.0])
SOLVERS = ("piqp", "daqp", "osqp", "proxqp", "clarabel")


def representative_state(rng: np.random.Generator) -> ShieldState:
    """Three robots carrying a load 1-2 m from a walking human, joints mid-range."""
    base = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [0.75, 1.3, 0.0]])
    chain = np.cumsum(0.25 * rng.normal(size=(N, L + 1, 3)) + [0, 0, 0.2], axis=1)
    pts = base[:, None] + chain
    vel = 0.2 * rng.normal(size=(N, L + 1, 3))
    human = np.array([2.5, 2.0, 0.0]) + rng.normal(scale=0.3, size=(N_O, 3)) * [0.2, 0.2, 1.0]
    human[:, 2] = np.abs(human[:, 2]) + 0.9
    coupling = rng.normal(size=(N, J, J)) * np.sqrt(LINK_MASS)[None, :, None] * 0.1
    q = Q_MIN + (Q_MAX - Q_MIN) * rng.uniform(0.3, 0.7, (N, J))
    return ShieldState(
        q=q, qd=0.1 * QD_MAX * rng.uniform(-1, 1, (N, J)), c=5.0, c_dot=0.9,
        clik_a=0.02 * rng.normal(size=(N, J)), clik_b=0.05 * rng.normal(size=(N, J)),
        task_jacobian=rng.normal(size=(N, 6, J)),
        seg_p0=pts[:, :-1], seg_p1=pts[:, 1:], seg_v0=vel[:, :-1], seg_v1=vel[:, 1:],
        seg_jac0=rng.normal(size=(N, L, 3, J)), seg_jac1=rng.normal(size=(N, L, 3, J)),
        seg_jdqd0=0.1 * rng.normal(size=(N, L, 3)), seg_jdqd1=0.1 * rng.normal(size=(N, L, 3)),
        human_p=human, human_v=np.tile([0.0, -1.0, 0.0], (N_O, 1)), human_a=np.zeros((N_O, 3)),
        mass_matrix=coupling @ np.swapaxes(coupling, 1, 2) + np.diag(LINK_MASS),
        bias=0.05 * TAU_MAX * rng.normal(size=(N, J)),
        q_min=Q_MIN, q_max=Q_MAX, qd_max=QD_MAX, tau_max=TAU_MAX,
        field_min=0.0, dt=0.01, c_ddot_max=5.0, delta_u_max=DU_MAX,
    )


def with_field_min(state: ShieldState, offset: float) -> ShieldState:
    """Place F_min just below the state's field so the safety row matters."""
    from dataclasses import replace

    return replace(state, field_min=evaluate_tick_fields(state).total.value - offset)


def stats_us(samples: list[float]) -> str:
    arr = 1e6 * np.asarray(samples)
    return f"{np.median(arr):9.1f} {np.percentile(arr, 99):9.1f}"


def bench_filter(states: list[ShieldState], rng: np.random.Generator) -> list:
    shield = SafetyFilter(CBFParams())
    results, field_t = [], []
    for state in states:
        c_ddot = float(rng.uniform(-5, 5))
        delta_u = rng.uniform(-1, 1, (N, J)) * DU_MAX
        results.append(shield.filter(state, c_ddot, delta_u))
        t = time.perf_counter()
        evaluate_tick_fields(state)
        field_t.append(time.perf_counter() - t)
    total = [r.report.filter_time_s for r in results]
    solve = [r.report.solve_time_s for r in results]
    print(f"\n1. SafetyFilter.filter, {len(states)} states (daqp)          median       p99 [us]")
    print(f"   whole call                                     {stats_us(total)}")
    print(f"   the three field evaluations (eq. 16-25)        {stats_us(field_t)}")
    print(f"   QP solves (qpsolvers + daqp, then fallbacks)   {stats_us(solve)}")
    rest = [t - f - s for t, f, s in zip(total, field_t, solve, strict=True)]
    print(f"   rows, QP build, checks, report                 {stats_us(rest)}")
    print(f"   statuses: {dict(shield.counts)}")
    return results


def bench_solvers(results: list) -> None:
    qps = [r.qp for r in results]
    ref = [QpsolversSolve("daqp")(qp) for qp in qps]
    print(f"\n2. solvers on the same {len(qps)} logged QPs             median       p99 [us]"
          "   failed   max |z - z_daqp|")
    for name in (s for s in SOLVERS if s in qpsolvers.available_solvers):
        solve, times, fails, worst = QpsolversSolve(name), [], 0, 0.0
        for qp, z_ref in zip(qps, ref, strict=True):
            t = time.perf_counter()
            z = solve(qp)
            times.append(time.perf_counter() - t)
            if z is None:
                fails += 1
            elif z_ref is not None:
                worst = max(worst, float(np.max(np.abs(z - z_ref))))
        print(f"   {name:<10}                                     {stats_us(times)}"
              f"   {fails:6d}   {worst:.1e}")


def bench_unreduced(states: list[ShieldState], rng: np.random.Generator) -> None:
    params, solve = CBFParams(), QpsolversSolve("piqp")
    times = {"reduced": [], "unreduced": []}
    worst = 0.0
    for state in states:
        c_ddot, delta_u = float(rng.uniform(-5, 5)), rng.uniform(-1, 1, (N, J)) * DU_MAX
        fs = evaluate_tick_fields(state)
        rates = [field_rate(state, f) for f in (fs.total, fs.frozen, fs.lower)]
        actions = {}
        for form in ("reduced", "unreduced"):
            t = time.perf_counter()
            reduced = form == "reduced"
            basis = null_space_basis(state.task_jacobian) if reduced else identity_basis(N, J)
            rows = build_hard_rows(state, params, basis)
            barriers = field_rows(state, *rates, basis, params)
            eq = None if reduced else scipy.linalg.block_diag(*state.task_jacobian)
            qp = build_qp(rows, barriers, basis, c_ddot, delta_u, params, equality=eq)
            z = solve(qp)
            times[form].append(time.perf_counter() - t)
            if z is None:
                break
            du = np.einsum("njk,nk->nj", basis, z[1:].reshape(N, -1))
            actions[form] = np.concatenate(([z[0]], du.ravel()))
        if len(actions) == 2:
            worst = max(worst, float(np.max(np.abs(actions["reduced"] - actions["unreduced"]))))
    print(f"\n3. reduced vs unreduced (paper) QP, piqp, {len(states)} states   median       p99"
          " [us] (build + solve)")
    print(f"   reduced:   7 unknowns, null-space basis          {stats_us(times['reduced'])}")
    print(f"   unreduced: 25 unknowns, 18 rows J delta_u = 0     {stats_us(times['unreduced'])}")
    print(f"   max |action difference| = {worst:.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # solver chatter (sparse conversions, osqp status)
    rng = np.random.default_rng(args.seed)
    # F_min at or just below F: the safety row is active on many states, relaxed on some.
    states = [with_field_min(representative_state(rng), float(rng.uniform(-0.5, 0.5)))
              for _ in range(args.states)]
    SafetyFilter().filter(states[0], 0.0, np.zeros((N, J)))  # warm up imports and caches
    results = bench_filter(states, rng)
    bench_solvers(results)
    bench_unreduced(states, rng)


if __name__ == "__main__":
    main()
