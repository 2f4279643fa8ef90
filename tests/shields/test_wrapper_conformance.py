"""The shield wrappers against the ecosystem's own checkers and habits (issue 15).

Gymnasium's ``check_env`` and PettingZoo's seed tests (``info`` a pure function of
the seed and the actions), SB3's ``check_env`` with its render check (close, then
reset), ``gym.make(wrapper.spec)``, the registered shielded id, copies (pickle,
deepcopy, cloudpickle) and the absence of a reference cycle.
"""

from __future__ import annotations

import contextlib
import copy
import gc
import pickle
import warnings
from collections.abc import Iterator

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo.test import parallel_seed_test, seed_test
from pettingzoo.utils.conversions import parallel_to_aec

import hri_envs  # noqa: F401  (registers the ids)
from hri_envs import cooperative_transport_v0 as ct
from hri_envs.errors import HeadlessGuiWarning
from hri_envs.sim import is_connected
from shields import CBFShield, ParallelCBFShield, SafetyFilter
from shields.wrappers import TIMING_KEYS

ENV_ID = "hri_envs/CooperativeTransport-v0"
SHIELDED_ID = "hri_envs/CooperativeTransportShielded-v0"
SEED_CYCLES = 12
TICKS_PER_STEP = 10  # 100 Hz control, 10 Hz policy
#: c_ddot = +1 (10 s/s^2) from c_dot = 1 for a 0.1 s step: c_dot 2 unfiltered; the
#: shield's scaling row (32) keeps c_dot <= 1.
PUSH = np.concatenate([[1.0], np.zeros(24)]).astype(np.float32)
C_DOT_TOL = 1e-9
COPIES = {
    "pickle": lambda e: pickle.loads(pickle.dumps(e)),
    "deepcopy": copy.deepcopy,
    "cloudpickle": lambda e: cloudpickle.loads(cloudpickle.dumps(e)),
}


@contextlib.contextmanager
def checker_warnings_as_errors() -> Iterator[None]:
    """Every warning is an error, except the two the checkers cannot avoid here: a
    wrapped env (check_env recommends checking env.unwrapped) and the headless GUI."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version")
        warnings.filterwarnings("ignore", category=HeadlessGuiWarning)
        yield


def wrappers(env) -> Iterator:
    while True:
        yield env
        if not hasattr(env, "env"):
            return
        env = env.env


def n_shields(env) -> int:
    return sum(isinstance(w, CBFShield) for w in wrappers(env))


# --------------------------------------------------------------------------- checkers
@pytest.mark.parametrize("make", [
    pytest.param(lambda: CBFShield(gym.make(ENV_ID)), id="CBFShield"),
    pytest.param(lambda: gym.make(SHIELDED_ID), id="shielded-id"),
])
def test_gymnasium_check_env_passes_with_default_arguments(make):
    """Default arguments: the render check makes render_mode='human' (headless here)."""
    env = make()
    with checker_warnings_as_errors():
        gym_check_env(env)
    env.close()


@pytest.mark.parametrize("human", ["scripted", "agent"])
def test_pettingzoo_parallel_seed_test_passes(human):
    parallel_seed_test(
        lambda: ParallelCBFShield(ct.parallel_env(human=human, max_cycles=SEED_CYCLES)),
        num_cycles=SEED_CYCLES,
    )


def test_pettingzoo_aec_seed_test_passes():
    seed_test(lambda: parallel_to_aec(ParallelCBFShield(ct.parallel_env(
        human="agent", max_cycles=SEED_CYCLES))), num_cycles=SEED_CYCLES)


def test_sb3_check_env_with_the_render_check_keeps_the_shield():
    """SB3 closes the env in its render check and then resets and steps it."""
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = CBFShield(gym.make(ENV_ID, render_mode="rgb_array"))
    sb3_checker.check_env(env, warn=True, skip_render_check=False)
    env.reset(seed=0)
    _, _, _, _, info = env.step(PUSH)
    assert info["shield"]["ticks"] == TICKS_PER_STEP
    assert info["c_dot"] <= 1.0 + C_DOT_TOL  # filtered, not only reported
    env.close()


# --------------------------------------------------------------------------- timings
def test_timings_stay_on_the_wrapper_unless_asked_for():
    env = CBFShield(gym.make(ENV_ID))
    _, info = env.reset(seed=0)
    assert not set(TIMING_KEYS) & set(info["shield"])
    _, _, _, _, info = env.step(PUSH)
    assert not set(TIMING_KEYS) & set(info["shield"])
    assert env.timings.ticks == TICKS_PER_STEP
    assert env.timings.filter_time_s >= env.timings.solve_time_s > 0.0
    assert env.timings.filter_time_max_s <= env.timings.filter_time_s
    env.close()

    timed = CBFShield(gym.make(ENV_ID), timings=True)
    _, info = timed.reset(seed=0)
    assert info["shield"]["solve_time_s"] == 0.0
    _, _, _, _, info = timed.step(PUSH)
    assert info["shield"]["filter_time_s"] == pytest.approx(timed.timings.filter_time_s)
    timed.close()


# --------------------------------------------------------------------------- cycles
@pytest.mark.parametrize("make", [
    pytest.param(lambda: CBFShield(gym.make(ENV_ID)), id="CBFShield"),
    pytest.param(lambda: gym.make(SHIELDED_ID), id="shielded-id"),
    pytest.param(lambda: ParallelCBFShield(ct.parallel_env(human="agent")), id="parallel"),
])
def test_dropping_an_unclosed_shielded_env_frees_its_client_at_once(make):
    """No reference cycle: reference counting alone frees the env (gc disabled)."""
    env = make()
    env.reset(seed=0)
    client = env.unwrapped.core.sim.client_id
    gc.collect()
    gc.disable()
    try:
        del env
        assert not is_connected(client)
    finally:
        gc.enable()


def test_a_dropped_wrapper_leaves_its_env_filtered():
    inner = gym.make(ENV_ID)
    shield = CBFShield(inner)
    shield.reset(seed=0)
    del shield
    _, _, _, _, info = inner.step(PUSH)
    assert info["c_dot"] <= 1.0 + C_DOT_TOL
    inner.close()


def test_close_removes_the_hook_and_reset_reinstalls_it():
    env = CBFShield(gym.make(ENV_ID))
    core = env.unwrapped.core
    env.close()
    assert core._filter is None
    env.reset(seed=0)
    assert core._filter is env._hook
    env.close()


# --------------------------------------------------------------------------- specs, ids
def test_gym_make_of_the_wrapper_spec_rebuilds_the_shield():
    env = CBFShield(gym.make(ENV_ID, policy_hz=20.0), gamma_F=0.3)
    remade = gym.make(env.spec)
    assert isinstance(remade, CBFShield) and n_shields(remade) == 1
    assert remade.params.gamma_F == 0.3
    assert remade.unwrapped.core.rates.policy_hz == 20.0
    env.close()
    remade.close()


def test_the_shielded_id_is_shielded_once_also_when_remade():
    env = gym.make(SHIELDED_ID, policy_hz=20.0)
    assert n_shields(env) == 1
    env.reset(seed=0)
    _, _, _, _, info = env.step(PUSH)
    assert "shield" in info and info["c_dot"] <= 1.0 + C_DOT_TOL
    remade = gym.make(env.spec)
    assert n_shields(remade) == 1
    assert remade.unwrapped.core.rates.policy_hz == 20.0
    env.close()
    remade.close()


# --------------------------------------------------------------------------- copies
@pytest.mark.parametrize("copy_fn", COPIES.values(), ids=COPIES.keys())
def test_a_copied_shielded_env_is_independent_shielded_and_in_the_same_state(copy_fn):
    env = CBFShield(gym.make(ENV_ID))
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    twin = copy_fn(env)
    core, twin_core = env.unwrapped.core, twin.unwrapped.core
    assert twin_core.sim.client_id != core.sim.client_id
    assert twin_core._filter is twin._hook and core._filter is env._hook
    action = np.full(25, 0.2, np.float32)
    for _ in range(2):
        out, twin_out = env.step(action), twin.step(action)
        np.testing.assert_array_equal(out[0], twin_out[0])
        assert out[4]["shield"] == twin_out[4]["shield"]
    twin.step(PUSH)  # moves the twin only
    assert twin_core.c_dot <= 1.0 + C_DOT_TOL
    assert not np.array_equal(twin_core.q, core.q)
    twin.close()
    env.step(action)  # closing the twin leaves the original running
    env.close()


def test_a_copy_of_an_env_keeps_a_filter_installed_by_hand():
    """Only a wrapper's own hook stays behind (the copied wrapper reinstalls it); a
    filter installed directly is copied along, never silently dropped."""
    env = gym.make(ENV_ID)
    env.unwrapped.set_control_filter(SafetyFilter().control_hook)
    env.reset(seed=0)
    twin = copy.deepcopy(env)
    assert twin.unwrapped.core._filter is not None
    _, _, _, _, info = twin.step(PUSH)
    assert info["c_dot"] <= 1.0 + C_DOT_TOL
    bare = copy.deepcopy(CBFShield(gym.make(ENV_ID)).unwrapped)
    assert bare.core._filter is None  # the wrapper's hook stays with the wrapper
    for e in (env, twin, bare):
        e.close()


@pytest.mark.parametrize("copy_fn", COPIES.values(), ids=COPIES.keys())
def test_a_copied_parallel_shield_is_independent_and_shielded(copy_fn):
    env = ParallelCBFShield(ct.parallel_env(human="agent"))
    env.reset(seed=0)
    actions = {a: np.full(env.action_space(a).shape, 0.3, np.float32) for a in env.agents}
    env.step(actions)
    twin = copy_fn(env)
    assert twin.unwrapped.core._filter is twin._hook
    out, twin_out = env.step(actions), twin.step(actions)
    for agent in env.agents:
        np.testing.assert_array_equal(out[0][agent], twin_out[0][agent])
    twin.close()
    env.step(actions)
    env.close()
