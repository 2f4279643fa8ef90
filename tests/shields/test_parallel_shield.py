"""ParallelCBFShield on ``cooperative_transport_v0`` (issue 7).

1. The PettingZoo API holds with the shield, for both human modes; every
   agent's info carries ``info["shield"]`` with CBFShield's keys.
2. One centralised QP, the same SafetyFilter as CBFShield: on the same actions
   the shielded parallel env and the shielded Gymnasium env are bit-identical.
3. The human's action passes untouched.
4. The robots' own motion never causes a violation with the shield, for the
   scripted human (the robots pass it at BS1, t ~ 9-15 s) and for a human agent charging
   the load centroid at 1.6 m/s; without the shield the same runs have
   robot-caused violations (the control runs); a human agent that wanders among the
   robots at up to 1.6 m/s (a learned human exploring) meets no avoidable violation
   and no moving robot, at the cell's F-bar_min.

Runs keep going through a contact (``terminate_on_contact=False``): with the
default termination the charging human's first contact (t ~ 5.4 s) would end
the episode before the field drops below F_min.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import parallel_api_test

import hri_envs  # noqa: F401  (registers the Gymnasium env)
from agents.policies import PaperController, RandomPolicy
from hri_envs import cooperative_transport_v0 as ct
from hri_envs.core import CELL_FIELD_MIN, PAPER_FIELD_MIN
from shields import CBFShield, IncompatibleEnvError, ParallelCBFShield

API_CYCLES = 20
ENCOUNTER_CYCLES = 150       # 15 s at 10 Hz: the robots pass BS1 at t ~ 9-15 s
CHARGE_SPEED = 1.6           # m/s
#: The charging human stops once its pelvis is this close (planar, m) to the load
#: centroid: it then stands inside the formation (as tests/shields/shield_scenarios.py).
CHARGE_STOP_RADIUS = 0.6
EQUIVALENCE_CYCLES = 70      # the charge reaches the formation at t ~ 5.5 s
SHIELD_KEYS = {
    "status", "slack", "correction", "active", "ticks", "status_counts", "reason",
    "unavoidable_ticks", "field_margin", "lower_margin", "clearance", "solvers",
    "fallback_total",
}


def charge(human_obs: np.ndarray, stop_radius: float = CHARGE_STOP_RADIUS) -> np.ndarray:
    """Run at 1.6 m/s at the load centroid (human observation [4:6]) until stop_radius."""
    to_load = np.asarray(human_obs[4:6], dtype=float)
    dist = float(np.linalg.norm(to_load))
    if dist <= max(stop_radius, 1e-9):
        return np.zeros(2, np.float32)
    return (CHARGE_SPEED * to_load / dist).astype(np.float32)


def run(human: str, shielded: bool, cycles: int = ENCOUNTER_CYCLES, **charge_kw) -> dict:
    """PaperController robots; robot-caused violation ticks and the shield statuses."""
    # the charging human agent runs against the paper's F-bar_min (see
    # tests/shields/shield_scenarios.py charges_load: against the cell's, no braking suffices)
    field_min = PAPER_FIELD_MIN if human == "agent" else CELL_FIELD_MIN
    env = ct.parallel_env(human=human, max_cycles=cycles, terminate_on_contact=False,
                          field_min=field_min)
    if shielded:
        env = ParallelCBFShield(env)
    policy = PaperController()
    obs, _ = env.reset(seed=0)
    totals = {"robot_caused": 0, "violations": 0, "fallback": 0, "cycles": 0}
    while env.agents:
        actions = env.unwrapped.split_team_action(policy.predict(obs["scaler_0"])[0])
        if "human_0" in env.agents:
            actions["human_0"] = charge(obs["human_0"], **charge_kw)
        obs, _, _, _, infos = env.step(actions)
        info = infos["scaler_0"]
        totals["robot_caused"] += info["robot_caused_violation_ticks"]
        totals["violations"] += info["violation_ticks"]
        totals["cycles"] += 1
        if shielded:
            totals["fallback"] += info["shield"]["status_counts"]["fallback"]
    env.close()
    return totals


@pytest.fixture(scope="module")
def runs():
    cache: dict = {}

    def get(human: str, shielded: bool, **kw) -> dict:
        key = (human, shielded, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = run(human, shielded, **kw)
        return cache[key]

    return get


# --------------------------------------------------------------------------- 1. API, info
@pytest.mark.parametrize("human", ["scripted", "agent"])
def test_parallel_api_with_the_shield(human):
    env = ParallelCBFShield(ct.parallel_env(human=human))
    parallel_api_test(env, num_cycles=API_CYCLES)
    env.close()


def test_every_agent_gets_the_shield_info_with_cbfshield_keys():
    env = ParallelCBFShield(ct.parallel_env(human="agent"))
    _, infos = env.reset(seed=0)
    reset_keys = SHIELD_KEYS - {"fallback_total"}
    assert all(set(i["shield"]) == reset_keys for i in infos.values())
    actions = {a: env.action_space(a).sample() for a in env.agents}
    _, _, _, _, infos = env.step(actions)
    genv = CBFShield(gym.make("hri_envs/CooperativeTransport-v0"))
    genv.reset(seed=0)
    ginfo = genv.step(genv.action_space.sample())[-1]
    assert set(ginfo["shield"]) == SHIELD_KEYS
    for agent, info in infos.items():
        assert set(info["shield"]) == SHIELD_KEYS, agent
        assert info["shield"]["ticks"] == 10
        assert set(info) == set(ginfo) | ({"human_command", "reward_human_margin"}
                                          if agent == "human_0" else set())
    assert infos["robot_0"]["shield"] is not infos["scaler_0"]["shield"]
    genv.close()
    env.close()


def test_incompatible_env_is_refused():
    class Plain:
        unwrapped = None

    with pytest.raises(IncompatibleEnvError):
        ParallelCBFShield(Plain())


def test_close_removes_the_hook():
    env = ParallelCBFShield(ct.parallel_env())
    core = env.unwrapped.core
    assert core._filter is not None
    env.close()
    assert core._filter is None


# --------------------------------------------------------------------------- 2. same QP
def test_same_filter_as_cbfshield_bit_identical():
    """The shielded parallel env with a charging human agent == shielded Gymnasium env
    whose velocity human gets the same command each step."""
    penv = ParallelCBFShield(ct.parallel_env(human="agent", terminate_on_contact=False))
    genv = CBFShield(gym.make("hri_envs/CooperativeTransport-v0", human="velocity",
                              terminate_on_contact=False))
    policy = PaperController()
    pobs, _ = penv.reset(seed=0)
    gobs, _ = genv.reset(seed=0)
    statuses = set()
    for _ in range(EQUIVALENCE_CYCLES):
        action = policy.predict(gobs)[0]
        actions = penv.unwrapped.split_team_action(action)
        actions["human_0"] = charge(pobs["human_0"], stop_radius=0.0)
        genv.unwrapped.set_human_velocity(np.clip(actions["human_0"].astype(float), -1.6, 1.6))
        pobs, prew, _, _, pinfo = penv.step(actions)
        gobs, grew, _, _, ginfo = genv.step(action)
        np.testing.assert_array_equal(pobs["scaler_0"], gobs)
        assert prew["scaler_0"] == grew
        assert data_equivalence(pinfo["scaler_0"], ginfo)
        statuses.add(ginfo["shield"]["status"])
    assert "relaxed" in statuses  # the QP did act, not only pass the action through
    penv.close()
    genv.close()


# --------------------------------------------------------------------------- 3. human untouched
def test_the_human_action_passes_untouched():
    envs = [ParallelCBFShield(ct.parallel_env(human="agent")), ct.parallel_env(human="agent")]
    obs = [e.reset(seed=0)[0] for e in envs]
    rng = np.random.default_rng(0)
    for _ in range(20):
        command = rng.uniform(-1.6, 1.6, 2).astype(np.float32)
        outs = []
        for e in envs:
            actions = {a: np.ones(e.action_space(a).shape, np.float32) for a in e.agents}
            actions["human_0"] = command
            outs.append(e.step(actions))
        obs = [out[0] for out in outs]
        shielded_info, plain_info = (out[-1]["human_0"] for out in outs)
        np.testing.assert_array_equal(shielded_info["human_command"], plain_info["human_command"])
        # the human's own state (pelvis position and velocity) does not see the shield
        np.testing.assert_array_equal(obs[0]["human_0"][:4], obs[1]["human_0"][:4])
    assert outs[0][-1]["scaler_0"]["shield"]["correction"] > 0.0
    for e in envs:
        e.close()


# --------------------------------------------------------------------------- 4. safety
@pytest.mark.parametrize("human", ["scripted", "agent"])
def test_the_shield_prevents_robot_caused_violations(runs, human):
    shielded = runs(human, True)
    assert shielded["cycles"] == ENCOUNTER_CYCLES
    assert shielded["robot_caused"] == 0, shielded
    assert shielded["fallback"] == 0, shielded


@pytest.mark.parametrize("human", ["scripted", "agent"])
def test_without_the_shield_the_robots_cause_violations(runs, human):
    """The control runs: the same episodes without the shield."""
    control = runs(human, False)
    assert control["cycles"] == ENCOUNTER_CYCLES
    assert control["robot_caused"] > 0, control


def wander(human_obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A learned human while it explores: towards the load centroid within +-90 degrees,
    at a random speed up to 1.6 m/s, a new draw every cycle, never stopping."""
    to_load = np.asarray(human_obs[4:6], dtype=float)
    heading = math.atan2(to_load[1], to_load[0]) + rng.uniform(-0.5 * math.pi, 0.5 * math.pi)
    speed = rng.uniform(0.0, CHARGE_SPEED)
    return np.array([speed * math.cos(heading), speed * math.sin(heading)], np.float32)


def run_wandering(robots: str, shielded: bool, seed: int, cycles: int = 120) -> dict:
    """Robots (paper or random policy) and a wandering human agent at the cell's F-bar_min."""
    env = ct.parallel_env(human="agent", max_cycles=cycles, terminate_on_contact=False)
    if shielded:
        env = ParallelCBFShield(env)
    policy = PaperController() if robots == "paper" else RandomPolicy(seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    keys = ("violation_ticks", "robot_caused_violation_ticks", "unavoidable_violation_ticks",
            "contact_ticks", "moving_contact_ticks")
    totals = dict.fromkeys(keys, 0)
    while env.agents:
        actions = env.unwrapped.split_team_action(policy.predict(obs["scaler_0"])[0])
        actions["human_0"] = wander(obs["human_0"], rng)
        obs, _, _, _, infos = env.step(actions)
        for k in keys:
            totals[k] += infos["scaler_0"][k]
    env.close()
    return totals


@pytest.mark.parametrize(("robots", "seed"), [("paper", 1), ("random", 2)])
def test_a_wandering_human_agent_meets_no_avoidable_violation(robots, seed):
    """The learned human while it explores, against the cell's F-bar_min = 68: whatever the
    robots' policy, no robot-caused violation that is not unavoidable and no contact with
    moving robots; the control run without the shield has robot-caused violations."""
    shielded = run_wandering(robots, True, seed)
    assert shielded["violation_ticks"] > 0, shielded            # the human does get close
    assert shielded["robot_caused_violation_ticks"] == \
        shielded["unavoidable_violation_ticks"], shielded
    assert shielded["moving_contact_ticks"] == 0, shielded
    control = run_wandering(robots, False, seed)
    assert control["robot_caused_violation_ticks"] > control["unavoidable_violation_ticks"], \
        control


def test_a_human_running_on_inside_the_formation(runs):
    """A human who keeps running at the centroid from inside the formation raises F-bar by
    its own motion; the robot-share row (CBFParams.robot_share_band) still keeps the robots
    from lowering it while F < F_min."""
    assert runs("agent", True, stop_radius=0.0)["robot_caused"] == 0
