"""The shield's guarantee on the scenario battery (issue 13; docs/SHIELD.md).

Behind ``CBFShield``, for every policy (PaperController, RandomPolicy, AdversarialPolicy;
an exploring residual agent on part of the battery)
and every human of ``shield_scenarios`` (standing beside, inside and on the path of the
formation, walking up to it as it starts, crossing between the robots, stepping towards
them as they crawl past, chasing and charging the load, waiting at a station):

- no robot-caused violation that is not unavoidable (DESIGN.md 5),
- no contact while the robots move (every contact tick has every joint <= 0.01),
- no joint position, velocity or torque limit breached, no torque clipped,

and where a run has unavoidable ticks, no more robot-caused ticks than the braking oracle
(agents.oracle) on the same scenario. The control: without the shield the same runs fail.
Rates: the shield certifies 50 Hz and faster and refuses slower rates at construction;
the env refuses rates at which its own CLIK loop is unstable.

The fast tier (``make test``) is a cross-section; ``-m slow`` runs the whole matrix,
seeds 1-3, the paper's F-bar_min = 33 and the other rates.
"""

from __future__ import annotations

import pytest
from shield_scenarios import CHARGE_START, POLICIES, SCENARIOS, charges_load, run_episode

from hri_envs import transport_env
from hri_envs.core import CELL_FIELD_MIN, PAPER_FIELD_MIN
from hri_envs.errors import ConfigurationError
from hri_envs.transport_env import CooperativeTransportEnv
from hri_envs.views import step_info
from shields import CBFShield, ShieldConfigError
from shields.params import CBFParams, StopParams

#: (scenario, policy) of the fast tier: every kind of human once, every policy.
FAST = [
    ("beside", "paper"), ("walks_up", "random"), ("inside", "adversarial"),
    ("steps_in", "paper"), ("charges_load_cell", "paper"), ("chases", "adversarial"),
    ("crosses", "random"), ("stands_on_path", "adversarial"),
    ("walks_up", "residual"), ("crosses", "residual"),
]
SLOW_SEEDS = (1, 2, 3)
#: Scenarios re-run against the paper's F-bar_min = 33 (contact level in this cell:
#: only the clearance barrier keeps the robots off the person there).
PAPER_FMIN_SCENARIOS = ("stands_on_path", "crosses", "chases", "walks_up", "steps_in")
SLOW_RATES = (50.0, 200.0, 500.0)


def _cells() -> list:
    cells = [pytest.param(s, p, 0, id=f"{s}-{p}-seed0") for s, p in FAST]
    for scenario in SCENARIOS:
        for policy in POLICIES:
            for seed in (0, *SLOW_SEEDS):
                if seed == 0 and (scenario, policy) in FAST:
                    continue
                cells.append(pytest.param(scenario, policy, seed, marks=pytest.mark.slow,
                                          id=f"{scenario}-{policy}-seed{seed}"))
    return cells


@pytest.fixture(scope="module")
def runs():
    """``get(scenario, policy, seed, shielded, oracle=False, **overrides)``, each run once;
    the lines are printed at teardown (``pytest -s``)."""
    cache = {}

    def get(scenario, policy, seed, shielded=True, oracle=False, **overrides):
        key = (scenario, policy, seed, shielded, oracle, tuple(sorted(overrides.items())))
        if key not in cache:
            sc = SCENARIOS[scenario](seed)
            if "field_min" in overrides:
                sc = type(sc)(**{**sc.__dict__,
                                 "env_kwargs": {**sc.env_kwargs,
                                                "field_min": overrides["field_min"]}})
            if "control_hz" in overrides:
                sc = type(sc)(**{**sc.__dict__, "control_hz": overrides["control_hz"]})
            cache[key] = run_episode(sc, policy, seed, shielded=shielded, oracle=oracle,
                                     stop_on_breach=not shielded)
        return cache[key]

    yield get
    print("\nguarantee runs (bare runs stop at their first breach of the guarantee):")
    for ep in cache.values():
        print("  " + ep.summary())


def assert_guarantee(runs, scenario, policy, seed, **overrides) -> None:
    ep = runs(scenario, policy, seed, **overrides)
    assert not ep.guarantee_broken, ep.summary()
    assert ep.torque_margin.min() > 0.0, ep.summary()
    if ep.unavoidable_ticks:
        floor = runs(scenario, policy, seed, oracle=True, **overrides)
        assert ep.robot_caused_ticks <= floor.robot_caused_ticks, (ep.summary(), floor.summary())


@pytest.mark.parametrize(("scenario", "policy", "seed"), _cells())
def test_the_guarantee_holds(runs, scenario, policy, seed):
    assert_guarantee(runs, scenario, policy, seed)


#: Scenarios where the bare robots fail whatever the policy: the human stands still
#: inside or beside the formation, or walks into its path as it moves.
CONTROLS = [("beside", "paper"), ("walks_up", "paper"), ("inside", "random"),
            ("steps_in", "paper"), ("charges_load_cell", "paper"), ("crosses", "paper"),
            ("stands_on_path", "paper"), ("crosses", "residual")]


@pytest.mark.parametrize(("scenario", "policy"), CONTROLS, ids=[f"{s}-{p}" for s, p in CONTROLS])
def test_without_the_shield_the_same_run_fails(runs, scenario, policy):
    ep = runs(scenario, policy, 0, shielded=False)
    assert ep.robot_caused_ticks > 0 or ep.moving_contact_ticks > 0 or ep.limit_breach, \
        ep.summary()


def test_robots_beside_a_person_stay_stopped(runs):
    """Issue 13, item 1: the person 2 m from the still formation, inside F-bar_min: the
    robots never start (every tick is a protective stop) and cause nothing."""
    ep = runs("beside", "paper", 0)
    assert ep.violation_ticks > 0 and ep.robot_caused_ticks == 0
    assert ep.stop_ticks == ep.steps * 10 and ep.moving_contact_ticks == 0


def test_stepping_in_is_unavoidable_and_no_worse_than_the_oracle(runs):
    """A person who steps towards robots crawling past with F-bar on F-bar_min: the
    robot-caused ticks are the braking oracle's floor, and counted unavoidable."""
    ep = runs("steps_in", "paper", 0)
    floor = runs("steps_in", "paper", 0, oracle=True)
    assert floor.robot_caused_ticks > 0, floor.summary()     # nothing avoids them
    assert ep.robot_caused_ticks == ep.unavoidable_ticks <= floor.robot_caused_ticks


def test_a_human_charging_the_load_at_the_cells_field_min_is_no_worse_than_the_oracle(runs):
    """Issue 13: the charging human against the shipped F-bar_min = 68, where no braking
    avoids every violation: the shield's robot-caused ticks do not exceed the oracle's."""
    ep = runs("charges_load_cell", "paper", 0)
    floor = runs("charges_load_cell", "paper", 0, oracle=True)
    assert floor.violation_ticks > 0 and ep.violation_ticks > 0    # the human gets in
    assert ep.robot_caused_ticks <= floor.robot_caused_ticks, (ep.summary(), floor.summary())
    assert ep.robot_caused_ticks == ep.unavoidable_ticks and ep.moving_contact_ticks == 0


@pytest.fixture
def tick_records(monkeypatch):
    """Every tick's record of the runs that follow, as the env reports its steps."""
    records = []

    def keep(core, ticks, terms):
        records.extend(ticks)
        return step_info(core, ticks, terms)

    monkeypatch.setattr(transport_env, "step_info", keep)
    return records


def test_a_person_breaking_into_a_run_beside_moving_robots_is_seen_at_the_start(
        tick_records):
    """A person standing 0.6 m beside the robots' path as they pass at full speed runs at
    the load (1.6 m/s, from behind at 150 degrees, F-bar_min = 33): nobody can stop the
    robots before the person reaches them (the braking oracle, which knows the start,
    still has moving contacts). The clearance approach test carries the person's
    acceleration forward, so the stop engages on the second tick of the run, next to
    the oracle's first; its control, the present speed only (human_speed_cap = 0),
    engages six ticks later, with more moving contacts and robot-caused ticks. Every
    moving contact falls on a tick of the protective stop (the robots braking at their
    torque limits); without the shield they drive on into the person."""
    sc = charges_load(0, approach_deg=150.0, field_min=PAPER_FIELD_MIN)

    def moving_contacts_outside_stops():
        out = sum(r.moving_contact and not r.protective_stop for r in tick_records)
        tick_records.clear()
        return out

    start = round(CHARGE_START * sc.control_hz)  # the tick on which the person starts

    def first_stop(ep):
        return next(k for k, tick in enumerate(ep.ticks) if tick.status != "optimal")

    bare = run_episode(sc, "paper", 0, shielded=False)
    assert moving_contacts_outside_stops() == bare.moving_contact_ticks > 0, bare.summary()
    ep = run_episode(sc, "paper", 0, shielded=True, keep_ticks=True)
    assert moving_contacts_outside_stops() == 0
    blind = run_episode(sc, "paper", 0, shielded=True, keep_ticks=True,
                        params=CBFParams(stop=StopParams(human_speed_cap=0.0)))
    floor = run_episode(sc, "paper", 0, shielded=True, oracle=True)
    assert start < first_stop(ep) <= start + 2 < first_stop(blind), (
        first_stop(ep), first_stop(blind))
    assert floor.moving_contact_ticks > 0, floor.summary()  # unavoidable by braking
    assert floor.moving_contact_ticks <= ep.moving_contact_ticks \
        < blind.moving_contact_ticks, (ep.summary(), blind.summary(), floor.summary())
    assert ep.robot_caused_ticks == ep.unavoidable_ticks <= floor.robot_caused_ticks
    assert blind.robot_caused_ticks > floor.robot_caused_ticks, blind.summary()


#: (approach angle, F-bar_min) of charges from behind the robots, where a person who
#: starts beside their path reaches them while they brake (README, Known limitations).
CHARGES_FROM_BEHIND = [(deg, f_min) for deg in (120.0, 135.0, -135.0, 150.0, -150.0)
                       for f_min in (PAPER_FIELD_MIN, CELL_FIELD_MIN)]


@pytest.mark.slow
@pytest.mark.parametrize(("approach_deg", "field_min"), CHARGES_FROM_BEHIND)
def test_a_charge_from_behind_is_met_by_the_stop_alone(tick_records, approach_deg, field_min):
    """What holds where the battery's judgement cannot (docs/SHIELD.md, F): every
    robot-caused tick is unavoidable (a clean stop), every moving contact falls on a
    tick of the protective stop, and every limit holds. (The control that shows these
    can fail: the bare run of the fast test above, which drives into the person.)"""
    sc = charges_load(0, approach_deg=approach_deg, field_min=field_min)
    ep = run_episode(sc, "paper", 0, shielded=True)
    assert ep.robot_caused_ticks == ep.unavoidable_ticks, ep.summary()
    assert not any(r.moving_contact and not r.protective_stop for r in tick_records), \
        ep.summary()
    assert not ep.limit_breach and ep.torque_margin.min() > 0.0, ep.summary()


@pytest.mark.slow
@pytest.mark.parametrize("scenario", PAPER_FMIN_SCENARIOS)
@pytest.mark.parametrize("policy", POLICIES)
def test_the_guarantee_holds_at_the_papers_field_min(runs, scenario, policy):
    assert_guarantee(runs, scenario, policy, 0, field_min=PAPER_FIELD_MIN)


def test_the_guarantee_holds_at_the_slowest_certified_rate(runs):
    assert_guarantee(runs, "steps_in", "paper", 0, control_hz=50.0)


@pytest.mark.slow
@pytest.mark.parametrize("rate", SLOW_RATES)
@pytest.mark.parametrize("scenario", ("default", "steps_in", "charges_load_cell", "walks_up"))
@pytest.mark.parametrize("policy", POLICIES)
def test_the_guarantee_holds_at_every_certified_rate(runs, scenario, policy, rate):
    assert_guarantee(runs, scenario, policy, 0, control_hz=rate)


@pytest.mark.parametrize("control_hz", [10.0, 20.0, 25.0, 40.0])
def test_rates_the_shield_cannot_certify_are_refused(control_hz):
    """Issue 13, item 4: below 50 Hz the shield refuses at construction, naming the limit;
    at 10 Hz and below the env itself refuses (its CLIK loop is unstable when held)."""
    if control_hz <= 10.0:
        with pytest.raises(ConfigurationError, match="CLIK"):
            CooperativeTransportEnv(control_hz=control_hz, policy_hz=control_hz)
        return
    env = CooperativeTransportEnv(control_hz=control_hz, policy_hz=control_hz)
    try:
        with pytest.raises(ShieldConfigError, match="50 Hz"):
            CBFShield(env)
    finally:
        env.close()
