"""SSMShield and ParallelSSMShield on the envs: the ecosystem's checkers, the CBF shield's
report keys, copies and specs, and the separation kept where the unshielded run breaks it."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test
from test_wrapper_conformance import checker_warnings_as_errors

import hri_envs  # noqa: F401  (registers the ids)
from agents.policies import PaperController
from hri_envs import cooperative_transport_v0 as ct
from hri_envs.transport_env import CooperativeTransportEnv
from shields import CBFShield, IncompatibleEnvError, ParallelSSMShield, SSMParams, SSMShield
from shields.ssm import SSM_INFO_KEYS

ENV_ID = "hri_envs/CooperativeTransport-v0"
SEED_CYCLES = 12
PUSH = np.concatenate([[1.0], np.full(24, 0.5)]).astype(np.float32)


def test_gymnasium_check_env_passes() -> None:
    env = SSMShield(gym.make(ENV_ID))
    with checker_warnings_as_errors():
        gym_check_env(env)
    env.close()


def test_pettingzoo_parallel_api_and_seed_tests_pass() -> None:
    parallel_api_test(ParallelSSMShield(ct.parallel_env(human="agent", max_cycles=SEED_CYCLES)),
                      num_cycles=SEED_CYCLES)
    parallel_seed_test(
        lambda: ParallelSSMShield(ct.parallel_env(human="agent", max_cycles=SEED_CYCLES)),
        num_cycles=SEED_CYCLES)


def test_the_report_has_the_cbf_shields_keys_and_filters_every_tick() -> None:
    cbf, ssm = CBFShield(gym.make(ENV_ID)), SSMShield(gym.make(ENV_ID))
    for env in (cbf, ssm):
        env.reset(seed=0)
    _, cbf_info = cbf.reset(seed=0)
    _, ssm_info = ssm.reset(seed=0)
    assert set(cbf_info["shield"]) | set(SSM_INFO_KEYS) == set(ssm_info["shield"])
    _, _, _, _, cbf_info = cbf.step(PUSH)
    _, _, _, _, info = ssm.step(PUSH)
    assert set(cbf_info["shield"]) | set(SSM_INFO_KEYS) == set(info["shield"])
    shield = info["shield"]
    assert shield["ticks"] == info["control_ticks"] == 10
    assert shield["status"] in ("optimal", "stopped") and shield["correction"] > 0
    assert info["c_dot"] <= 1.0 + 1e-9                     # c_ddot pushed, c_dot clamped
    # delta_u is zeroed: the robots follow the plan (tracking within a millimetre)
    assert info["tracking_error_pos"] < 1e-3
    for env in (cbf, ssm):
        env.close()


def test_a_parallel_shield_filters_the_team_and_passes_the_human() -> None:
    env = ParallelSSMShield(ct.parallel_env(human="agent"))
    _, infos = env.reset(seed=0)
    actions = {a: np.full(env.action_space(a).shape, 0.5, np.float32) for a in env.agents}
    _, _, _, _, infos = env.step(actions)
    assert all("shield" in i and "separation" in i["shield"] for i in infos.values())
    assert env.unwrapped.core._filter is env._hook
    env.close()


def test_spec_copies_and_bad_envs() -> None:
    env = SSMShield(gym.make(ENV_ID, policy_hz=20.0), human_speed_mode="measured")
    remade = gym.make(env.spec)
    assert isinstance(remade, SSMShield) and remade.params.human_speed_mode == "measured"
    env.reset(seed=0)
    twin = copy.deepcopy(env)
    assert twin.unwrapped.core._filter is twin._hook
    out, twin_out = env.step(PUSH), twin.step(PUSH)
    np.testing.assert_array_equal(out[0], twin_out[0])
    assert out[4]["shield"] == twin_out[4]["shield"]
    for e in (env, remade, twin):
        e.close()
    with pytest.raises(IncompatibleEnvError):
        SSMShield(gym.make("CartPole-v1"))
    with pytest.raises(TypeError, match="unknown SSMParams"):
        SSMShield(gym.make(ENV_ID), human_sped=1.0)
    with pytest.raises(TypeError, match="either params"):
        SSMShield(gym.make(ENV_ID), SSMParams(), intrusion=0.85)


def first_encounter(shielded: bool, **env_kwargs) -> dict[str, float]:
    env = CooperativeTransportEnv(policy_hz=10.0, max_episode_time=16.0,
                                  terminate_on_contact=False, **env_kwargs)
    if shielded:
        env = SSMShield(env)
    policy = PaperController()
    obs, _ = env.reset(seed=0)
    totals = {"ssm_violation_ticks": 0, "min_margin": np.inf, "min_distance": np.inf,
              "slowed": 0.0, "stopped": 0}
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        done = term or trunc
        totals["ssm_violation_ticks"] += info["ssm_violation_ticks"]
        totals["min_margin"] = min(totals["min_margin"], info["ssm_margin"])
        totals["min_distance"] = min(totals["min_distance"], info["min_distance"])
        totals["slowed"] += float(info["c_dot"] < 0.99)
        if shielded:
            totals["stopped"] += info["shield"]["status_counts"]["stopped"]
    env.close()
    return totals


def test_the_ssm_shield_keeps_the_separation_the_unshielded_run_breaks() -> None:
    """The first transport passing the human at BS1 (t ~ 9-16 s): behind SSMShield no
    tick has min_distance < S_p and the plan slows; unshielded (the control) hundreds do."""
    shielded, bare = first_encounter(True), first_encounter(False)
    assert bare["ssm_violation_ticks"] > 100 and bare["min_margin"] < -1.0
    assert shielded["ssm_violation_ticks"] == 0 and shielded["min_margin"] >= 0.0
    assert shielded["slowed"] > 0 and shielded["min_distance"] > bare["min_distance"]


def test_the_compiled_filter_decides_as_the_numpy_reference_on_every_tick() -> None:
    """SSMFilter's compiled brake and least clearance (backend="numba", the default)
    against the numpy reference on the same states of a run in which the person comes
    within S_p: the same status, reason and active bounds, the same command to rounding."""
    from shields import SSMFilter
    from shields.clearance import clearances, min_clearance

    fast, ref = SSMFilter(), SSMFilter(backend="numpy")
    seen = {"stopped": 0, "ssm_speed": 0, "near": 0}

    def both(state, c_ddot, delta_u):
        a, b = fast.filter(state, c_ddot, delta_u), ref.filter(state, c_ddot, delta_u)
        ra, rb = a.report, b.report
        assert (ra.status, ra.reason, ra.active) == (rb.status, rb.reason, rb.active)
        assert a.command.c_ddot == pytest.approx(b.command.c_ddot, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(a.command.delta_u, b.command.delta_u, rtol=0, atol=1e-12)
        for name in ("clearance", "separation", "stop_time", "c_dot_allowed"):
            assert getattr(ra, name) == pytest.approx(getattr(rb, name), rel=1e-9), name
        clr = clearances(state)
        assert min_clearance(state) == pytest.approx(clr.minimum(), rel=1e-12, abs=1e-15)
        seen["stopped"] += ra.status == "stopped"
        seen["ssm_speed"] += "ssm_speed" in ra.active
        seen["near"] += ra.clearance < 1.0
        return a.command

    env = CooperativeTransportEnv(policy_hz=100.0, max_episode_time=45.0,
                                  terminate_on_contact=False, fidelity="ideal")
    env.core.set_control_filter(both)
    policy = PaperController()
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step(policy.predict(obs)[0])
        done = term or trunc
    env.close()
    # the control: the run reached the stop, the speed cap and the person's vicinity
    assert min(seen.values()) > 10, seen
