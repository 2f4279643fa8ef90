"""The paper fidelity's compiled plant (dynamics_kernel.plant_period, BulletWorld's
plant="chain"): PyBullet's own stepping to rounding wherever no contact or joint limit
acts, and PyBullet itself wherever one may (sim_kernels.contact_free, the limit checks)."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest

from hri_envs.dynamics import GRAVITY
from hri_envs.dynamics_kernel import plant_period
from hri_envs.errors import ConfigurationError
from hri_envs.kinematics import forward_kinematics
from hri_envs.robot import DEFAULT_LIMITS, RobotDynamicsParams
from hri_envs.sim import CONTACT_MARGIN, LIMIT_MARGIN, PLANT_SPEED_CAP, BulletWorld
from hri_envs.sim_kernels import contact_free
from hri_envs.transport_env import CooperativeTransportEnv

FRICTION = RobotDynamicsParams().viscous_friction
TAU_MAX = DEFAULT_LIMITS.tau_max
N_STEPS = 10


def _world(plant: str, n_robots: int = 3) -> BulletWorld:
    return BulletWorld(n_robots=n_robots, tau_max=TAU_MAX, friction=FRICTION, plant=plant)


def _states(n: int, seed: int, spacing: float = 6.0):
    """Random states of 3 robots ``spacing`` m apart: arm joints over their ranges (kept
    off the limits), speeds up to half the limits, accelerations that saturate some
    torques."""
    rng = np.random.default_rng(seed)
    lim = DEFAULT_LIMITS
    lo, hi = np.maximum(lim.q_min, -3.0) + 0.05, np.minimum(lim.q_max, 3.0) - 0.05
    for _ in range(n):
        q = rng.uniform(lo, hi, (3, 8))
        q[:, :2] = np.array([[0.0, 0.0], [spacing, 0.0], [0.0, spacing]]) \
            + rng.uniform(-0.5, 0.5, (3, 2))
        qd = rng.uniform(-0.5, 0.5, (3, 8)) * lim.qd_max
        yield q, qd, rng.uniform(-3.0, 3.0, (3, 8)) * rng.choice([1.0, 30.0], (3, 1))


def _frames(q: np.ndarray, qd: np.ndarray) -> dict[str, np.ndarray]:
    kin = forward_kinematics(q, qd)
    return {"link_pos": kin.link_pos, "link_rot": kin.link_rot}


def _clear(world: BulletWorld, frames: dict[str, np.ndarray], travel: np.ndarray,
           margin: float = CONTACT_MARGIN) -> bool:
    _, frame, centre, axis, half, radius, box_axes, box_half = world._hulls
    return bool(contact_free(frames["link_pos"], frames["link_rot"], frame, centre, axis, half,
                             radius, box_axes, box_half, 2, travel, margin))


def _pybullet_period(world: BulletWorld, q, qd, qdd_ref):
    world.reset_robots(q, qd)
    rep = world.run_inner_loop(qdd_ref, N_STEPS)  # no link frames: PyBullet steps it
    return (*world.joint_state(), rep)


def test_the_compiled_plant_steps_as_pybullet():
    """From the same state, plant_period's ten physics steps (computed torque, the chain's
    forward dynamics, semi-implicit Euler) land where PyBullet's ten steps land, to
    rounding, with the same torques and saturation counts."""
    world = _world("bullet")
    c = world._chain
    try:
        met_clip = False
        for q, qd, qdd_ref in _states(25, seed=0):
            if not _clear(world, _frames(q, qd), np.zeros(3), 0.05):
                continue  # a robot near the floor: PyBullet's contacts, not this test's
            qb, qdb, rep = _pybullet_period(world, q, qd, qdd_ref)
            qc, qdc = q.copy(), qd.copy()
            torques, peak = np.empty(q.shape), np.empty(q.shape)
            saturated = np.zeros(q.shape, dtype=np.int64)
            flag = plant_period(qc, qdc, qdd_ref, FRICTION, TAU_MAX, c.rot, c.pos, c.axis,
                                c.prismatic, c.mass, c.com, c.inertia, GRAVITY, world.dt,
                                N_STEPS, world._q_lo - 10, world._q_hi + 10, 0.0, 1e9,
                                torques, saturated, peak)
            assert flag == 0
            np.testing.assert_allclose(qc, qb, rtol=0, atol=1e-12)
            np.testing.assert_allclose(qdc, qdb, rtol=0, atol=1e-11)
            np.testing.assert_allclose(torques, rep.torques, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(saturated, rep.saturated)
            assert np.all(peak >= np.maximum(np.abs(qd), np.abs(qdc)))
            met_clip |= bool(saturated.any())
        assert met_clip  # saturated torques were among the cases
    finally:
        world.close()


def test_the_plant_hands_back_a_period_near_a_limit_or_too_fast():
    """plant_period returns k + 1 when step k starts within LIMIT_MARGIN of a URDF limit
    or faster than the cap (where PyBullet's limit constraint or velocity clamp may act),
    0 otherwise; the control state a little farther from the limit runs through."""
    world = _world("chain", n_robots=1)
    c = world._chain
    lo, hi = world._q_lo, world._q_hi

    def run(q, qd):
        q, qd = np.array(q, dtype=float)[None], np.array(qd, dtype=float)[None]
        out = np.empty(q.shape), np.zeros(q.shape, dtype=np.int64), np.empty(q.shape)
        return plant_period(q, qd, np.zeros(q.shape), FRICTION, TAU_MAX, c.rot, c.pos, c.axis,
                            c.prismatic, c.mass, c.com, c.inertia, GRAVITY, world.dt,
                            N_STEPS, lo, hi, LIMIT_MARGIN, PLANT_SPEED_CAP, out[0], out[1],
                            out[2])
    try:
        q = np.zeros(8)
        assert run(q, np.zeros(8)) == 0  # the control
        near = q.copy()
        near[3] = hi[3] - 0.5 * LIMIT_MARGIN
        assert run(near, np.zeros(8)) == 1
        q_far = q.copy()
        q_far[3] = hi[3] - 0.02
        qd = np.zeros(8)
        qd[3] = 1.0  # 10 mrad in the period (qdd_ref = 0): still 9 mrad short at its end
        assert run(q_far, qd) == 0
        qd[3] = 2.8  # 28 mrad in the period: within the margin after about 7 steps
        assert 1 < run(q_far, qd) <= N_STEPS + 1
        fast = np.zeros(8)
        fast[7] = PLANT_SPEED_CAP + 1.0
        assert run(q, fast) == 1
    finally:
        world.close()


def test_contact_free_never_misses_a_pybullet_contact():
    """Two robots placed anywhere from touching to 3 m apart, arms anywhere in their
    ranges: whenever PyBullet finds a point of one robot within the margin of the other
    robot or of the floor, contact_free says the robots are not clear (its hulls contain
    the collision primitives, and a travel widens the margin; the platform, moved by the
    horizontal base joints alone, keeps its height)."""
    world = _world("bullet", n_robots=2)
    cid = world.client_id
    rng = np.random.default_rng(1)
    lim = DEFAULT_LIMITS
    seen = {True: 0, False: 0}
    platform = world._link_index["platform"]
    try:
        for _ in range(300):
            q = rng.uniform(np.maximum(lim.q_min, -3.0), np.minimum(lim.q_max, 3.0), (2, 8))
            q[0, :2] = 0.0
            angle = rng.uniform(0.0, 2.0 * np.pi)
            q[1, :2] = rng.uniform(0.6, 3.0) * np.array([np.cos(angle), np.sin(angle)])
            world.reset_robots(q, np.zeros((2, 8)))
            travel = rng.uniform(0.0, 0.05, 2)
            margin = CONTACT_MARGIN
            near = bool(pybullet.getClosestPoints(world.robots[0], world.robots[1],
                                                  margin + travel.sum(), physicsClientId=cid))
            for r in range(2):  # the platform moves horizontally only: the margin alone
                near |= any(pt[8] < margin or pt[3] != platform for pt in pybullet.getClosestPoints(
                    world.robots[r], world.floor, margin + travel[r], physicsClientId=cid))
            clear = _clear(world, _frames(q, np.zeros((2, 8))), travel, margin)
            assert not (near and clear)
            seen[clear] += 1
        assert seen[True] > 30 and seen[False] > 30  # both verdicts met
    finally:
        world.close()


@pytest.mark.parametrize("shielded", [False, True])
def test_the_chain_plant_is_pybullets_episode(shielded):
    """The paper scenario for 3 s at the reproduction's rates, with the paper's
    controller, shielded or not: plant="chain" integrates every period itself and stays
    on plant="bullet"'s trajectory to rounding (joints, F-bar, distance, progress)."""
    from agents.policies import PaperController
    from shields import CBFShield

    runs = {}
    for plant in ("bullet", "chain"):
        env = CooperativeTransportEnv(policy_hz=100.0, terminate_on_contact=False,
                                      max_episode_time=150.0, plant=plant)
        env = CBFShield(env) if shielded else env
        policy = PaperController()
        obs, _ = env.reset(seed=0)
        rows = []
        for _ in range(300):
            obs, _, _, _, info = env.step(policy.predict(obs)[0])
            rows.append(np.concatenate([info["joint_positions"].ravel(),
                                        info["joint_velocities"].ravel(),
                                        [info["safety_field"], info["min_distance"],
                                         info["c"]]]))
        runs[plant] = (np.array(rows), dict(env.unwrapped.core.sim.plant_periods))
        env.close()
    (a, periods_a), (b, periods_b) = runs["bullet"], runs["chain"]
    assert periods_a["chain"] == 0 and periods_b == {"chain": 300, "bullet": 0}
    np.testing.assert_allclose(b, a, rtol=1e-11, atol=1e-11)
    assert not np.array_equal(a, b)  # the control: the chain did integrate it


def _start(world: BulletWorld, q: np.ndarray, qd: np.ndarray):
    world.reset_robots(q, qd)
    return world.run_inner_loop(np.zeros(q.shape), N_STEPS, **_frames(q, qd))


@pytest.mark.parametrize("case", ["limit", "contact", "floor"])
def test_pybullet_steps_a_period_near_a_limit_or_a_contact(case):
    """A period that starts at a joint limit, with two robots 1 cm from touching, or with
    a tool 6 mm above the floor goes to PyBullet: the chain world lands exactly where the
    PyBullet world does. The control, the same robots well clear, is the chain's."""
    q = np.zeros((3, 8))
    q[:, :2] = [[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]]
    q[:, 3] = 0.3
    clear = q.copy()
    if case == "limit":
        q[1, 3] = DEFAULT_LIMITS.q_max[3]
    elif case == "contact":  # platforms 1.0 m long: 1 cm apart along x
        q[1, :2] = [1.01, 0.0]
    else:  # shoulder and elbow swung down until the tool is ~6 mm above the floor
        q[2, 3], q[2, 4] = -2.597, -0.7507
    results = {}
    for plant in ("bullet", "chain"):
        for name, state in (("case", q), ("clear", clear)):
            world = _world(plant)
            try:
                if name == "case" and case == "floor":
                    assert not _clear(world, _frames(state, np.zeros((3, 8))), np.zeros(3))
                _start(world, state, np.zeros((3, 8)))
                results[plant, name] = (world.joint_state(), dict(world.plant_periods))
            finally:
                world.close()
    (qb, qdb), _ = results["bullet", "case"]
    (qc, qdc), periods = results["chain", "case"]
    assert periods == {"chain": 0, "bullet": 1}
    np.testing.assert_array_equal(qc, qb)
    np.testing.assert_array_equal(qdc, qdb)
    (qb, qdb), _ = results["bullet", "clear"]
    (qc, qdc), periods = results["chain", "clear"]
    assert periods == {"chain": 1, "bullet": 0}
    np.testing.assert_allclose(qdc, qdb, rtol=0, atol=1e-12)


def test_a_bad_plant_is_named():
    with pytest.raises(ConfigurationError, match="plant must be one of"):
        _world("euler")
    with pytest.raises(ConfigurationError, match="plant must be one of"):
        CooperativeTransportEnv(plant="euler")


def _pushed_run(plant: str, steps: int, perturb: float = 0.0) -> tuple[np.ndarray, dict]:
    """An unshielded episode at 10 Hz whose policy pushes every action to +-1 (joints
    into their limits, periods handed to PyBullet), joint states per step."""
    env = CooperativeTransportEnv(policy_hz=10.0, terminate_on_contact=False,
                                  max_episode_time=60.0, plant=plant)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    sim = env.core.sim
    if perturb:  # a start 1e-15 away: how far the dynamics alone carry rounding
        q, qd = sim.joint_state()
        qd[0, 3] += perturb
        sim.reset_robots(q, qd)
        env.core._refresh(np.zeros((3, 8)))
    rows = []
    try:
        for _ in range(steps):
            action = rng.choice([-1.0, 1.0], env.action_space.shape).astype(np.float32)
            info = env.step(action)[4]
            rows.append(np.concatenate([info["joint_positions"].ravel(),
                                        info["joint_velocities"].ravel()]))
        return np.array(rows), dict(sim.plant_periods)
    finally:
        env.close()


def test_with_every_joint_pushed_the_chain_world_stays_on_pybullets(monkeypatch):
    """A policy slamming every joint into its limits, unshielded: most periods go to
    PyBullet (its limit constraints act), some are the chain's, and the chain world
    stays as close to the PyBullet world as a PyBullet world started 1e-15 away does
    (the dynamics amplify rounding alike: ~1e-10 after 6 s). The control: a chain plant
    that ignored the limits (no hand-back) leaves PyBullet's world at once."""
    steps = 60
    ref, _ = _pushed_run("bullet", steps)
    nudged, _ = _pushed_run("bullet", steps, perturb=1e-15)
    chain, periods = _pushed_run("chain", steps)
    assert periods["chain"] > 0 and periods["bullet"] > periods["chain"]
    spread = np.abs(nudged - ref).max()
    assert np.abs(chain - ref).max() <= 20.0 * spread + 1e-12
    monkeypatch.setattr("hri_envs.sim.LIMIT_MARGIN", -1e9)  # the control: limits ignored
    blind, _ = _pushed_run("chain", steps)
    assert np.abs(blind - ref).max() > 1e-3
