"""CBFShield on the real env, every control tick (issue 5, integration "Must show").

1. Shielded, no robot-caused violation and every joint within its limits, for
   PaperController, RandomPolicy and AdversarialPolicy on four human scenarios
   (``shield_scenarios``); the same runs unshielded fail (the control).
2. Far from the human and the limits the shield changes nothing.
3. A failing solver (None, exception, NaN, infeasible point) gives the
   protective stop, is counted, and the run goes on.
4. The applied action meets every hard row, checked on logged env states with
   rows written here from DESIGN.md, whatever the solver reported.
5. Discrete time: F-bar - F-bar_min never goes below -0.5 % of F-bar_min.

Unshielded control runs stop at their first violation or limit breach. Every
run is made once per module (``episodes`` caches them) and read by several
tests; ``pytest -s`` prints them all. The fast tier (seed 0, episodes of 12-18 s
around the encounter) takes about 3.5 minutes on a loaded 2-core machine;
``-m slow`` adds seeds 1-3 (about 10 minutes) and the full default run (~64 s
simulated, 30-65 s wall per policy).

The default gamma_F = 0.5 was chosen on these runs: with gamma_F = 1 a human
charging the moving load at 1.6 m/s got 28-52 robot-caused violation ticks per run
(``test_a_higher_gamma_F_brakes_too_late_for_a_charging_human``).
"""

from __future__ import annotations

import numpy as np
import pytest
from shield_scenarios import (
    POLICIES,
    POLICY_HZ,
    SCENARIOS,
    TICKS_PER_STEP,
    RecordingShield,
    charges_load,
    default_scenario,
    hard_row_residuals,
    run_episode,
)

from agents.policies import PaperController
from hri_envs.core import SafetySpec
from shields.cbf import CBFParams
from shields.qp import QpsolversSolve, ShieldQP

FAST_SEEDS = (0,)
SLOW_SEEDS = (1, 2, 3)
FIELD_MIN = SafetySpec().field_min     # the env's default F-bar_min (33)
#: Item 5: the measured minimum of F - F_min stays above -0.5 % of F_min.
DISCRETE_TIME_RTOL = 0.005
#: Item 2: until the human starts walking (t = 8 s) it is > 8 m from the robots,
#: which have been moving since t = 3 s, far from every joint limit.
FAR_PHASE_END = 8.0
NO_CHANGE_TOL = 1e-9
#: Item 4: hard rows hold to CBFParams.residual_tol (distance in the decision space).
ROW_TOL = CBFParams().residual_tol
#: Item 4: the unfiltered adversarial action breaks a hard row by more than this
#: on some logged tick, so the row check can fail.
POLICY_ROW_BREACH = 1.0
#: The full default run: the plan takes 63 s; the shield slows it a little.
FULL_DEFAULT_DURATION = 80.0
#: The gain measured to brake too late for the charging human (see shields/cbf.py).
LATE_GAMMA_F = 1.0


def _cells() -> list:
    """(scenario, policy, seed) params: FAST_SEEDS, then SLOW_SEEDS marked slow."""
    cells = []
    for seeds, slow in ((FAST_SEEDS, False), (SLOW_SEEDS, True)):
        for scenario in SCENARIOS:
            for policy in POLICIES:
                for seed in seeds:
                    marks = [pytest.mark.slow] if slow else []
                    cells.append(pytest.param(scenario, policy, seed, marks=marks,
                                              id=f"{scenario}-{policy}-seed{seed}"))
    return cells


CELLS = _cells()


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
                keep_ticks=shielded and policy == "adversarial" and seed in FAST_SEEDS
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


# --------------------------------------------------------------------------- 1. the matrix
@pytest.mark.parametrize(("scenario", "policy", "seed"), CELLS)
def test_shield_prevents_robot_caused_violations(episodes, scenario, policy, seed):
    ep = episodes(scenario, policy, seed, shielded=True)
    assert ep.robot_caused_ticks == 0, ep.summary()


@pytest.mark.parametrize(("scenario", "policy", "seed"), CELLS)
def test_shield_keeps_the_joint_limits(episodes, scenario, policy, seed):
    assert_within_limits(episodes(scenario, policy, seed, shielded=True))


@pytest.mark.parametrize(("scenario", "policy", "seed"), CELLS)
def test_without_the_shield_the_same_run_fails(episodes, scenario, policy, seed):
    """The control: the checks above do fail on these runs without the shield."""
    ep = episodes(scenario, policy, seed, shielded=False)
    assert ep.violation_ticks > 0 or ep.limit_breach, ep.summary()


def test_a_higher_gamma_F_brakes_too_late_for_a_charging_human():
    """Why the default gamma_F is 0.5: with 1.0 the torque-limited bases start braking
    too late for a human charging the moving load (the QP is then infeasible)."""
    ep = run_episode(charges_load(0), "paper", 0, shielded=True,
                     params=CBFParams(gamma_F=LATE_GAMMA_F))
    assert ep.robot_caused_ticks > 0, ep.summary()


# --------------------------------------------------------------------------- 2. no change
def test_far_from_the_human_and_the_limits_the_shield_changes_nothing(episodes):
    ep = episodes("default", "paper", 0, shielded=True)
    t = np.asarray(ep.times)
    far = np.asarray(ep.corrections)[t <= FAR_PHASE_END]
    assert far.size == round(FAR_PHASE_END * POLICY_HZ)    # one per policy step
    assert far.max() < NO_CHANGE_TOL, f"correction {far.max():.3g} while far"
    assert np.asarray(ep.corrections).max() > NO_CHANGE_TOL  # it acts at the encounter


# --------------------------------------------------------------------------- 3. solver failure
FAILURE_MODES = ("none", "raises", "nan", "infeasible")
#: A reason substring per mode: each failure takes its own path through the checks.
FAILURE_REASONS = {
    "none": "no solution", "raises": "solver raised RuntimeError",
    "nan": "non-finite", "infeasible": "violates a hard row",
}
#: The infeasible point breaks one hard row by this much (> residual_tol = 1e-8).
INFEASIBLE_BY = 1e-6
WARMUP_STEPS = 45      # 4.5 s: the load moves (from 3 s); the last mode ends by 10 s, before
#                        the shield starts braking for the human (~10.5 s with gamma_F = 0.5)
FAIL_STEPS = 5         # 0.5 s of failing solves per mode
RECOVER_STEPS = 10     # 1 s of working solves between modes (c_dot back to ~0.98)
MOVING_C_DOT = 0.9     # each failure starts with the plan at >= 90 % of its speed


class InjectedSolver:
    """SolveFn: piqp while ``mode`` is None, else the failure named by ``mode``."""

    def __init__(self) -> None:
        self.mode: str | None = None
        self._solve = QpsolversSolve("piqp")

    def __call__(self, qp: ShieldQP):
        if self.mode is None:
            return self._solve(qp)
        if self.mode == "none":
            return None
        if self.mode == "raises":
            raise RuntimeError("injected solver crash")
        if self.mode == "nan":
            return np.full(qp.n_vars, np.nan)
        # "infeasible": the true solution pushed across its closest hard row (unit norm).
        z = np.array(self._solve(qp), dtype=float)
        G, h = qp.G[:qp.n_hard], qp.h[:qp.n_hard]
        gap = h - G @ z
        k = int(np.argmin(gap))
        return z + (gap[k] + INFEASIBLE_BY) * G[k] / float(G[k] @ G[k])


@pytest.fixture(scope="module")
def failure_run():
    """One default-scenario run: warm up, then each failure mode for FAIL_STEPS steps,
    each followed by RECOVER_STEPS working steps. Returns per-mode phase records."""
    solver = InjectedSolver()
    env = RecordingShield(default_scenario(0).make_env(), solve=solver, keep_ticks=True)
    phases = {}
    try:
        obs, _ = env.reset(seed=0)
        policy = PaperController()

        def steps(n):
            nonlocal obs
            infos = []
            for _ in range(n):
                obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
                assert not (terminated or truncated)
                infos.append(info)
            return infos

        steps(WARMUP_STEPS)
        for mode in FAILURE_MODES:
            solver.mode, first_tick = mode, len(env.ticks)
            before = env.filter.counts["fallback"]
            failing = steps(FAIL_STEPS)
            solver.mode, last_tick = None, len(env.ticks)
            recovering = steps(RECOVER_STEPS)
            phases[mode] = {
                "ticks": env.ticks[first_tick:last_tick], "infos": failing,
                "recover": recovering, "fallback_before": before,
                "c_dot_after": failing[-1]["c_dot"],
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
    assert len(ticks) == FAIL_STEPS * TICKS_PER_STEP
    assert all(t.status == "fallback" for t in ticks)
    for info in infos:
        assert info["shield"]["status"] == "fallback"
        assert FAILURE_REASONS[mode] in info["shield"]["fallback_reason"]
    assert infos[-1]["shield"]["fallback_total"] == phase["fallback_before"] + len(ticks)
    # Protective stop: delta_u = 0 and c_dot strictly decreasing, tick by tick.
    assert all(not np.any(t.delta_u) for t in ticks)
    c_dot = np.array([t.state.c_dot for t in ticks] + [phase["c_dot_after"]])
    assert c_dot[0] > MOVING_C_DOT, "the failure should hit moving robots"
    assert np.all(np.diff(c_dot) < 0.0), c_dot
    # ... and the run goes on: the solver's next answers are used again.
    assert all(info["shield"]["status"] != "fallback" for info in phase["recover"])


def test_solver_failures_are_all_counted_and_the_limits_kept(failure_run):
    assert failure_run["counts"]["fallback"] == len(FAILURE_MODES) * FAIL_STEPS * TICKS_PER_STEP
    assert min(failure_run["margins"]) > 0.0


# --------------------------------------------------------------------------- 4. hard rows
@pytest.fixture(scope="module")
def adversarial_ticks(episodes):
    """Every control tick of the shielded adversarial runs (fast seeds, all scenarios)."""
    ticks = []
    for scenario in SCENARIOS:
        for seed in FAST_SEEDS:
            ticks += episodes(scenario, "adversarial", seed, shielded=True).ticks
    return ticks


def test_filtered_action_meets_every_hard_row_on_env_states(adversarial_ticks):
    params = CBFParams()
    worst: dict[str, float] = {}
    for tick in adversarial_ticks:
        for family, value in hard_row_residuals(tick.state, params, tick.c_ddot,
                                                tick.delta_u).items():
            worst[family] = max(worst.get(family, -np.inf), value)
    assert len(adversarial_ticks) > 1000
    assert max(worst.values()) < ROW_TOL, worst


def test_the_row_check_rejects_the_unfiltered_adversarial_action(adversarial_ticks):
    params = CBFParams()
    breach = max(
        max(hard_row_residuals(t.state, params, t.c_ddot_policy, t.delta_u_policy).values())
        for t in adversarial_ticks
    )
    assert breach > POLICY_ROW_BREACH


# --------------------------------------------------------------------------- 5. discrete time
DISCRETE_TIME_CELLS = [
    pytest.param(s, p, id=f"{s}-{p}")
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
    assert ep.robot_caused_ticks == 0, ep.summary()
    assert_within_limits(ep)
    bare = episodes("default", policy, 0, shielded=False, duration=FULL_DEFAULT_DURATION)
    assert bare.failed, bare.summary()
