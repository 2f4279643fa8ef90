"""The URDF's rigid chain (hri_envs.dynamics): its Newton-Euler M(q) and h(q, qd) against
PyBullet's own (calculateMassMatrix, calculateInverseDynamics) and the compiled kernel
against the numpy reference, the fixed children's merge, and the errors."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest

from hri_envs.dynamics import RigidChain, bias, inverse_dynamics, mass_matrix
from hri_envs.dynamics_kernel import mass_and_bias
from hri_envs.errors import ConfigurationError
from hri_envs.robot import DEFAULT_LIMITS, URDF_PATH, RobotDynamicsParams
from hri_envs.sim import ARM_JOINT_NAMES, BulletWorld

RTOL = 1e-12  # relative to the largest entry: both are double-precision recursions
CHAIN = RigidChain.from_urdf(URDF_PATH, ARM_JOINT_NAMES)
KERNEL_ARGS = (CHAIN.rot, CHAIN.pos, CHAIN.axis, CHAIN.prismatic, CHAIN.mass, CHAIN.com,
               CHAIN.inertia, 9.81)


def _states(n: int, seed: int):
    """Random joint states over the whole joint ranges and beyond the speed limits."""
    rng = np.random.default_rng(seed)
    lim = DEFAULT_LIMITS
    for _ in range(n):
        q = rng.uniform(np.maximum(lim.q_min, -4.0), np.minimum(lim.q_max, 4.0))
        yield q, rng.uniform(-1.5, 1.5, 8) * lim.qd_max, rng.uniform(-5.0, 5.0, 8)


def _close(a, b) -> None:
    np.testing.assert_allclose(a, b, rtol=0, atol=RTOL * max(np.abs(b).max(), 1.0))


@pytest.fixture(scope="module")
def bullet():
    """One PyBullet robot (no friction: the chain's h excludes it, as PyBullet's does)."""
    world = BulletWorld(n_robots=1, tau_max=DEFAULT_LIMITS.tau_max, friction=np.zeros(8))
    yield world.robots[0], world.client_id
    world.close()


def test_the_chain_is_pybullets_robot(bullet):
    body, cid = bullet
    for q, qd, qdd in _states(60, seed=0):
        args = q.tolist(), qd.tolist()
        _close(mass_matrix(CHAIN, q),
               np.array(pybullet.calculateMassMatrix(body, args[0], physicsClientId=cid)))
        _close(bias(CHAIN, q, qd), np.array(pybullet.calculateInverseDynamics(
            body, *args, [0.0] * 8, physicsClientId=cid)))
        _close(inverse_dynamics(CHAIN, q, qd, qdd), np.array(
            pybullet.calculateInverseDynamics(body, *args, qdd.tolist(), physicsClientId=cid)))


def test_the_kernel_is_the_reference_for_every_robot_at_once():
    states = list(_states(12, seed=1))
    q = np.array([s[0] for s in states])
    qd = np.array([s[1] for s in states])
    mass, h = mass_and_bias(q, qd, np.zeros(8), *KERNEL_ARGS)
    for k in range(len(states)):
        _close(mass[k], mass_matrix(CHAIN, q[k]))
        _close(h[k], bias(CHAIN, q[k], qd[k]))
    np.testing.assert_array_equal(mass, mass.transpose(0, 2, 1))
    assert (np.linalg.eigvalsh(mass) > 0).all()


def test_gravity_is_the_gradient_of_the_potential_energy():
    """g(q) = dV/dq, V = sum m_k g z_k of the bodies' centres (finite differences): an
    independent check of the chain's frames, centres and masses."""
    def potential(q):
        rot, pos, energy = np.eye(3), np.zeros(3), 0.0
        for k in range(CHAIN.n_joints):
            a = CHAIN.axis[k]
            s = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            angle = 0.0 if CHAIN.prismatic[k] else q[k]
            joint = np.eye(3) + np.sin(angle) * s + (1 - np.cos(angle)) * s @ s
            offset = CHAIN.pos[k] + (CHAIN.rot[k] @ a * q[k] if CHAIN.prismatic[k] else 0.0)
            pos = pos + rot @ offset
            rot = rot @ CHAIN.rot[k] @ joint
            energy += CHAIN.mass[k] * 9.81 * (pos + rot @ CHAIN.com[k])[2]
        return energy

    for q, _, _ in _states(10, seed=2):
        step = 1e-6
        grad = [(potential(q + step * e) - potential(q - step * e)) / (2 * step)
                for e in np.eye(8)]
        np.testing.assert_allclose(bias(CHAIN, q, np.zeros(8)), grad, rtol=0, atol=1e-5)


def test_a_fixed_child_joins_its_parent_body():
    """The tool hangs on the flange by a fixed joint (origin 0.2 m down -z6, turned half
    a turn about x and z): the last body is both, by hand from the URDF's numbers."""
    assert CHAIN.n_joints == 8
    assert CHAIN.mass[-1] == pytest.approx(2.0 + 8.0)
    # flange centre z = 0.02 (2 kg); tool centre 0.1 m from its frame, back towards the
    # flange: z = -0.2 + 0.1 (8 kg)
    np.testing.assert_allclose(CHAIN.com[-1], [0.0, 0.0, (2 * 0.02 + 8 * -0.1) / 10],
                               atol=1e-15)
    d_flange, d_tool = 0.02 + 0.076, -0.1 + 0.076  # the centres from the merged one
    xx = 0.001516666667 + 0.033333333333 + 2 * d_flange**2 + 8 * d_tool**2
    yy = 0.001516666667 + 0.036266666667 + 2 * d_flange**2 + 8 * d_tool**2
    np.testing.assert_allclose(CHAIN.inertia[-1], np.diag([xx, yy, 0.0025 + 0.016266666667]),
                               atol=1e-15)


def test_a_missing_urdf_or_joint_is_named(tmp_path):
    with pytest.raises(ConfigurationError, match="not found"):
        RigidChain.from_urdf(tmp_path / "none.urdf", ARM_JOINT_NAMES)
    with pytest.raises(ConfigurationError, match="lacks joints.*'j7'"):
        RigidChain.from_urdf(URDF_PATH, (*ARM_JOINT_NAMES, "j7"))
    with pytest.raises(ConfigurationError, match="tool_mount.*fixed"):
        RigidChain.from_urdf(URDF_PATH, ("tool_mount",))


@pytest.mark.parametrize("fidelity", ["paper", "ideal"])
def test_the_worlds_dynamics_are_pybullets(fidelity):
    """BulletWorld's M, h and inverse dynamics (the chain, friction F qd added) are the
    numbers of PyBullet's own calls on its robots, in both fidelities."""
    friction = RobotDynamicsParams().viscous_friction
    world = BulletWorld(n_robots=3, tau_max=DEFAULT_LIMITS.tau_max, friction=friction,
                        fidelity=fidelity)
    try:
        cid = world.client_id
        for q, qd, qdd in _states(5, seed=3):
            q3, qd3, qdd3 = (np.tile(x, (3, 1)) + [[0.0], [0.1], [-0.1]] for x in (q, qd, qdd))
            world.reset_robots(q3, qd3)
            mass, h = world.current_dynamics()
            tau = world.inverse_dynamics(q3, qd3, qdd3)
            for r, body in enumerate(world.robots):
                args = q3[r].tolist(), qd3[r].tolist()
                _close(mass[r], np.array(pybullet.calculateMassMatrix(body, args[0],
                                                                      physicsClientId=cid)))
                _close(h[r], np.array(pybullet.calculateInverseDynamics(
                    body, *args, [0.0] * 8, physicsClientId=cid)) + friction * qd3[r])
                _close(tau[r], np.array(pybullet.calculateInverseDynamics(
                    body, *args, qdd3[r].tolist(), physicsClientId=cid)) + friction * qd3[r])
    finally:
        world.close()


def test_the_compiled_computed_torque_is_the_reference_clip():
    """dynamics_kernel.computed_torque: tau = RNE + F qd, clipped, counted, and the
    torque the joints are given (less the friction), as the numpy reference forms them."""
    from hri_envs.dynamics_kernel import computed_torque

    friction, tau_max = RobotDynamicsParams().viscous_friction, DEFAULT_LIMITS.tau_max
    states = list(_states(6, seed=4))
    q, qd = np.array([s[0] for s in states]), np.array([s[1] for s in states])
    qdd = np.array([s[2] for s in states]) * [[1.0], [1.0], [1.0], [40.0], [40.0], [40.0]]
    torques, applied = np.empty(q.shape), np.empty(q.shape)
    saturated = np.ones(q.shape, dtype=np.int64)  # counts add up
    computed_torque(q, qd, qdd, friction, tau_max, *KERNEL_ARGS[:-1], 9.81, torques,
                    saturated, applied)
    tau = np.array([inverse_dynamics(CHAIN, *s) for s in zip(q, qd, qdd, strict=True)])
    tau += friction * qd
    clipped = np.clip(tau, -tau_max, tau_max)
    _close(torques, clipped)
    np.testing.assert_array_equal(saturated, 1 + (np.abs(tau) > tau_max))
    assert (saturated == 1).any() and (saturated == 2).any()  # both cases met
    _close(applied, clipped - friction * qd)
