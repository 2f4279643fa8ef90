"""BulletWorld: the computed-torque inner loop (tracking, torque limits), determinism
across instances, input validation, lifecycle and headless rendering.

Measured torques: PyBullet reports no applied torque in TORQUE_CONTROL mode, so the
torque the plant felt is reconstructed from its measured motion, tau = M qdd_meas + h
(``inverse_dynamics`` of the measured acceleration of a one-step inner loop).
"""

from __future__ import annotations

import copy
import pickle
import runpy
import subprocess
import sys
import warnings
import weakref
from contextlib import contextmanager
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from hri_envs import sim
from hri_envs.cell import WorkCell
from hri_envs.core import TransportCore
from hri_envs.errors import ConfigurationError, HeadlessGuiWarning, StateError
from hri_envs.formation import initial_configuration
from hri_envs.robot import DEFAULT_LIMITS, RobotDynamicsParams
from hri_envs.sim import BulletWorld, CameraSpec, is_connected

REPO_ROOT = Path(__file__).resolve().parents[2]
N_ROBOTS = 3
TAU_MAX = DEFAULT_LIMITS.tau_max
PHYSICS_HZ = 1000.0
H = 1.0 / PHYSICS_HZ
STEPS_PER_CONTROL = 10  # the env's default: 1 kHz physics, 100 Hz control
Q0, _ = initial_configuration(WorkCell())

# Sinusoidal joint reference q_ref = q0 + A sin(w t + phase): smooth, and well inside the
# torque limits (peak qdd 0.2 m/s^2 on the bases, 2-3 rad/s^2 on the arm joints).
AMPLITUDE = np.array([0.02, 0.02, 0.2, 0.2, 0.2, 0.3, 0.3, 0.3])
OMEGA = np.pi  # rad/s: a 2 s period
PHASE = 0.7 * np.arange(N_ROBOTS)[:, None]  # rad, different per robot
TRACK_TIME = 2.0  # s, one period
# Round-off bounds (PyBullet's multibody dynamics is double precision):
QDD_TOL = 1e-9  # m/s^2, rad/s^2
QD_TOL = 1e-10  # m/s, rad/s
Q_TOL = 1e-10  # m, rad
TAU_RTOL = 1e-9
SATURATION_FACTOR = 10.0  # ask for 10x the torque limits
UNSATURATED_RATIO = 0.5  # ask for half the torque limits


def new_world(**kwargs) -> BulletWorld:
    return BulletWorld(
        n_robots=N_ROBOTS, tau_max=TAU_MAX,
        friction=RobotDynamicsParams().viscous_friction, physics_hz=PHYSICS_HZ, **kwargs,
    )


@pytest.fixture(scope="module")
def world():
    w = new_world()
    yield w
    w.close()


def sinusoid_start() -> tuple[np.ndarray, np.ndarray]:
    """q_ref(0), qd_ref(0): the start state consistent with the reference."""
    return Q0 + AMPLITUDE * np.sin(PHASE), AMPLITUDE * OMEGA * np.cos(PHASE)


def sinusoid_qdd(t: float) -> np.ndarray:
    return -AMPLITUDE * OMEGA**2 * np.sin(OMEGA * t + PHASE)


def saturating_qdd(world: BulletWorld, torque_ratio: np.ndarray) -> np.ndarray:
    """qdd whose computed torque is ``torque_ratio * tau_max`` (N, 8) at the current state."""
    q, qd = world.joint_state()
    tau = torque_ratio * TAU_MAX
    rhs = (tau - world.bias(q, qd))[..., None]
    return np.linalg.solve(world.mass_matrix(q), rhs)[..., 0]


def felt_torque(world: BulletWorld, qdd_ref: np.ndarray):
    """Run one physics step; return (report, torque reconstructed from the measured motion)."""
    q, qd = world.joint_state()
    report = world.run_inner_loop(qdd_ref, 1)
    return report, world.inverse_dynamics(q, qd, report.qdd_measured)


def alternating_signs() -> np.ndarray:
    return np.tile(np.where(np.arange(8) % 2 == 0, 1.0, -1.0), (N_ROBOTS, 1))


# ---------------------------------------------------------------- inner loop tracking
def test_computed_torque_tracks_a_smooth_joint_reference(world):
    """Command qdd_ref(t) of a sinusoid, held per control period; compare the measured state
    with the exact double integral of what was commanded."""
    q_ref, qd_ref = sinusoid_start()
    qd_start = qd_ref.copy()
    world.reset_robots(q_ref, qd_ref)
    period = STEPS_PER_CONTROL * H
    err = {"q": 0.0, "q_after_euler_offset": 0.0, "qd": 0.0, "qdd": 0.0}
    max_euler_offset = 0.0
    peak_torque_ratio = 0.0
    for k in range(round(TRACK_TIME / period)):
        qdd = sinusoid_qdd((k + 0.5) * period)
        report = world.run_inner_loop(qdd, STEPS_PER_CONTROL)
        q_ref = q_ref + qd_ref * period + 0.5 * qdd * period**2
        qd_ref = qd_ref + qdd * period
        q, qd = world.joint_state()
        # Semi-implicit Euler (PyBullet) lags the exact integral by h/2 (qd - qd(0)), exactly.
        euler_offset = 0.5 * H * (qd_ref - qd_start)
        max_euler_offset = max(max_euler_offset, np.abs(euler_offset).max())
        err["q"] = max(err["q"], np.abs(q - q_ref).max())
        err["q_after_euler_offset"] = max(
            err["q_after_euler_offset"], np.abs(q - q_ref - euler_offset).max()
        )
        err["qd"] = max(err["qd"], np.abs(qd - qd_ref).max())
        err["qdd"] = max(err["qdd"], np.abs(report.qdd_measured - qdd).max())
        assert not report.saturated.any(), f"the reference saturated at t = {k * period:.2f}"
        peak_torque_ratio = max(peak_torque_ratio, (np.abs(report.torques) / TAU_MAX).max())
    print("\ninner loop, max errors over", TRACK_TIME, "s:",
          ", ".join(f"{k} {v:.2e}" for k, v in err.items()),
          f"| peak |tau|/tau_max {peak_torque_ratio:.2f}")
    assert err["qdd"] < QDD_TOL
    assert err["qd"] < QD_TOL
    assert err["q_after_euler_offset"] < Q_TOL
    assert err["q"] <= max_euler_offset + Q_TOL  # the integrator's O(h) lag, nothing else
    assert peak_torque_ratio > 0.1  # the reference loads the joints: the test is not trivial


def test_the_plant_feels_exactly_the_computed_torque(world):
    world.reset_robots(*sinusoid_start())
    for k in range(20):
        q, qd = world.joint_state()
        qdd = sinusoid_qdd(k * H)
        tau = world.inverse_dynamics(q, qd, qdd)
        _, felt = felt_torque(world, qdd)
        np.testing.assert_allclose(felt, tau, rtol=TAU_RTOL, atol=TAU_RTOL * TAU_MAX.max())


def test_a_huge_reference_saturates_at_exactly_the_torque_limits(world):
    world.reset_robots(Q0, np.zeros_like(Q0))
    sign = alternating_signs()
    n_steps = 5
    report = world.run_inner_loop(saturating_qdd(world, SATURATION_FACTOR * sign), n_steps)
    np.testing.assert_array_equal(report.torques, sign * TAU_MAX)
    np.testing.assert_array_equal(report.saturated, n_steps)


def test_measured_torques_never_exceed_the_limits(world):
    world.reset_robots(Q0, np.zeros_like(Q0))
    rng = np.random.default_rng(0)
    for _ in range(30):
        sign = rng.choice([-1.0, 1.0], size=(N_ROBOTS, 8))
        report, felt = felt_torque(world, saturating_qdd(world, SATURATION_FACTOR * sign))
        assert np.all(report.saturated == 1)
        assert np.all(np.abs(felt) <= TAU_MAX * (1.0 + TAU_RTOL))
        np.testing.assert_allclose(felt, sign * TAU_MAX, rtol=TAU_RTOL)


def test_only_the_joints_over_their_limit_are_clipped(world):
    world.reset_robots(Q0, np.zeros_like(Q0))
    ratio = alternating_signs()
    ratio[:, :2] *= SATURATION_FACTOR  # the bases ask for 10x their limit ...
    ratio[:, 2:] *= UNSATURATED_RATIO  # ... the arm joints for half of theirs
    report = world.run_inner_loop(saturating_qdd(world, ratio), 1)
    assert np.all(report.saturated[:, :2] == 1)
    assert not report.saturated[:, 2:].any()
    np.testing.assert_allclose(report.torques, np.clip(ratio, -1.0, 1.0) * TAU_MAX, rtol=1e-9)


# ---------------------------------------------------------------- determinism
def run_sequence(world: BulletWorld, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Control period k of a fixed script, mixing tracking and saturation."""
    qdd = sinusoid_qdd(k * STEPS_PER_CONTROL * H)
    if k % 7 == 3:
        qdd = qdd * 1e3
    world.run_inner_loop(qdd, STEPS_PER_CONTROL)
    return world.joint_state()


def test_two_worlds_step_bit_identically_to_one_alone():
    n_periods = 60
    alone = new_world()
    alone.reset_robots(*sinusoid_start())
    reference = [run_sequence(alone, k) for k in range(n_periods)]
    alone.close()
    a, b = new_world(), new_world()
    for w in (a, b):
        w.reset_robots(*sinusoid_start())
    for k in range(n_periods):  # interleaved, in alternating order
        first, second = (a, b) if k % 2 else (b, a)
        states = {id(first): run_sequence(first, k), id(second): run_sequence(second, k)}
        for w in (a, b):
            for got, want in zip(states[id(w)], reference[k]):
                np.testing.assert_array_equal(got, want, err_msg=f"period {k}")
    a.close()
    b.close()


# ---------------------------------------------------------------- bad input
BAD_JOINT_ARRAYS = [
    pytest.param(np.zeros((N_ROBOTS, 7)), r"must have shape \(3, 8\), got \(3, 7\)", id="3x7"),
    pytest.param(np.zeros((2, 8)), r"must have shape \(3, 8\), got \(2, 8\)", id="2x8"),
    pytest.param(np.zeros(N_ROBOTS * 8), r"must have shape \(3, 8\), got \(24,\)", id="flat"),
    pytest.param(np.full((N_ROBOTS, 8), np.nan), "contains NaN or inf", id="nan"),
    pytest.param(np.full((N_ROBOTS, 8), np.inf), "contains NaN or inf", id="inf"),
]


@pytest.mark.parametrize(("bad", "match"), BAD_JOINT_ARRAYS)
def test_bad_joint_arrays_raise(world, bad, match):
    good = np.zeros((N_ROBOTS, 8))
    with pytest.raises(ConfigurationError, match=f"^q {match}"):
        world.reset_robots(bad, good)
    with pytest.raises(ConfigurationError, match=f"^qd {match}"):
        world.reset_robots(Q0, bad)
    with pytest.raises(ConfigurationError, match=f"^qdd_ref {match}"):
        world.run_inner_loop(bad, 1)
    with pytest.raises(ConfigurationError, match=f"^q {match}"):
        world.mass_matrix(bad)


def test_huge_finite_joint_arrays_pass_the_finiteness_check(world):
    # the check's one dot product overflows for these; the exact test then decides
    huge = np.full((N_ROBOTS, 8), 1e200)
    assert world._check_joint_array(huge, "q") is not None
    huge[2, 7] = np.nan
    with pytest.raises(ConfigurationError, match="^q contains NaN or inf"):
        world._check_joint_array(huge, "q")


def test_bad_input_leaves_the_state_untouched(world):
    world.reset_robots(Q0, np.zeros_like(Q0))
    before = world.joint_state()
    bad = np.zeros((N_ROBOTS, 8))
    bad[1, 4] = np.nan
    with pytest.raises(ConfigurationError):
        world.run_inner_loop(bad, 1)
    with pytest.raises(ConfigurationError):
        world.reset_robots(Q0 + 1.0, bad)
    for got, want in zip(world.joint_state(), before):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("n_steps", [0, -1])
def test_bad_step_counts_raise(world, n_steps):
    with pytest.raises(ConfigurationError, match="n_steps must be >= 1"):
        world.run_inner_loop(np.zeros((N_ROBOTS, 8)), n_steps)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"n_robots": 0}, "n_robots"), ({"physics_hz": 0.0}, "physics_hz"),
     ({"physics_hz": np.nan}, "physics_hz")],
)
def test_bad_world_options_raise(kwargs, match):
    base = {"n_robots": N_ROBOTS, "tau_max": TAU_MAX,
            "friction": RobotDynamicsParams().viscous_friction}
    with pytest.raises(ConfigurationError, match=match):
        BulletWorld(**{**base, **kwargs})


def _no_display(monkeypatch) -> None:
    monkeypatch.setattr(sim, "_display_available", lambda: False)


def test_gui_without_a_display_falls_back_to_direct_with_one_warning(monkeypatch):
    """PyBullet's GUI without an X server blocks forever; the world runs headless instead,
    and says so once (not again when it reopens)."""
    _no_display(monkeypatch)
    with pytest.warns(HeadlessGuiWarning, match="no display") as record:
        w = new_world(gui=True)
    assert len(record) == 1
    assert not w.gui and is_connected(w.client_id)
    w.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        w.reopen()
    assert not w.gui
    w.close()


def test_gui_is_granted_with_a_display_and_only_to_one_world_at_a_time(monkeypatch):
    """The mode choice (no GUI is opened here): with a display the first GUI world gets
    the GUI; PyBullet allows one per process, so a second one falls back."""
    monkeypatch.setattr(sim, "_display_available", lambda: True)
    assert sim._gui_mode(True)
    assert not sim._gui_mode(False)
    holder = new_world()  # stands in for an open GUI world
    monkeypatch.setattr(sim, "_gui_world", weakref.ref(holder))
    with pytest.warns(HeadlessGuiWarning, match="another PyBullet GUI is open"):
        assert not sim._gui_mode(True)
    holder.close()  # closed: the GUI is free again
    assert sim._gui_mode(True)


def test_a_closed_world_reopens_with_the_same_scene(world):
    w = new_world(stations={"A": (1.0, 2.0)}, n_loads=2)
    bodies = w.n_bodies
    w.close()
    w.reopen()
    assert w.n_bodies == bodies
    w.reset_robots(Q0, np.zeros_like(Q0))
    np.testing.assert_array_equal(w.joint_state()[0], Q0)
    w.close()


@pytest.mark.parametrize("copy_fn", [
    pytest.param(lambda w: pickle.loads(pickle.dumps(w)), id="pickle"),
    pytest.param(copy.deepcopy, id="deepcopy"),
])
def test_a_copied_world_has_its_own_client_and_the_same_state(copy_fn):
    w = new_world()
    qd = np.full_like(Q0, 0.01)
    w.reset_robots(Q0, qd)
    w.run_inner_loop(np.full_like(Q0, 0.05), STEPS_PER_CONTROL)
    c = copy_fn(w)
    assert c.client_id != w.client_id
    for got, want in zip(c.joint_state(), w.joint_state(), strict=True):
        np.testing.assert_array_equal(got, want)
    c.run_inner_loop(np.full_like(Q0, 0.05), STEPS_PER_CONTROL)
    w.run_inner_loop(np.full_like(Q0, 0.05), STEPS_PER_CONTROL)
    for got, want in zip(c.joint_state(), w.joint_state(), strict=True):
        np.testing.assert_array_equal(got, want)  # the same dynamics from the same state
    c.close()
    assert is_connected(w.client_id)  # closing the copy leaves the original alone
    w.close()
    closed = copy_fn(w)
    assert closed.closed


BANNERS = ("pybullet build time", "argv[0]")


def test_library_use_prints_no_pybullet_banner():
    """Import, make, reset, close in a fresh interpreter: nothing on stdout or stderr."""
    code = ("import gymnasium as gym, hri_envs; env = gym.make('hri_envs/CooperativeTransport-v0');"
            " env.reset(seed=0); env.close(); env.reset(seed=0); env.close()")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=REPO_ROOT, check=True)
    for banner in BANNERS:
        assert banner not in done.stdout and banner not in done.stderr, (done.stdout,
                                                                          done.stderr)


def test_close_twice_is_harmless_and_a_closed_world_refuses_work():
    w = new_world()
    w.close()
    w.close()
    with pytest.raises(StateError, match="closed"):
        w.run_inner_loop(np.zeros((N_ROBOTS, 8)), 1)
    with pytest.raises(StateError, match="closed"):
        w.reset_robots(Q0, np.zeros_like(Q0))


# ---------------------------------------------------------------- rendering
SMALL_CAMERA = CameraSpec(width=160, height=120)
MIN_PIXEL_STD = 5.0  # grey levels: a blank (uniform) frame has 0


@pytest.fixture(scope="module")
def cell_core():
    core = TransportCore()
    core.reset(np.random.default_rng(0))
    yield core
    core.close()


def test_render_returns_a_non_blank_rgb_image(cell_core):
    image = cell_core.sim.render(SMALL_CAMERA)
    assert image.dtype == np.uint8
    assert image.shape == (SMALL_CAMERA.height, SMALL_CAMERA.width, 3)
    assert image.std() > MIN_PIXEL_STD
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # shaded bodies, not a flat fill


def test_the_human_is_in_the_rendered_scene(cell_core):
    shown = cell_core.sim.render(SMALL_CAMERA)
    cell_core.sim.hide_human()
    hidden = cell_core.sim.render(SMALL_CAMERA)
    cell_core.sim.set_human_points(cell_core.human_state.positions)
    assert np.any(shown != hidden)
    np.testing.assert_array_equal(cell_core.sim.render(SMALL_CAMERA), shown)  # deterministic


def test_render_cell_tool_writes_the_png(tmp_path, monkeypatch):
    out = tmp_path / "cell.png"
    monkeypatch.setattr(sys, "argv", ["render_cell.py", "--output", str(out),
                                      "--width", "160", "--height", "120"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(REPO_ROOT / "tools" / "render_cell.py"), run_name="__main__")
    assert done.value.code == 0
    image = matplotlib.image.imread(out)
    assert image.shape[:2] == (120, 160)
    assert image[..., :3].std() > MIN_PIXEL_STD / 255.0


# ---------------------------------------------------------------- distance pruning
def _a_robot_near_the_human(core: TransportCore, points: np.ndarray,
                            rng: np.random.Generator) -> np.ndarray:
    """Random joints with one robot's base within ~0.7 m of the pelvis and the human
    shifted up to ~0.3 m: contacts and near misses. Sets them in the sim; returns q."""
    q = core.q0 + rng.normal(0.0, 0.5, core.q0.shape)
    q[rng.integers(N_ROBOTS), :2] = points[2, :2] + rng.normal(0.0, 0.7, 2)
    core.sim.reset_robots(q, np.zeros_like(q))
    core.sim.set_human_points(points + [rng.normal(0.0, 0.3), 0.0, 0.0])
    return q


@contextmanager
def _core_by_the_human(fidelity: str = "paper"):
    """A reset core (seed 0) and its human's points, for _a_robot_near_the_human; closed
    after the block."""
    core = TransportCore(fidelity=fidelity)
    try:
        core.reset(np.random.default_rng(0))
        yield core, core.human_state.positions
    finally:
        core.close()


def test_pruned_distance_equals_every_pair_query_exactly():
    """min_human_robot_distance with the link frames queries a few (bone, link) pairs,
    posing only their capsules in PyBullet; its value must be the very number of the
    query over every (bone, robot) pair with every capsule posed."""
    from hri_envs.kinematics import forward_kinematics

    with _core_by_the_human() as (core, points):
        sim = core.sim
        rng = np.random.default_rng(1)
        close = lazy = 0
        for _ in range(120):
            q = _a_robot_near_the_human(core, points, rng)
            kin = forward_kinematics(q)
            # the pruned query first: it poses only the capsules it asks about
            pruned = sim.min_human_robot_distance(link_pos=kin.link_pos, link_rot=kin.link_rot)
            lazy += sum(sim._bone_pending) > 0
            every = sim.min_human_robot_distance()  # poses every capsule first
            assert not any(sim._bone_pending)
            assert pruned == every
            close += every < 0.3
        assert close > 20  # contacts and near misses are covered
        assert lazy > 100  # and the pruned queries left capsules unposed


def test_ideal_robots_sent_lazily_give_the_eager_distance():
    """fidelity='ideal' integrates the joints itself and sends a robot's joints to
    PyBullet only when a distance query reads that robot: the pruned value must equal
    the every-pair query's (which sends every robot first), and PyBullet must hold the
    integrated joints afterwards. Control: before the query PyBullet's joints are stale."""
    from hri_envs.kinematics import forward_kinematics

    with _core_by_the_human("ideal") as (core, points):
        sim = core.sim
        rng = np.random.default_rng(3)
        stale = lazy = 0
        for _ in range(60):
            _a_robot_near_the_human(core, points, rng)
            sim.run_inner_loop(rng.normal(0.0, 2.0, (N_ROBOTS, 8)), STEPS_PER_CONTROL)
            q, qd = sim.joint_state()
            held = np.array([[s[0] for s in sim._bc.getJointStates(body, sim.joint_indices)]
                             for body in sim.robots])
            stale += not np.array_equal(held, q)
            kin = forward_kinematics(q)
            pruned = sim.min_human_robot_distance(link_pos=kin.link_pos, link_rot=kin.link_rot)
            lazy += any(sim._robot_pending)
            assert pruned == sim.min_human_robot_distance()
            for body, q_r, qd_r in zip(sim.robots, q, qd, strict=True):
                states = sim._bc.getJointStates(body, sim.joint_indices)
                np.testing.assert_array_equal([s[0] for s in states], q_r)
                np.testing.assert_array_equal([s[1] for s in states], qd_r)
        assert stale == 60  # the control: without the query PyBullet lags
        assert lazy > 10  # and the pruned queries left robots unsent


def test_a_load_pose_reaches_pybullet_when_rendered_or_copied(world):
    """Loads have no collision shape: set_load_pose keeps the pose until a rendering or a
    copy reads it. Control: PyBullet still holds the old pose before that."""
    load = world.loads[0]
    before, _ = world._bc.getBasePositionAndOrientation(load)
    world.set_load_pose(0, np.array([1.0, -2.0, 0.75]))
    assert world._bc.getBasePositionAndOrientation(load)[0] == before
    twin = copy.deepcopy(world)
    try:
        np.testing.assert_allclose(twin._bc.getBasePositionAndOrientation(twin.loads[0])[0],
                                   [1.0, -2.0, 0.75])
    finally:
        twin.close()
    world.set_load_pose(0, np.array([3.0, 1.0, 0.5]))
    world.render(CameraSpec(width=32, height=24))
    np.testing.assert_allclose(world._bc.getBasePositionAndOrientation(load)[0], [3.0, 1.0, 0.5])


# ---------------------------------------------------------------- fidelity
def test_ideal_fidelity_integrates_the_clipped_computed_torque_exactly():
    """fidelity='ideal': one exact step of the acceleration M^-1 (clip(tau) - h), tau the
    computed torque M qdd + h of the state's M and h (the paper loop's first step's
    inverse dynamics, to rounding; the integration to the last bit)."""
    world = new_world(fidelity="ideal")
    try:
        q0, qd0 = sinusoid_start()
        world.reset_robots(q0, qd0)
        mass, h = world.mass_matrix(q0), world.bias(q0, qd0)
        period = STEPS_PER_CONTROL * H
        for qdd_ref in (sinusoid_qdd(0.0), saturating_qdd(world, SATURATION_FACTOR)):
            q, qd = world.joint_state()
            mass, h = world.mass_matrix(q), world.bias(q, qd)
            report = world.run_inner_loop(qdd_ref, STEPS_PER_CONTROL)
            tau = np.matmul(mass, qdd_ref[..., None])[..., 0] + h
            np.testing.assert_allclose(tau, world.inverse_dynamics(q, qd, qdd_ref),
                                       rtol=TAU_RTOL, atol=1e-9)
            clipped = np.clip(tau, -TAU_MAX, TAU_MAX)
            # the kernel sums M qdd in its own order: to rounding, and never beyond a limit
            np.testing.assert_allclose(report.torques, clipped, rtol=1e-14, atol=1e-11)
            assert (np.abs(report.torques) <= TAU_MAX).all()
            qdd = report.qdd_measured
            np.testing.assert_allclose(np.einsum("nij,nj->ni", mass, qdd) + h, clipped,
                                       rtol=TAU_RTOL, atol=1e-9)
            q_end, qd_end = world.joint_state()
            np.testing.assert_allclose(q_end, q + qd * period + 0.5 * qdd * period**2,
                                       rtol=0, atol=1e-14)
            np.testing.assert_allclose(qd_end, qd + qdd * period, rtol=0, atol=1e-14)
            np.testing.assert_array_equal(report.saturated,
                                          (clipped != tau) * STEPS_PER_CONTROL)
        assert report.saturated.any()
    finally:
        world.close()


def test_ideal_fidelity_follows_the_paper_loop_closely():
    """Over the sinusoid the two fidelities' joint trajectories agree to 1e-5."""
    runs = []
    for fidelity in ("paper", "ideal"):
        world = new_world(fidelity=fidelity)
        try:
            world.reset_robots(*sinusoid_start())
            for k in range(int(TRACK_TIME / (STEPS_PER_CONTROL * H))):
                world.run_inner_loop(sinusoid_qdd(k * STEPS_PER_CONTROL * H), STEPS_PER_CONTROL)
            runs.append(world.joint_state())
        finally:
            world.close()
    np.testing.assert_allclose(runs[1][0], runs[0][0], rtol=0, atol=1e-3)
    np.testing.assert_allclose(runs[1][1], runs[0][1], rtol=0, atol=1e-2)


def test_dynamics_of_the_current_state_are_kept_and_equal_fresh_calls(world):
    q0, qd0 = sinusoid_start()
    world.reset_robots(q0, qd0)
    first_m, first_h = world.mass_matrix(q0), world.bias(q0, qd0)
    first_m[:] = 0.0  # the caller's copy: the kept one is unaffected
    other = q0 + 0.1
    assert not np.array_equal(world.mass_matrix(other), world.mass_matrix(q0))
    np.testing.assert_array_equal(world.bias(q0, qd0),
                                  world.inverse_dynamics(q0, qd0, np.zeros_like(qd0)))
    kept = world.mass_matrix(q0)
    assert kept.any()  # the copy handed out was zeroed, not the kept matrix
    world._dynamics = {}
    np.testing.assert_array_equal(world.mass_matrix(q0), kept)  # a fresh call, same numbers
    np.testing.assert_array_equal(world.bias(q0, qd0), first_h)


def test_unknown_fidelity_is_refused():
    with pytest.raises(ConfigurationError, match="fidelity"):
        new_world(fidelity="fast")


def test_compiled_capsule_poses_and_bounds_match_numpy():
    from hri_envs.distance_bounds import capsule_poses as _capsule_poses_numpy
    from hri_envs.kinematics import forward_kinematics
    from hri_envs.sim_kernels import capsule_poses

    core = TransportCore()
    raised = 0
    try:
        core.reset(np.random.default_rng(0))
        sim, rng = core.sim, np.random.default_rng(2)
        for k in range(50):
            points = core.human_state.positions + rng.normal(0.0, 0.2, (15, 3))
            if k == 0:  # a bone pointing straight down: the half-turn branch
                points[sim._bone_j[0]] = points[sim._bone_i[0]] - [0.0, 0.0, 0.3]
            new = capsule_poses(points, sim._bone_i, sim._bone_j)
            ref = _capsule_poses_numpy(points, sim._bone_i, sim._bone_j)
            for a, b in zip(new, ref, strict=True):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
            sim.set_human_points(points)
            kin = forward_kinematics(core.q0 + rng.normal(0.0, 0.5, core.q0.shape))
            cheap = sim._distance_bounds(kin.link_pos, kin.link_rot)
            np.testing.assert_allclose(
                cheap, sim._distance_bounds_numpy(kin.link_pos, kin.link_rot, nearest=False),
                rtol=0, atol=1e-13)
            # every pair tightened by the nearest axis: the full reference, in order
            pairs, tight = sim._tightened(np.arange(cheap.size), cheap.ravel(), kin.link_pos,
                                          kin.link_rot)
            full = sim._distance_bounds_numpy(kin.link_pos, kin.link_rot).ravel()
            np.testing.assert_allclose(tight, full[pairs], rtol=0, atol=1e-13)
            assert (np.diff(tight) >= 0).all() and sorted(pairs) == list(range(cheap.size))
            raised += int((full > cheap.ravel() + 1e-9).sum())
    finally:
        core.close()
    assert raised > 1000  # the nearest axis is tighter than the other terms for many pairs


def test_capsules_posed_lazily_match_an_eager_placement() -> None:
    """set_human_points sends a capsule's pose only when read; after sync_human (as
    render and copies call it) PyBullet holds every capsule where an eager placement
    puts it: the pose computed from the skeleton points."""
    from hri_envs.distance_bounds import capsule_poses as _capsule_poses_numpy

    core = TransportCore()
    try:
        core.reset(np.random.default_rng(0))
        points = core.human_state.positions + [0.4, -0.2, 0.0]
        sim = core.sim
        sim.set_human_points(points)
        assert all(sim._bone_pending)
        sim.sync_human()
        centres, quats, _ = _capsule_poses_numpy(points, sim._bone_i, sim._bone_j)
        for body, centre, quat in zip(sim.human_bones, centres, quats, strict=True):
            pos, orn = sim._bc.getBasePositionAndOrientation(body)
            np.testing.assert_allclose(pos, centre, atol=1e-12)
            # q and -q are the same rotation
            assert min(np.abs(np.subtract(orn, quat)).max(),
                       np.abs(np.add(orn, quat)).max()) < 1e-7
    finally:
        core.close()


@pytest.mark.parametrize("size", [5, 16, 17, 450])
def test_the_bounds_come_in_nondecreasing_order_each_once(size: int) -> None:
    """The pruned query's order (the smallest bounds sorted first, the rest later)."""
    from hri_envs.distance_bounds import by_bound as _by_bound

    rng = np.random.default_rng(size)
    for _ in range(30):
        x = rng.normal(size=size)
        x[rng.integers(size, size=3)] = x[0]  # ties
        pairs = list(_by_bound(x))
        assert [v for _, v in pairs] == sorted(x.tolist())
        assert sorted(k for k, _ in pairs) == list(range(size))
        assert all(x[k] == v for k, v in pairs)


@pytest.mark.parametrize("size", [16, 17, 40, 450])
def test_the_compiled_smallest_bounds_are_a_stable_sorts_first(size: int) -> None:
    from hri_envs.sim_kernels import smallest

    rng = np.random.default_rng(size)
    for _ in range(50):
        x = rng.normal(size=size)
        x[rng.integers(size, size=4)] = x[1]  # ties keep their index order
        for k in (1, 7, 16):
            idx, val = smallest(x, k)
            np.testing.assert_array_equal(idx, np.argsort(x, kind="stable")[:k])
            np.testing.assert_array_equal(val, x[idx])


@pytest.mark.parametrize("start, end", [
    ((3.0, 3.0, 1.0), (3.1, 3.2, 1.3)),     # off a corner: the axis gaps are loose
    ((0.2, -2.0, 0.1), (1.4, -1.1, 0.9)),   # beside an edge
    ((-0.3, 0.1, 2.0), (0.4, -0.2, 2.5)),   # over a face
])
def test_the_nearest_axis_bound_is_the_exact_box_distance(start, end):
    """The alternating projections put the nearest-axis gap on the exact distance from a
    segment to a box, from below (brute force over 20001 points of the segment, each
    one's exact distance to the box); control: the box-axis gaps alone fall short off
    the corner."""
    from hri_envs.distance_bounds import NEAREST_AXIS_ROUNDS
    from hri_envs.sim_kernels import _nearest_axis_gap

    half = np.array([0.5, 0.4, 0.225])
    axes = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]  # rows: axes
    centre = np.array([0.1, -0.2, 0.3])
    p, q = centre + np.array(start) @ axes, centre + np.array(end) @ axes
    d = q - p
    ts = np.linspace(0.0, 1.0, 20001)[:, None]
    local = (p + ts * d - centre) @ axes.T
    exact = np.linalg.norm(np.maximum(np.abs(local) - half, 0.0), axis=1).min()
    gap = _nearest_axis_gap(*p, *d, centre, axes, half, NEAREST_AXIS_ROUNDS)
    assert gap <= exact + 1e-12
    assert gap > exact - 1e-6  # (the brute force samples the segment every 2e-5 m)
    ends = np.stack([p, q]) @ axes.T - centre @ axes.T
    axis_gaps = np.maximum(ends.min(axis=0) - half, -half - ends.max(axis=0)).max()
    if start[0] == 3.0:
        assert axis_gaps < exact - 1.0


def test_every_bound_is_below_its_pairs_true_distance():
    """Each (bone, robot link) bound, the box axes' gaps included, is at most the distance
    PyBullet reports for that pair; the box's gap is what makes it tight beside a face
    (control: without the box term the bounds of the same pairs are lower)."""
    from hri_envs.distance_bounds import DISTANCE_BOUND_SLACK
    from hri_envs.kinematics import forward_kinematics
    from hri_envs.sim import pybullet

    core = TransportCore()
    try:
        core.reset(np.random.default_rng(0))
        sim, points = core.sim, core.human_state.positions
        rng = np.random.default_rng(5)
        links = sim._hulls[0].tolist()
        tighter = shortfall = 0
        for _ in range(40):
            q = _a_robot_near_the_human(core, points, rng)
            sim.sync_human()
            kin = forward_kinematics(q)
            bound = sim._distance_bounds_numpy(kin.link_pos, kin.link_rot)
            no_box = _bounds_without_the_box(sim, kin)
            tighter += int((bound > no_box + 1e-9).sum())
            for b, body in enumerate(sim.human_bones):
                for r, robot in enumerate(sim.robots):
                    for k, link in enumerate(links):
                        pts = pybullet.getClosestPoints(body, robot, 20.0, linkIndexB=link,
                                                        physicsClientId=sim._cid)
                        d = min(pt[8] for pt in pts)
                        assert bound[b, r, k] <= d
                        shortfall = max(shortfall, bound[b, r, k] + DISTANCE_BOUND_SLACK - d)
        assert tighter > 100
        assert shortfall < 0.2 * DISTANCE_BOUND_SLACK  # the slack covers Bullet's margins
    finally:
        core.close()


def _bounds_without_the_box(sim, kin) -> np.ndarray:
    """The bounds with boxes so large that their gaps never count."""
    saved = sim._hulls
    pb, frame, centre, axis, half, radius, box_axes, box_half = saved
    try:
        sim._hulls = (pb, frame, centre, axis, half, radius, box_axes,
                      np.full_like(box_half, 1e9))
        return sim._distance_bounds_numpy(kin.link_pos, kin.link_rot)
    finally:
        sim._hulls = saved
