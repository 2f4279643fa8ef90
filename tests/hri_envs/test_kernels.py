"""The compiled kernels of hri_envs against their numpy references (~1e-12).

Forward kinematics (hri_envs.kinematics_kernel) over many random configurations and
velocities, well outside the workspace the env visits too; the skeleton pose of one
instant (hri_envs.skeleton_kernel, and ScriptedHuman.state's float path) over whole
schedules, jittered ones, and random pelvis motions through rest.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from hri_envs.cell import WorkCell
from hri_envs.errors import ConfigurationError
from hri_envs.formation import initial_configuration
from hri_envs.human import ScriptedHuman, VelocityHuman
from hri_envs.kinematics import forward_kinematics
from hri_envs.skeleton import HumanBody, _Jet, _pose

Q0, _ = initial_configuration(WorkCell())
RTOL = 1e-12


def assert_same_result(new, ref, rtol=RTOL):
    for f in dataclasses.fields(ref):
        a, b = getattr(new, f.name), getattr(ref, f.name)
        assert a.shape == b.shape, f.name
        scale = np.abs(b).max() + 1e-300
        assert np.abs(a - b).max() <= rtol * scale, f.name


@pytest.mark.parametrize("spread", [0.1, 1.0, 3.0])
def test_compiled_kinematics_matches_numpy(spread):
    rng = np.random.default_rng(int(10 * spread))
    for n in (1, 3, 5):
        for _ in range(30):
            q = np.resize(Q0, (n, 8)) + rng.normal(0.0, spread, (n, 8))
            qd = rng.normal(0.0, 2.0 * spread, (n, 8))
            assert_same_result(forward_kinematics(q, qd),
                               forward_kinematics(q, qd, backend="numpy"))


def test_compiled_kinematics_at_rest_and_qd_none():
    new = forward_kinematics(Q0)
    ref = forward_kinematics(Q0, np.zeros_like(Q0), backend="numpy")
    assert_same_result(new, ref)
    assert not new.seg_v0.any() and not new.seg_jdqd1.any()


def test_unknown_kinematics_backend_is_refused():
    with pytest.raises(ConfigurationError, match="backend"):
        forward_kinematics(Q0, backend="c")


def assert_same_pose(new, ref, rtol=RTOL):
    for name in ("positions", "velocities", "accelerations", "pelvis_xy", "pelvis_velocity"):
        a, b = getattr(new, name), np.asarray(getattr(ref, name))
        assert a.shape == b.shape, name
        assert np.abs(a - b).max() <= rtol * (np.abs(b).max() + 1e-300), name
        assert not a.flags.writeable, name
    assert abs(new.heading - float(ref.heading)) <= rtol * (1.0 + abs(float(ref.heading)))


@pytest.mark.parametrize("jitter", [None, (1.0, 0.3), (3.0, 1.0)])
def test_scripted_state_matches_the_vectorised_states(jitter):
    human = ScriptedHuman(WorkCell().human_schedule())
    if jitter is not None:
        human = human.jittered(np.random.default_rng(4), *jitter)
    times = np.concatenate([np.linspace(-1.0, human.t_end + 2.0, 700), human.schedule[:, 0]])
    batch = human.states(times)
    for k, t in enumerate(times):
        ref = type(batch)(*(np.asarray(getattr(batch, f.name))[k]
                            for f in dataclasses.fields(batch)))
        assert_same_pose(human.state(t), ref)


def test_compiled_pose_matches_numpy_for_random_motions():
    rng = np.random.default_rng(9)
    bodies = (HumanBody(), HumanBody().scaled(1.55), HumanBody().scaled(1.95))
    for k in range(300):
        body = bodies[k % 3]
        xy, vel, acc, jerk = (rng.normal(0.0, s, 2) for s in (3.0, 1.0, 2.0, 5.0))
        if k % 5 == 0:
            vel = np.zeros(2)  # at rest: the amplitude and the phase rate vanish
        heading = _Jet(*rng.normal(0.0, (3.0, 1.0, 2.0)))
        distance = rng.uniform(0.0, 50.0)
        assert_same_pose(_pose(body, xy, vel, acc, jerk, heading, distance),
                         _pose(body, xy, vel, acc, jerk, heading, distance, backend="numpy"))


def test_velocity_human_pose_is_the_compiled_one():
    human = VelocityHuman((1.0, -2.0))
    human.set_velocity(np.array([0.8, 0.3]))
    for _ in range(50):
        human.step(0.01)
        state = human.state()
        assert state.positions.shape == (15, 3) and np.isfinite(state.accelerations).all()


def test_compiled_analytic_pose_and_clik_match_numpy():
    from hri_envs.core import TransportCore
    from hri_envs.task import analytic_pose, scaled_reference

    core = TransportCore(human="none")
    try:
        rng = np.random.default_rng(6)
        for _ in range(200):
            q = core.q0 + rng.normal(0.0, 0.3, core.q0.shape)
            qd = rng.normal(0.0, 1.0, core.q0.shape)
            kin = forward_kinematics(q, qd)
            args = (kin.ee_pos, kin.ee_rot, kin.ee_jacobian, kin.ee_jdqd, qd, core.rot_ref)
            new, ref = analytic_pose(*args), analytic_pose(*args, backend="numpy")
            for name in ("x", "x_dot", "jacobian", "jdqd"):
                a, b = getattr(new, name), getattr(ref, name)
                assert np.abs(a - b).max() <= RTOL * np.abs(b).max(), name
            scaled = scaled_reference(core.trajectory, rng.uniform(0.0, 60.0), rng.uniform())
            # J^+ by Cholesky vs SVD: ~cond(J)^2 x 1e-16
            t_new, t_ref = core.clik(ref, scaled, q, qd), core.clik(ref, scaled, q, qd,
                                                                    backend="numpy")
            for name in ("a", "b", "sigma", "error", "error_dot"):
                a, b = getattr(t_new, name), getattr(t_ref, name)
                assert np.abs(a - b).max() <= 1e-10 * (np.abs(b).max() + 1e-12), name
    finally:
        core.close()


def test_clik_on_a_singular_jacobian_falls_back_to_numpy():
    from hri_envs.core import TransportCore
    from hri_envs.task import AnalyticPose, scaled_reference

    core = TransportCore(human="none")
    try:
        q, qd = core.q0, np.zeros_like(core.q0)
        kin = forward_kinematics(q, qd)
        jac = kin.ee_jacobian.copy()
        jac[0, 5] = jac[0, 4]  # two equal rows: rank 5
        pose = AnalyticPose(np.zeros((3, 6)), np.zeros((3, 6)), jac, np.zeros((3, 6)))
        scaled = scaled_reference(core.trajectory, 1.0, 1.0)
        new = core.clik(pose, scaled, q, qd)
        ref = core.clik(pose, scaled, q, qd, backend="numpy")
        np.testing.assert_array_equal(new.a, ref.a)
        np.testing.assert_array_equal(new.b, ref.b)
    finally:
        core.close()


NO_NUMBA = """
import sys
sys.modules["numba"] = None  # as if numba were not installed
import numpy as np
from hri_envs.core import TransportCore
import shields.field, hri_envs.kinematics, hri_envs.clik, hri_envs.skeleton, hri_envs.sim
assert shields.field._field_kernel is None and hri_envs.kinematics._fk_kernel is None
assert hri_envs.clik._clik_kernel is None and hri_envs.skeleton._pose_kernel is None
core = TransportCore(fidelity="ideal")
core.reset(np.random.default_rng(0))
for _ in range(5):
    record = core.tick(0.0, np.zeros((3, 8)))
print(repr(record.safety_field), repr(record.min_distance), repr(float(core.q.sum())))
"""


def test_without_numba_the_numpy_references_run_the_env():
    import subprocess
    import sys
    from pathlib import Path

    from hri_envs.core import TransportCore

    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", NO_NUMBA], capture_output=True, text=True,
                         cwd=root, check=True, env={**os.environ,
                                                    "PYTHONPATH": str(root)})
    field, distance, q_sum = (float(v) for v in out.stdout.split()[-3:])
    core = TransportCore(fidelity="ideal")
    try:
        core.reset(np.random.default_rng(0))
        for _ in range(5):
            record = core.tick(0.0, np.zeros((3, 8)))
        np.testing.assert_allclose(record.safety_field, field, rtol=1e-12)
        np.testing.assert_allclose(record.min_distance, distance, rtol=1e-12)
        np.testing.assert_allclose(float(core.q.sum()), q_sum, rtol=1e-12)
    finally:
        core.close()
