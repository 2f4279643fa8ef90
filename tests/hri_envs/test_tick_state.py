"""hri_envs.tick_state: the compiled FK -> pose -> reference -> CLIK chain of a tick
equals the four separate calls bit for bit, and leaves what they do otherwise to them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hri_envs.core import TransportCore
from hri_envs.errors import ConfigurationError
from hri_envs.kinematics import forward_kinematics
from hri_envs.task import analytic_pose, scaled_reference
from hri_envs.tick_state import TickKinematics


@pytest.fixture(scope="module")
def core():
    core = TransportCore(human="none")
    yield core
    core.close()


def separate_calls(core, q, qd, c, c_dot):
    kin = forward_kinematics(q, qd)
    pose = analytic_pose(kin.ee_pos, kin.ee_rot, kin.ee_jacobian, kin.ee_jdqd, qd,
                         core.rot_ref)
    terms = core.clik(pose, scaled_reference(core.trajectory, c, c_dot), q, qd)
    err = terms.error.reshape(-1, 6)
    return (kin, pose, terms, float(np.abs(qd).max()), float(np.abs(err[:, :3]).max()),
            float(np.abs(err[:, 3:]).max()))


def differing_fields(got, want) -> list[str]:
    names = []
    for a, b in zip(got[:3], want[:3], strict=True):
        names += [f.name for f in dataclasses.fields(b)
                  if not np.array_equal(getattr(a, f.name), getattr(b, f.name))]
    return names + [f"scalar {k}" for k in range(3, 6) if got[k] != want[k]]


def scaling_states(traj, rng):
    """c before, on and after every leg's start and end and inside the legs and rests."""
    edges = [*traj._start_list, *traj._end_list, 0.0, traj.duration]
    cs = [e + d for e in edges for d in (-1e-9, 0.0, 1e-9)]
    cs += list(rng.uniform(0.0, traj.duration + 2.0, 40))
    return [max(c, 0.0) for c in cs]


def test_the_chain_equals_the_separate_calls_bit_for_bit(core):
    rng = np.random.default_rng(3)
    chain = TickKinematics(core.trajectory, core.clik, core.rot_ref)
    cs = scaling_states(core.trajectory, rng)
    for k, c in enumerate(cs):
        q = core.q0 + rng.normal(0.0, 0.3, core.q0.shape)
        qd = rng.normal(0.0, 1.0, core.q0.shape) * (k % 5 != 0)  # some at rest
        c_dot = (0.0, 1.0, rng.uniform())[k % 3]
        got = chain(q, qd, c, c_dot)
        assert got is not None
        assert differing_fields(got, separate_calls(core, q, qd, c, c_dot)) == [], c


def test_the_comparison_sees_one_ulp(core):
    # control: the bit-for-bit check above would see a chain that is off by one ulp in c
    rng = np.random.default_rng(4)
    chain = TickKinematics(core.trajectory, core.clik, core.rot_ref)
    q, qd = core.q0 + rng.normal(0.0, 0.3, core.q0.shape), rng.normal(0.0, 1.0, (3, 8))
    c = core.trajectory._start_list[0] + 1.0  # inside the first leg
    got = chain(q, qd, np.nextafter(c, np.inf), 1.0)
    assert "a" in differing_fields(got, separate_calls(core, q, qd, c, 1.0))


@pytest.mark.parametrize("which", ["q", "qd"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_state_that_is_not_finite_is_left_to_the_separate_calls(core, which, bad):
    chain = TickKinematics(core.trajectory, core.clik, core.rot_ref)
    q, qd = core.q0.copy(), np.zeros_like(core.q0)
    (q if which == "q" else qd)[1, 4] = bad
    assert chain(q, qd, 1.0, 1.0) is None
    with pytest.raises(ConfigurationError, match=f"{which} contains NaN or inf"):
        separate_calls(core, q, qd, 1.0, 1.0)


@pytest.mark.parametrize("shape", [(3, 7), (2, 8), (24,)])
def test_other_shapes_are_left_to_the_separate_calls(core, shape):
    chain = TickKinematics(core.trajectory, core.clik, core.rot_ref)
    good = np.zeros((3, 8))
    assert chain(np.zeros(shape), good, 1.0, 1.0) is None
    assert chain(core.q0, np.zeros(shape), 1.0, 1.0) is None
    if shape[-1] != 8:  # (forward kinematics takes any number of robots)
        with pytest.raises(ConfigurationError, match="must have shape"):
            separate_calls(core, np.zeros(shape), np.zeros(shape), 1.0, 1.0)


@pytest.mark.parametrize("c, c_dot", [(np.nan, 1.0), (1.0, np.inf)])
def test_a_scaling_state_that_is_not_finite_is_left_to_the_separate_calls(core, c, c_dot):
    chain = TickKinematics(core.trajectory, core.clik, core.rot_ref)
    assert chain(core.q0, np.zeros((3, 8)), c, c_dot) is None


def test_the_env_ticks_the_same_through_the_separate_calls(monkeypatch):
    # the core's other branch (NaN, a singular Jacobian) gives the same records
    def run():
        core = TransportCore(fidelity="ideal")
        try:
            records = [core.reset(np.random.default_rng(0))]
            records += [core.tick(0.3, np.full((3, 8), 0.05)) for _ in range(40)]
            return records, core.q.copy()
        finally:
            core.close()

    fused, q_fused = run()
    monkeypatch.setattr(TickKinematics, "__call__", lambda self, *a: None)
    separate, q_separate = run()
    np.testing.assert_array_equal(q_fused, q_separate)
    for a, b in zip(fused, separate, strict=True):
        for f in ("safety_field", "tracking_error_pos", "tracking_error_rot", "c", "c_dot"):
            assert getattr(a, f) == getattr(b, f), f


def test_a_new_plan_gets_a_new_chain():
    core = TransportCore(human="none")
    try:
        core.reset(np.random.default_rng(0))
        first = core._tick_kinematics
        core.tick(0.0, np.zeros((3, 8)))
        assert core._tick_kinematics is first  # kept while the plan is the same
        traj = core.trajectory
        core.trajectory = type(traj)(traj.sigma_start + 0.01, traj.moves,
                                     initial_rest=traj._start_list[0])
        core.tick(0.0, np.zeros((3, 8)))
        assert core._tick_kinematics is not first
        want = separate_calls(core, core.q, core.qd, core.c, core.c_dot)
        assert np.array_equal(core._clik.sigma, want[2].sigma)
        assert np.array_equal(core._clik.error, want[2].error)
    finally:
        core.close()


def test_new_gains_for_the_law_get_a_new_chain():
    from hri_envs.clik import ClikGains

    core = TransportCore(human="none")
    try:
        core.reset(np.random.default_rng(0))
        first = core._tick_kinematics
        core.clik.gains = ClikGains(k_p=2.0 * core.clik.gains.k_p)
        core.tick(0.0, np.zeros((3, 8)))
        assert core._tick_kinematics is not first
        want = separate_calls(core, core.q, core.qd, core.c, core.c_dot)
        assert differing_fields(
            (core.kin, core.pose, core._clik, core.max_joint_speed, *core._tracking_max),
            want) == []
    finally:
        core.close()
