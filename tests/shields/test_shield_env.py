"""CBFShield on the real env, every control tick, beyond the battery of test_guarantee.

1. Far from the human and the limits the shield changes nothing.
2. A failing solver (no solution, exception, NaN, an infeasible point) gives the
   protective stop, is counted, and the run goes on once it recovers.
3. Every QP point the shield applies meets every hard row, checked on logged env
   states with rows written here from DESIGN.md; every brake meets the torque rows.
4. Discrete time: F-bar - F-bar_min never goes below -0.5 % of F-bar_min while the human
   stands still (it is then the robots' own doing).

Every run is made once per module (``episodes`` caches them); ``pytest -s`` prints them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from shield_scenarios import (
    POLICIES,
    POLICY_HZ,
    SCENARIOS,
    TICKS_PER_STEP,
    RecordingShield,
    default_scenario,
    hard_row_residuals,
    run_episode,
)

from agents.policies import PaperController
from hri_envs.core import SafetySpec
from shields.cbf import CBFParams
from shields.filter import evaluate_tick_fields
from shields.qp import DaqpSolve, ShieldQP

FIELD_MIN = SafetySpec().field_min     # the env's default F-bar_min (68)
#: Item 4: the measured minimum of F - F_min stays above -0.5 % of F_min.
DISCRETE_TIME_RTOL = 0.005
#: Item 1: until the human starts walking (t = 6 s) it is > 6 m from the robots,
#: which have been moving since t = 3 s, far from every joint limit.
FAR_PHASE_END = 6.0
NO_CHANGE_TOL = 1e-9
#: Item 3: rows hold to CBFParams.residual_tol (distance in the decision space).
ROW_TOL = CBFParams().residual_tol
#: Item 3: the unfiltered adversarial action breaks a hard row by more than this
#: on some logged tick, so the row check can fail.
POLICY_ROW_BREACH = 1.0
#: The full default run: the plan takes 63 s; the shield slows it a little.
FULL_DEFAULT_DURATION = 80.0
#: Scenarios whose adversarial ticks are logged for item 3.
LOGGED = ("default", "stands_on_path", "crosses")


@pytest.fixture(scope="module")
def episodes():
    """``get(scenario, policy, seed, shielded, duration=None)``: each run made once.

    At teardown it prints one line per run (shown with ``pytest -s``).
    """
    cache = {}

    def get(scenario: str, policy: str, seed: int, shielded: bool, duration=None):
        key = (scenario, policy, seed, shielded, duration)
        if key not in cache:
            kwargs = {} if duration is None else {"duration": duration}
            cache[key] = run_episode(
                SCENARIOS[scenario](seed, **kwargs), policy, seed, shielded=shielded,
                stop_on_failure=not shielded,
                keep_ticks=shielded and policy == "adversarial" and seed == 0
                and duration is None,
            )
        return cache[key]

    yield get
    print("\nshield integration runs (bare runs stop at their first failure):")
    for ep in cache.values():
        print("  " + ep.summary())


def assert_within_limits(ep) -> None:
    """Positions and velocities (every control tick when shielded) and torques (info)."""
    assert ep.position_margin.min() > 0.0, f"joint position limit breached: {ep.summary()}"
    assert ep.velocity_margin.min() > 0.0, f"joint velocity limit breached: {ep.summary()}"
    assert ep.torque_margin.min() > 0.0, f"torque at its limit: {ep.summary()}"
    assert ep.torque_saturations == 0, f"torque demand clipped: {ep.summary()}"


# --------------------------------------------------------------------------- 1. no change
def test_far_from_the_human_and_the_limits_the_shield_changes_nothing(episodes):
    ep = episodes("default", "paper", 0, shielded=True)
    t = np.asarray(ep.times)
    far = np.asarray(ep.corrections)[t <= FAR_PHASE_END]
    assert far.size == round(FAR_PHASE_END * POLICY_HZ)    # one per policy step
    assert far.max() < NO_CHANGE_TOL, f"correction {far.max():.3g} while far"
    assert np.asarray(ep.corrections).max() > NO_CHANGE_TOL  # it acts at the encounter


# --------------------------------------------------------------------------- 2. solver failure
FAILURE_MODES = ("none", "raises", "nan", "infeasible")
#: Status and a reason substring per mode: each failure takes its own path.
FAILURE_STATUS = {"none": "relaxed", "raises": "fallback", "nan": "fallback",
                  "infeasible": "fallback"}
FAILURE_REASONS = {
    "none": "no solution", "raises": "raised RuntimeError",
    "nan": "non-finite", "infeasible": "violates a row",
}
#: The infeasible point breaks one row by this much (> residual_tol = 1e-8).
INFEASIBLE_BY = 1e-6
WARMUP_STEPS = 45      # 4.5 s: the load moves (from 3 s), far from the human
FAIL_STEPS = 2         # 0.2 s of failing solves per mode
MAX_RECOVER_STEPS = 40  # the brake to rest plus StopParams.release_time, at most 4 s
MOVING_C_DOT = 0.9     # each failure starts with the plan at >= 90 % of its speed


class InjectedSolver:
    """SolveFn: daqp while ``mode`` is None, else the failure named by ``mode``."""

    def __init__(self) -> None:
        self.mode: str | None = None
        self._solve = DaqpSolve()

    def __call__(self, qp: ShieldQP):
        if self.mode is None:
            return self._solve(qp)
        if self.mode == "none":
            return None
        if self.mode == "raises":
            raise RuntimeError("injected solver crash")
        if self.mode == "nan":
            return np.full(qp.n_vars, np.nan)
        # "infeasible": the true solution pushed across its closest row (unit norm).
        x = np.array(self._solve(qp), dtype=float)
        G, h = qp.G, qp.h
        gap = h - G @ x
        k = int(np.argmin(gap))
        return x + (gap[k] + INFEASIBLE_BY) * G[k] / float(G[k] @ G[k])


@pytest.fixture(scope="module")
def failure_run():
    """One default-scenario run: warm up, then each failure mode for FAIL_STEPS steps,
    each followed by working steps until the shield applies QP points again."""
    solver = InjectedSolver()
    env = RecordingShield(default_scenario(0, duration=60.0).make_env(), solve=solver,
                          keep_ticks=True)
    phases = {}
    try:
        obs, _ = env.reset(seed=0)
        policy = PaperController()

        def step():
            nonlocal obs
            obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
            assert not (terminated or truncated)
            return info

        for _ in range(WARMUP_STEPS):
            step()
        for mode in FAILURE_MODES:
            solver.mode, first_tick = mode, len(env.ticks)
            before = env.filter.counts[FAILURE_STATUS[mode]]
            failing = [step() for _ in range(FAIL_STEPS)]
            solver.mode, last_tick = None, len(env.ticks)
            recovering = []
            while len(recovering) < MAX_RECOVER_STEPS:
                recovering.append(step())
                if recovering[-1]["shield"]["status"] == "optimal":
                    break
            for _ in range(80):   # back to the plan's speed before the next mode
                if step()["c_dot"] > 0.97:
                    break
            phases[mode] = {
                "ticks": env.ticks[first_tick:last_tick], "infos": failing,
                "recover": recovering, "count_before": before,
            }
        phases["counts"] = dict(env.filter.counts)
        phases["margins"] = (env.position_margin.min(), env.velocity_margin.min())
    finally:
        env.close()
    return phases


@pytest.mark.parametrize("mode", FAILURE_MODES)
def test_solver_failure_gives_a_counted_protective_stop(failure_run, mode):
    phase = failure_run[mode]
    ticks, infos = phase["ticks"], phase["infos"]
    status = FAILURE_STATUS[mode]
    assert len(ticks) == FAIL_STEPS * TICKS_PER_STEP
    # the first tick fails; the stop then holds without asking the solver
    assert ticks[0].status == status and all(t.status in (status, "stopped") for t in ticks)
    assert FAILURE_REASONS[mode] in infos[0]["shield"]["reason"]
    assert ticks[0].state.c_dot > MOVING_C_DOT, "the failure should hit moving robots"
    # the protective stop: qdd = -lambda qdot in joint space, c_dot decreasing
    for t in ticks:
        qdd = t.state.clik_a + t.state.clik_b * t.c_ddot + t.delta_u
        lam = float(np.sum(-qdd * t.state.qd) / np.sum(t.state.qd**2))
        assert np.allclose(qdd, -lam * t.state.qd, atol=1e-9) and lam > 0.0
    c_dot = np.array([t.state.c_dot for t in ticks])
    assert np.all(np.diff(c_dot) < 0.0), c_dot
    # ... and the run goes on: the shield applies QP points again once the robots are at rest
    assert phase["recover"][-1]["shield"]["status"] == "optimal"


def test_solver_failures_are_all_counted_and_the_limits_kept(failure_run):
    assert failure_run["counts"]["fallback"] >= 3 and failure_run["counts"]["relaxed"] >= 1
    assert min(failure_run["margins"]) > 0.0


# --------------------------------------------------------------------------- 3. hard rows
@pytest.fixture(scope="module")
def adversarial_ticks(episodes):
    """Every control tick of the shielded adversarial runs of LOGGED (seed 0)."""
    ticks = []
    for scenario in LOGGED:
        ticks += episodes(scenario, "adversarial", 0, shielded=True).ticks
    return ticks


def test_filtered_action_meets_every_hard_row_on_env_states(adversarial_ticks):
    """QP points: every hard row to 1e-8. Brakes: the torque rows, exactly."""
    params = CBFParams()
    worst: dict[str, float] = {}
    brakes = 0
    for tick in adversarial_ticks:
        if tick.status != "optimal":
            brakes += 1
            st = tick.state
            qdd = st.clik_a + st.clik_b * tick.c_ddot + tick.delta_u
            tau = np.einsum("nij,nj->ni", st.mass_matrix, qdd) + st.bias
            assert np.all(np.abs(tau) <= (1 - params.torque_margin) * st.tau_max + 1e-6)
            continue
        for family, value in hard_row_residuals(tick.state, params, tick.c_ddot,
                                                tick.delta_u).items():
            worst[family] = max(worst.get(family, -np.inf), value)
    assert len(adversarial_ticks) - brakes > 1000
    assert max(worst.values()) < ROW_TOL, worst


def test_the_row_check_rejects_the_unfiltered_adversarial_action(adversarial_ticks):
    params = CBFParams()
    breach = max(
        max(hard_row_residuals(t.state, params, t.c_ddot_policy, t.delta_u_policy).values())
        for t in adversarial_ticks
    )
    assert breach > POLICY_ROW_BREACH


# --------------------------------------------------------------------------- 4. discrete time
DISCRETE_FAST = {("default", "paper"), ("stands_on_path", "adversarial"),
                 ("waits_at_ds", "random")}
DISCRETE_TIME_CELLS = [
    pytest.param(s, p, id=f"{s}-{p}", marks=[] if (s, p) in DISCRETE_FAST else [pytest.mark.slow])
    for s in ("default", "stands_on_path", "waits_at_ds") for p in POLICIES
]


@pytest.mark.parametrize(("scenario", "policy"), DISCRETE_TIME_CELLS)
def test_discrete_time_margin_around_the_encounter(episodes, scenario, policy):
    """F-bar settles on F-bar_min from above while the robots wait for a standing human."""
    ep = episodes(scenario, policy, 0, shielded=True)
    assert ep.field_margin_min > -DISCRETE_TIME_RTOL * FIELD_MIN, ep.summary()


@pytest.mark.slow
@pytest.mark.parametrize("policy", POLICIES)
def test_full_default_run(episodes, policy):
    """The whole default scenario (~64 s simulated, ~50 s wall per policy)."""
    ep = episodes("default", policy, 0, shielded=True, duration=FULL_DEFAULT_DURATION)
    assert ep.field_margin_min > -DISCRETE_TIME_RTOL * FIELD_MIN, ep.summary()
    assert not ep.guarantee_broken, ep.summary()
    assert_within_limits(ep)
    bare = episodes("default", policy, 0, shielded=False, duration=FULL_DEFAULT_DURATION)
    assert bare.failed, bare.summary()


def test_the_envs_frozen_fields_are_the_shields_own_bit_for_bit():
    """Behind CBFShield the env attaches the frozen gated and ungated fields it evaluates
    in one pass with its own (ShieldState.frozen_field, lower_field): the very numbers
    the filter computes without them, so the shield's rows do not change."""
    ep = run_episode(SCENARIOS["charges_load_cell"](0, duration=12.0), "adversarial", 0,
                     shielded=True, keep_ticks=True)
    attached = [t.state for t in ep.ticks if t.state.frozen_field is not None]
    assert len(attached) >= 0.9 * len(ep.ticks) > 0
    for state in attached[::7]:
        own = evaluate_tick_fields(dataclasses.replace(state, frozen_field=None,
                                                       lower_field=None))
        for mine, theirs in ((state.frozen_field, own.frozen), (state.lower_field, own.lower)):
            assert mine.value == theirs.value and mine.w == theirs.w
            np.testing.assert_array_equal(mine.W0, theirs.W0)
            np.testing.assert_array_equal(mine.W1, theirs.W1)
