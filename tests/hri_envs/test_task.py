"""Task numerics: x = [p; phi] and its analytic Jacobian, J_sigma, the nominal trajectory,
time scaling (eq. 7) and the CLIK law (eq. 10), against finite differences and identities."""

from __future__ import annotations

import numpy as np
import pytest

from hri_envs.cell import WorkCell
from hri_envs.clik import Clik, ClikGains
from hri_envs.errors import ConfigurationError
from hri_envs.formation import initial_configuration
from hri_envs.kinematics import forward_kinematics
from hri_envs.robot import N_JOINTS
from hri_envs.task import (
    POSE_DIM,
    AnalyticPose,
    Move,
    NominalTrajectory,
    analytic_pose,
    euler_zyx,
    scaled_reference,
    task_jacobian,
)

CELL = WorkCell()
Q0, ROT_REF = initial_configuration(CELL)
N_ROBOTS = CELL.n_robots
H_Q = 1e-6  # finite-difference step in joint space (m, rad)
H_T = 1e-5  # finite-difference step in time (s)
FD_ATOL = 1e-7  # central differences: O(h^2) truncation + O(eps / h) round-off
# Perturbation of the start formation for random states: large enough to exercise every
# joint, small enough to keep phi far from the Euler singularity at pitch = +-pi/2.
Q_SPREAD = np.array([0.5, 0.5, 0.4, 0.3, 0.3, 0.4, 0.3, 0.5])
QD_SPREAD = np.array([0.5, 0.5, 1.0, 1.0, 1.0, 1.5, 1.5, 2.0])
N_STATES = 5


def random_states(seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(N_STATES):
        q = Q0 + rng.uniform(-1.0, 1.0, Q0.shape) * Q_SPREAD
        qd = rng.uniform(-1.0, 1.0, Q0.shape) * QD_SPREAD
        yield q, qd


def pose(q: np.ndarray, qd: np.ndarray) -> AnalyticPose:
    kin = forward_kinematics(q, qd)
    return analytic_pose(kin.ee_pos, kin.ee_rot, kin.ee_jacobian, kin.ee_jdqd, qd, ROT_REF)


def rot_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = (f(a) for a in (yaw, pitch, roll) for f in (np.cos, np.sin))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def nominal_trajectory() -> NominalTrajectory:
    kin = forward_kinematics(Q0, None)
    x0 = analytic_pose(
        kin.ee_pos, kin.ee_rot, kin.ee_jacobian, kin.ee_jdqd, np.zeros_like(Q0), ROT_REF
    ).x
    return NominalTrajectory(
        task_jacobian(N_ROBOTS) @ x0.reshape(-1), CELL.plan(), initial_rest=CELL.initial_rest
    )


def knots(traj: NominalTrajectory) -> list[float]:
    """Every time where the piecewise definition switches (move starts and ends)."""
    t, out = CELL.initial_rest, []
    for move in traj.moves:
        out += [t, t + move.duration]
        t += move.duration + move.rest
    return out


# ---------------------------------------------------------------- orientation coordinates
def test_euler_zyx_inverts_the_zyx_product():
    rng = np.random.default_rng(1)
    angles = rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi], (20, 3))
    rot = np.array([rot_zyx(*a) for a in angles])
    np.testing.assert_allclose(euler_zyx(rot), angles, atol=1e-12)


def test_phi_is_zero_at_the_grasp():
    x = pose(Q0, np.zeros_like(Q0)).x
    np.testing.assert_allclose(x[:, 3:], 0.0, atol=1e-12)


def test_analytic_jacobian_matches_finite_differences_of_x():
    for q, qd in random_states():
        jac = pose(q, qd).jacobian
        for j in range(N_JOINTS):
            step = np.zeros_like(q)
            step[:, j] = H_Q
            fd = (pose(q + step, qd).x - pose(q - step, qd).x) / (2 * H_Q)
            np.testing.assert_allclose(jac[:, :, j], fd, atol=FD_ATOL, err_msg=f"joint {j}")


def test_x_dot_is_the_analytic_jacobian_times_qd():
    for q, qd in random_states(2):
        p = pose(q, qd)
        fd = (pose(q + H_T * qd, qd).x - pose(q - H_T * qd, qd).x) / (2 * H_T)
        np.testing.assert_allclose(p.x_dot, np.einsum("nij,nj->ni", p.jacobian, qd), atol=1e-12)
        np.testing.assert_allclose(p.x_dot, fd, atol=FD_ATOL * 10)


def test_jdqd_matches_finite_differences_along_a_constant_velocity_path():
    # On q(t) = q + t qd (qdd = 0): x_ddot = J_A qdd + Jdot_A qd = jdqd.
    for q, qd in random_states(3):
        fd = (pose(q + H_T * qd, qd).x_dot - pose(q - H_T * qd, qd).x_dot) / (2 * H_T)
        np.testing.assert_allclose(pose(q, qd).jdqd, fd, atol=1e-6)


# ---------------------------------------------------------------- task function
def test_task_jacobian_gives_the_centroid_and_the_relative_poses():
    j_sigma = task_jacobian(N_ROBOTS)
    assert j_sigma.shape == (N_ROBOTS * POSE_DIM,) * 2
    x = np.random.default_rng(4).normal(size=(N_ROBOTS, POSE_DIM))
    sigma = j_sigma @ x.reshape(-1)
    np.testing.assert_allclose(sigma[:6], x.mean(axis=0), atol=1e-15)
    np.testing.assert_allclose(sigma[6:12], x[2] - x[1], atol=1e-15)  # eq. 39: last pair first
    np.testing.assert_allclose(sigma[12:], x[1] - x[0], atol=1e-15)


def test_task_jacobian_is_invertible_and_well_conditioned():
    j_sigma = task_jacobian(N_ROBOTS)
    cond = np.linalg.cond(j_sigma)
    print(f"cond(J_sigma) = {cond:.3f}")
    assert cond < 10.0  # a mean and differences: O(1), nowhere near singular
    x = np.random.default_rng(5).normal(size=N_ROBOTS * POSE_DIM)
    np.testing.assert_allclose(np.linalg.solve(j_sigma, j_sigma @ x), x, atol=1e-12)


# ---------------------------------------------------------------- nominal trajectory
def test_nominal_trajectory_visits_the_stations_and_holds_the_formation():
    traj = nominal_trajectory()
    expected = CELL.initial_rest + sum(m.duration + m.rest for m in CELL.plan())
    assert traj.duration == pytest.approx(expected)
    sigma0, *_ = traj(0.0)
    np.testing.assert_array_equal(sigma0, traj.sigma_start)
    ends = knots(traj)[1::2]
    for move, t_end in zip(traj.moves, ends):
        sigma, d_sigma, dd_sigma = traj(t_end)
        np.testing.assert_allclose(sigma[:3], move.target, atol=1e-12, err_msg=move.label)
        np.testing.assert_array_equal(d_sigma, 0.0)
        np.testing.assert_array_equal(dd_sigma, 0.0)
    for t in np.linspace(0.0, traj.duration, 101):
        sigma, d_sigma, dd_sigma = traj(t)
        # Only the centroid position moves: orientation and relative poses are constant.
        np.testing.assert_array_equal(sigma[3:], traj.sigma_start[3:])
        np.testing.assert_array_equal(d_sigma[3:], 0.0)


def test_nominal_trajectory_is_c2_at_every_knot():
    traj = nominal_trajectory()
    eps = 1e-9  # s; sigma, sigma', sigma'' are Lipschitz, so the one-sided limits agree
    for t in knots(traj):
        for left, right in zip(traj(t - eps), traj(t + eps)):
            np.testing.assert_allclose(left, right, atol=1e-6, err_msg=f"t = {t}")


def test_nominal_derivatives_match_finite_differences():
    traj = nominal_trajectory()
    for t in np.linspace(H_T, traj.duration - H_T, 397):
        (s_lo, ds_lo, _), (_, ds, dds), (s_hi, ds_hi, _) = traj(t - H_T), traj(t), traj(t + H_T)
        np.testing.assert_allclose(ds, (s_hi - s_lo) / (2 * H_T), atol=1e-7, err_msg=f"t = {t}")
        np.testing.assert_allclose(dds, (ds_hi - ds_lo) / (2 * H_T), atol=1e-6, err_msg=f"t={t}")


@pytest.mark.parametrize(
    ("sigma_start", "moves", "initial_rest", "match"),
    [
        (np.zeros((3, 6)), [Move((0, 0, 1), 1.0, 0.0, True)], 0.0, "flat vector"),
        (np.zeros(17), [Move((0, 0, 1), 1.0, 0.0, True)], 0.0, "flat vector"),
        (np.full(18, np.nan), [Move((0, 0, 1), 1.0, 0.0, True)], 0.0, "NaN"),
        (np.zeros(18), [], 0.0, "at least one move"),
        (np.zeros(18), [Move((0, 0, 1), 0.0, 0.0, True)], 0.0, "duration > 0"),
        (np.zeros(18), [Move((0, 0, 1), 1.0, -1.0, True)], 0.0, "rest >= 0"),
        (np.zeros(18), [Move((0, 0, 1), 1.0, 0.0, True)], -1.0, "initial_rest"),
    ],
)
def test_bad_trajectories_are_rejected(sigma_start, moves, initial_rest, match):
    with pytest.raises(ConfigurationError, match=match):
        NominalTrajectory(sigma_start, moves, initial_rest=initial_rest)


# ---------------------------------------------------------------- time scaling (eq. 7)
def test_scaled_reference_is_the_time_derivative_of_sigma_n_of_c():
    traj = nominal_trajectory()
    c0, c_dot0, c_ddot = 8.0, 0.7, -0.3  # mid-carry, slowed down and braking

    def c_of(t: float) -> tuple[float, float]:
        return c0 + c_dot0 * t + 0.5 * c_ddot * t**2, c_dot0 + c_ddot * t

    ref = scaled_reference(traj, c0, c_dot0)
    lo, hi = (scaled_reference(traj, *c_of(dt)) for dt in (-H_T, H_T))
    np.testing.assert_allclose(ref.velocity, (hi.sigma - lo.sigma) / (2 * H_T), atol=1e-7)
    acc = ref.acc_drift + ref.acc_gain * c_ddot
    np.testing.assert_allclose(acc, (hi.velocity - lo.velocity) / (2 * H_T), atol=1e-6)
    assert np.abs(acc[:3]).max() > 1e-3  # the check is not vacuous: the load accelerates


# ---------------------------------------------------------------- CLIK (eq. 10)
def clik_case(seed: int, gains: ClikGains | None = None):
    """A CLIK evaluation at a perturbed state mid-carry, with its inputs."""
    q, qd = next(random_states(seed))
    clik = Clik(task_jacobian(N_ROBOTS), Q0, gains or ClikGains())
    p = pose(q, qd)
    ref = scaled_reference(nominal_trajectory(), 8.0, 0.8)
    return clik, clik(p, ref, q, qd), p, ref


def test_clik_commands_the_task_acceleration_of_eq_10():
    clik, terms, p, ref = clik_case(6)
    g, c_ddot = clik.gains, 0.4
    u = terms.a + terms.b * c_ddot
    x_ddot = np.einsum("nij,nj->ni", p.jacobian, u) + p.jdqd
    sigma_ddot = clik.j_sigma @ x_ddot.reshape(-1)
    wanted = ref.acc_drift + ref.acc_gain * c_ddot + g.k_d * terms.error_dot + g.k_p * terms.error
    np.testing.assert_allclose(sigma_ddot, wanted, atol=1e-9)
    np.testing.assert_allclose(terms.error, ref.sigma - clik.j_sigma @ p.x.reshape(-1))


def test_null_space_posture_term_does_not_disturb_the_task():
    _, with_posture, p, _ = clik_case(7)
    _, without, _, _ = clik_case(7, ClikGains(k_null_d=0.0, k_null_p=0.0))
    diff = with_posture.a - without.a
    assert np.abs(diff).max() > 1e-2  # the posture term acts ...
    task_effect = np.einsum("nij,nj->ni", p.jacobian, diff)
    np.testing.assert_allclose(task_effect, 0.0, atol=1e-10)  # ... in the null space only
    np.testing.assert_array_equal(with_posture.b, without.b)


def test_the_null_space_projector_annihilates_the_task():
    _, _, p, _ = clik_case(8)
    j_pinv = np.linalg.pinv(p.jacobian)
    projector = np.eye(N_JOINTS) - j_pinv @ p.jacobian
    np.testing.assert_allclose(p.jacobian @ projector, 0.0, atol=1e-12)
    assert np.linalg.matrix_rank(projector[0]) == N_JOINTS - POSE_DIM  # 2 redundant DOF each


@pytest.mark.parametrize("name", ["k_d", "k_p", "k_null_d", "k_null_p"])
@pytest.mark.parametrize("value", [-1.0, np.nan, np.inf])
def test_bad_clik_gains_are_rejected(name, value):
    with pytest.raises(ConfigurationError, match=name):
        ClikGains(**{name: value})


def test_clik_rejects_bad_shapes():
    with pytest.raises(ConfigurationError, match="square"):
        Clik(np.zeros((18, 12)), Q0)
    with pytest.raises(ConfigurationError, match="posture"):
        Clik(task_jacobian(N_ROBOTS), Q0[:2])
