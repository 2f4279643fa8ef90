"""The robust shield behind a person tracker (issue 18; docs/SHIELD.md G).

- At the tracker's declared bounds, ``CBFShield(env, robust=True)`` has no robot-caused
  violation and no contact with moving robots on the true human; the control: the
  present shield reading the same tracker has robot-caused violations there.
- With perfect perception ``robust=True`` is the present shield, bit for bit, and
  ``perception=Perception()`` is no perception argument at all.
- Both wrappers take ``robust``; envs that declare no bounds are refused.

The fast tier is one stress scenario each way; ``-m slow`` adds the others.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from shield_scenarios import SCENARIOS, run_episode

from hri_envs import Perception, cooperative_transport_v0
from hri_envs.transport_env import CooperativeTransportEnv
from shields import CBFShield, IncompatibleEnvError, ParallelCBFShield, ShieldConfigError
from shields.robust import RobustFields

#: The grid's worst tracker: 150 ms, 2 cm, 30 Hz, 5 % drops (benchmarks/bench_perception.py).
TRACKER = Perception(latency=0.15, noise=0.02, drop_rate=0.05, rate_hz=30.0)
FAST = ["chases"]
SLOW = ["crosses", "stands_on_path", "walks_up", "default"]


def episode(name: str, robust: bool, perception: Perception = TRACKER):
    sc = SCENARIOS[name](0)
    sc = replace(sc, env_kwargs={**sc.env_kwargs, "perception": perception})
    return run_episode(sc, "paper", 0, shielded=True, robust=robust)


@pytest.mark.parametrize("name", [*FAST, *(pytest.param(n, marks=pytest.mark.slow)
                                          for n in SLOW)])
def test_the_robust_shield_holds_at_the_declared_bounds(name):
    ep = episode(name, robust=True)
    assert ep.robot_caused_ticks == 0 and ep.moving_contact_ticks == 0, ep.summary()
    assert not ep.limit_breach, ep.summary()


def test_the_present_shield_reading_the_same_tracker_fails():
    """The control: the same run behind the present shield has robot-caused ticks (the
    human it sees is 150 ms old), so the test above can fail."""
    ep = episode("chases", robust=False)
    assert ep.robot_caused_ticks > 0, ep.summary()


def _infos(make, steps: int = 8) -> list[dict]:
    env = make()
    try:
        out = [env.reset(seed=2)[1]]
        for _ in range(steps):
            out.append(env.step(np.zeros(25, np.float32))[4])
        return out
    finally:
        env.close()


def _same(a: list[dict], b: list[dict]) -> None:
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(np.asarray(x[k], dtype=object),
                                          np.asarray(y[k], dtype=object), err_msg=k)


KW = {"max_episode_time": 1.0, "human_schedule": [(0.0, 2.0, 2.0), (3.0, 3.0, 0.5)]}


def test_with_perfect_perception_robust_is_the_present_shield_bit_for_bit():
    base = _infos(lambda: CBFShield(CooperativeTransportEnv(**KW)))
    _same(base, _infos(lambda: CBFShield(CooperativeTransportEnv(**KW), robust=True)))
    _same(base, _infos(lambda: CBFShield(CooperativeTransportEnv(perception=Perception(), **KW),
                                         robust=True)))


def test_both_wrappers_take_robust():
    env = CBFShield(CooperativeTransportEnv(perception=TRACKER, **KW), robust=True)
    penv = ParallelCBFShield(cooperative_transport_v0.parallel_env(perception=TRACKER),
                             robust=True)
    try:
        assert isinstance(env.filter._fields, RobustFields)
        assert isinstance(penv.filter._fields, RobustFields)
        penv.reset(seed=0)
        actions = {a: np.zeros(penv.action_space(a).shape, np.float32) for a in penv.agents}
        *_, infos = penv.step(actions)
        assert infos["robot_0"]["shield"]["ticks"] == 10
    finally:
        env.close()
        penv.close()


def test_robust_needs_declared_bounds_and_a_bool():
    env = CooperativeTransportEnv(**KW)
    try:
        with pytest.raises(ShieldConfigError, match="robust must be True or False"):
            CBFShield(env, robust="yes")
        env.unwrapped.perception_bounds = None      # an env that declares nothing
        with pytest.raises(IncompatibleEnvError, match="perception bounds"):
            CBFShield(env, robust=True)
    finally:
        env.close()
