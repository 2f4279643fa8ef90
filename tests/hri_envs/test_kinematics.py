"""forward_kinematics / inverse_kinematics vs PyBullet, an independent URDF chain and finite
differences.

Precision notes (PyBullet 3.2.7 as shipped on PyPI):
- getLinkState computes link frames and velocities in single precision, so poses and
  velocities agree with it to ~1e-7 only; double precision is checked against an
  independent chain built from the URDF XML (1e-12) instead.
- calculateJacobian works in double, and its ``localPosition`` is expressed in the URDF
  LINK frame (checked below), not in the centre-of-mass frame.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pybullet
import pytest

from hri_envs.errors import ConfigurationError
from hri_envs.kinematics import forward_kinematics, inverse_kinematics, rotation_vector
from hri_envs.robot import (
    DEFAULT_GEOMETRY,
    DEFAULT_LIMITS,
    LINK_NAMES,
    N_JOINTS,
    N_SEGMENTS,
    SEGMENT_NAMES,
    TCP_LINK,
    URDF_PATH,
)

SEGMENTS = DEFAULT_GEOMETRY.segments
BULLET_POS_TOL = 1e-6  # single-precision link states, a few metres from the origin
H = 1e-6  # finite-difference step, s


def random_state(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint states inside the limits (base within +-3 m: PyBullet's float32 resolution)."""
    lim = DEFAULT_LIMITS
    q = rng.uniform(np.maximum(lim.q_min, -3.0), np.minimum(lim.q_max, 3.0), (n, N_JOINTS))
    qd = rng.uniform(-1.0, 1.0, (n, N_JOINTS)) * lim.qd_max
    return q, qd


@pytest.fixture(scope="module")
def bullet():
    client = pybullet.connect(pybullet.DIRECT)
    body = pybullet.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client,
                             flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    yield client, body
    pybullet.disconnect(client)


def set_state(bullet, q: np.ndarray, qd: np.ndarray) -> None:
    client, body = bullet
    for j in range(N_JOINTS):
        pybullet.resetJointState(body, j, q[j], qd[j], physicsClientId=client)


def link_state(bullet, link: str):
    """World link frame (pos, rot), COM position and COM velocity (lin, ang) from PyBullet."""
    client, body = bullet
    st = pybullet.getLinkState(body, LINK_NAMES.index(link) - 1, computeLinkVelocity=1,
                               computeForwardKinematics=1, physicsClientId=client)
    rot = np.array(pybullet.getMatrixFromQuaternion(st[5])).reshape(3, 3)
    return np.array(st[4]), rot, np.array(st[0]), np.array(st[6]), np.array(st[7])


def bullet_jacobian(bullet, link: str, local: np.ndarray, q: np.ndarray) -> np.ndarray:
    client, body = bullet
    lin, ang = pybullet.calculateJacobian(body, LINK_NAMES.index(link) - 1, list(local),
                                          q.tolist(), [0.0] * N_JOINTS, [0.0] * N_JOINTS,
                                          physicsClientId=client)
    return np.vstack((lin, ang))


def tracked_points():
    """(name, link, local point, accessor into KinematicsResult) for every endpoint and the TCP."""
    for i, s in enumerate(SEGMENTS):
        yield f"{s.name}.p0", s.link, np.array(s.p0), ("seg_p0", "seg_v0", "seg_jac0", i)
        yield f"{s.name}.p1", s.link, np.array(s.p1), ("seg_p1", "seg_v1", "seg_jac1", i)
    yield "tcp", TCP_LINK, np.zeros(3), None


def point_of(kin, access, robot: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if access is None:
        return kin.ee_pos[robot], kin.ee_vel[robot, :3], kin.ee_jacobian[robot, :3]
    pos, vel, jac, i = access
    return (getattr(kin, pos)[robot, i], getattr(kin, vel)[robot, i],
            getattr(kin, jac)[robot, i])


# ------------------------------------------------------------------ independent URDF chain
def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def urdf_chain(q: np.ndarray) -> dict[str, np.ndarray]:
    """World 4x4 frame of every link, straight from the URDF joint elements."""
    frames = {"anchor": np.eye(4)}
    movable = iter(q)
    for joint in ET.parse(URDF_PATH).getroot().findall("joint"):
        origin = joint.find("origin")
        fixed = np.eye(4)
        fixed[:3, :3] = _rpy(*map(float, origin.get("rpy").split()))
        fixed[:3, 3] = [float(v) for v in origin.get("xyz").split()]
        motion = np.eye(4)
        if joint.get("type") != "fixed":
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
            value = next(movable)
            if joint.get("type") == "prismatic":
                motion[:3, 3] = axis * value
            else:  # Rodrigues about the unit axis
                k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                              [-axis[1], axis[0], 0]])
                motion[:3, :3] = np.eye(3) + np.sin(value) * k + (1 - np.cos(value)) * k @ k
        parent = frames[joint.find("parent").get("link")]
        frames[joint.find("child").get("link")] = parent @ fixed @ motion
    return frames


# ------------------------------------------------------------------ tests
def test_link_frames_equal_the_urdf_chain_to_double_precision():
    q, qd = random_state(np.random.default_rng(0), 5)
    kin = forward_kinematics(q, qd)
    for r in range(len(q)):
        frames = urdf_chain(q[r])
        for k, name in enumerate(LINK_NAMES):
            np.testing.assert_allclose(kin.link_pos[r, k], frames[name][:3, 3], atol=1e-12)
            np.testing.assert_allclose(kin.link_rot[r, k], frames[name][:3, :3], atol=1e-12)


def test_poses_and_velocities_match_pybullet(bullet):
    q, qd = random_state(np.random.default_rng(1), 10)
    kin = forward_kinematics(q, qd)
    for r in range(len(q)):
        set_state(bullet, q[r], qd[r])
        tcp_pos, tcp_rot, _, _, tcp_omega = link_state(bullet, TCP_LINK)
        np.testing.assert_allclose(kin.ee_rot[r], tcp_rot, atol=BULLET_POS_TOL)
        np.testing.assert_allclose(kin.ee_vel[r, 3:], tcp_omega, atol=1e-5)
        for name, link, local, access in tracked_points():
            pos, rot, com, v_com, omega = link_state(bullet, link)
            p_expected = pos + rot @ local
            p, v, _ = point_of(kin, access, r)
            np.testing.assert_allclose(p, p_expected, atol=BULLET_POS_TOL, err_msg=name)
            # PyBullet reports the COM velocity; move it rigidly to the point.
            v_expected = v_com + np.cross(omega, p_expected - com)
            np.testing.assert_allclose(v, v_expected, atol=1e-5, err_msg=name)


def test_jacobians_match_pybullet(bullet):
    q, _ = random_state(np.random.default_rng(2), 6)
    kin = forward_kinematics(q)
    for r in range(len(q)):
        set_state(bullet, q[r], np.zeros(N_JOINTS))
        np.testing.assert_allclose(kin.ee_jacobian[r], bullet_jacobian(bullet, TCP_LINK,
                                                                       np.zeros(3), q[r]),
                                   atol=1e-8)
        for name, link, local, access in tracked_points():
            jac = point_of(kin, access, r)[2]
            np.testing.assert_allclose(jac, bullet_jacobian(bullet, link, local, q[r])[:3],
                                       atol=1e-8, err_msg=name)


def test_pybullet_jacobian_local_position_is_in_the_link_frame(bullet):
    # The tool's COM sits 0.1 m behind the TCP: the two readings differ by 0.1 m * omega.
    client, body = bullet
    q, _ = random_state(np.random.default_rng(3), 1)
    com = np.array(pybullet.getDynamicsInfo(body, LINK_NAMES.index(TCP_LINK) - 1,
                                            physicsClientId=client)[3])
    assert np.linalg.norm(com) > 0.05
    kin = forward_kinematics(q)
    as_link = bullet_jacobian(bullet, TCP_LINK, np.zeros(3), q[0])
    as_com = bullet_jacobian(bullet, TCP_LINK, -com, q[0])
    assert np.abs(as_link - kin.ee_jacobian[0]).max() < 1e-8
    assert np.abs(as_com - kin.ee_jacobian[0]).max() > 1e-3


def test_jacobians_and_velocities_match_finite_differences():
    q, qd = random_state(np.random.default_rng(4), 4)
    kin = forward_kinematics(q, qd)
    plus, minus = forward_kinematics(q + H * qd), forward_kinematics(q - H * qd)
    np.testing.assert_allclose((plus.ee_pos - minus.ee_pos) / (2 * H), kin.ee_vel[:, :3],
                               atol=1e-7)
    np.testing.assert_allclose((plus.seg_p1 - minus.seg_p1) / (2 * H), kin.seg_v1, atol=1e-7)
    np.testing.assert_allclose((plus.seg_p0 - minus.seg_p0) / (2 * H), kin.seg_v0, atol=1e-7)
    omega = rotation_vector(plus.ee_rot @ minus.ee_rot.transpose(0, 2, 1)) / (2 * H)
    np.testing.assert_allclose(omega, kin.ee_vel[:, 3:], atol=1e-7)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", kin.ee_jacobian, qd), kin.ee_vel,
                               atol=1e-12)
    np.testing.assert_allclose(np.einsum("nlij,nj->nli", kin.seg_jac0, qd), kin.seg_v0,
                               atol=1e-12)
    # Base columns are the world x and y axes for every point.
    np.testing.assert_array_equal(kin.seg_jac1[..., :, :2], np.broadcast_to(
        np.eye(3)[:, :2], kin.seg_jac1[..., :, :2].shape))


def _rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1.0))


def test_jdqd_matches_finite_differences_along_a_constant_velocity_path():
    q, qd = random_state(np.random.default_rng(5), 4)
    kin = forward_kinematics(q, qd)
    plus, minus = forward_kinematics(q + H * qd, qd), forward_kinematics(q - H * qd, qd)

    def jqd(k, name):
        return np.einsum("...ij,...j->...i", getattr(k, name),
                         qd[:, None] if name.startswith("seg") else qd)

    # d/dt [J(q(t)) qd] for the TCP (linear and angular) and every segment endpoint.
    for jac, jdqd in (("ee_jacobian", "ee_jdqd"), ("seg_jac0", "seg_jdqd0"),
                      ("seg_jac1", "seg_jdqd1")):
        fd = (jqd(plus, jac) - jqd(minus, jac)) / (2 * H)
        assert _rel_err(getattr(kin, jdqd), fd) < 1e-6, jdqd
    # ... and the rate of the reported point velocities along the same path (qdd = 0).
    for vel, jdqd in (("seg_v0", "seg_jdqd0"), ("seg_v1", "seg_jdqd1")):
        fd = (getattr(plus, vel) - getattr(minus, vel)) / (2 * H)
        assert _rel_err(getattr(kin, jdqd), fd) < 1e-6, jdqd
    assert np.abs(kin.ee_jdqd).max() > 1.0  # not trivially zero


def test_segments_are_rigid_in_their_link():
    q, qd = random_state(np.random.default_rng(6), 6)
    kin = forward_kinematics(q, qd)
    for i, s in enumerate(SEGMENTS):
        k = LINK_NAMES.index(s.link)
        for end, local in ((kin.seg_p0, s.p0), (kin.seg_p1, s.p1)):
            in_link = np.einsum("nba,nb->na", kin.link_rot[:, k], end[:, i] - kin.link_pos[:, k])
            np.testing.assert_allclose(in_link, np.broadcast_to(local, in_link.shape),
                                       atol=1e-12, err_msg=s.name)
    # Interior points of a rigid segment move as the interpolation of the endpoints.
    s_frac = 0.3
    lengths = np.linalg.norm(kin.seg_p1 - kin.seg_p0, axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), atol=1e-12)
    mid_v = (1 - s_frac) * kin.seg_v0 + s_frac * kin.seg_v1
    mid_j = (1 - s_frac) * kin.seg_jac0 + s_frac * kin.seg_jac1
    np.testing.assert_allclose(np.einsum("nlij,nj->nli", mid_j, qd), mid_v, atol=1e-12)
    assert kin.seg_p0.shape == (6, N_SEGMENTS, 3) and kin.seg_jac0.shape == (6, N_SEGMENTS, 3, 8)


def test_segments_form_the_arm_polyline():
    q, _ = random_state(np.random.default_rng(7), 4)
    kin = forward_kinematics(q)
    p0 = dict(zip(SEGMENT_NAMES, kin.seg_p0.transpose(1, 0, 2), strict=True))
    p1 = dict(zip(SEGMENT_NAMES, kin.seg_p1.transpose(1, 0, 2), strict=True))
    frame = {name: kin.link_pos[:, k] for k, name in enumerate(LINK_NAMES)}
    mount = frame["platform"] + [0.0, 0.0, DEFAULT_GEOMETRY.mount_height]
    chain = [
        (p0["column"], mount), (p1["column"], frame["upper_arm"]),  # j2 origin
        (p0["upper_arm"], frame["upper_arm"]), (p1["upper_arm"], frame["elbow"]),  # j3 origin
        (p0["elbow"], frame["elbow"]), (p1["elbow"], p0["forearm"]),
        (p1["forearm"], frame["wrist"]), (p0["wrist"], frame["wrist"]),  # wrist centre
        (p1["wrist"], frame["flange"]), (p0["tool"], frame["flange"]), (p1["tool"], kin.ee_pos),
    ]
    for got, expected in chain:
        np.testing.assert_allclose(got, expected, atol=1e-12)
    # The elbow segment ends on the j4 axis, so the forearm lies along it.
    z4 = kin.link_rot[:, LINK_NAMES.index("forearm"), :, 2]
    along = np.cross(z4, p1["forearm"] - p0["forearm"])
    np.testing.assert_allclose(along, 0.0, atol=1e-12)
    for name in ("platform_long", "platform_lat"):
        np.testing.assert_allclose((p0[name] + p1[name]) / 2,
                                   frame["platform"] + [0.0, 0.0, 0.30], atol=1e-12)


def test_batch_equals_single_calls():
    q, qd = random_state(np.random.default_rng(8), 3)
    batch = forward_kinematics(q, qd)
    for r in range(3):
        single = forward_kinematics(q[r:r + 1], qd[r:r + 1])
        for field in batch.__dataclass_fields__:
            np.testing.assert_allclose(getattr(batch, field)[r], getattr(single, field)[0],
                                       rtol=0, atol=1e-13, err_msg=field)


def test_zero_velocity_default():
    q, _ = random_state(np.random.default_rng(9), 2)
    kin = forward_kinematics(q)
    assert not kin.ee_vel.any() and not kin.ee_jdqd.any() and not kin.seg_jdqd1.any()


@pytest.mark.parametrize("base_fixed", [True, False])
def test_inverse_kinematics_reproduces_the_target(base_fixed):
    rng = np.random.default_rng(10)
    q_goal = np.tile([0.0, 0.0, 0.0, 0.4, -1.0, 0.0, -0.9, 0.0], (3, 1))
    q_goal[:, :2] = [[-2.0, 1.0], [0.0, -1.0], [2.0, 0.5]]
    q_goal[:, 2:] += rng.normal(0.0, 0.2, (3, 6))
    goal = forward_kinematics(q_goal)
    q_init = q_goal + rng.normal(0.0, 0.15, (3, 8))
    if base_fixed:  # a moved base can put the target out of the arm's reach
        q_init[:, :2] = q_goal[:, :2]
    q = inverse_kinematics(goal.ee_pos, goal.ee_rot, q_init, base_fixed=base_fixed)
    kin = forward_kinematics(q)
    np.testing.assert_allclose(kin.ee_pos, goal.ee_pos, atol=1e-9)
    np.testing.assert_allclose(kin.ee_rot, goal.ee_rot, atol=1e-9)
    assert np.all(q >= DEFAULT_LIMITS.q_min) and np.all(q <= DEFAULT_LIMITS.q_max)
    if base_fixed:
        np.testing.assert_array_equal(q[:, :2], q_init[:, :2])


def test_inverse_kinematics_position_only_and_failure():
    q_init = np.array([[0.0, 0.0, 0.0, 0.4, -1.0, 0.0, -0.9, 0.0]])
    target = forward_kinematics(q_init).ee_pos + [[0.1, -0.2, -0.3]]
    q = inverse_kinematics(target, None, q_init)
    np.testing.assert_allclose(forward_kinematics(q).ee_pos, target, atol=1e-9)
    with pytest.raises(ConfigurationError, match="did not converge"):
        inverse_kinematics(target + [[5.0, 0.0, 0.0]], None, q_init)  # out of reach, base fixed
    q = inverse_kinematics(target + [[5.0, 0.0, 0.0]], None, q_init, base_fixed=False)
    np.testing.assert_allclose(forward_kinematics(q).ee_pos, target + [[5.0, 0.0, 0.0]],
                               atol=1e-9)


def test_bad_input_raises():
    q = np.zeros((3, 8))
    with pytest.raises(ConfigurationError, match=r"\(N, 8\)"):
        forward_kinematics(np.zeros(8))
    with pytest.raises(ConfigurationError, match=r"\(N, 8\)"):
        forward_kinematics(np.zeros((3, 7)))
    with pytest.raises(ConfigurationError, match="NaN"):
        forward_kinematics(np.full((1, 8), np.nan))
    with pytest.raises(ConfigurationError, match="like q"):
        forward_kinematics(q, np.zeros((2, 8)))
    with pytest.raises(ConfigurationError, match="NaN"):
        forward_kinematics(q, np.full((3, 8), np.inf))
    with pytest.raises(ConfigurationError, match=r"\(3, 3\)"):
        inverse_kinematics(np.zeros((2, 3)), None, q)
    with pytest.raises(ConfigurationError, match=r"\(3, 3, 3\)"):
        inverse_kinematics(np.zeros((3, 3)), np.eye(3), q)


def test_rotation_vector():
    rng = np.random.default_rng(11)
    axes = rng.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.array([0.0, 1e-9, 0.5, 2.0, np.pi - 1e-9, np.pi])
    k = np.zeros((6, 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    k -= k.transpose(0, 2, 1)
    a = angles[:, None, None]
    rot = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    rv = rotation_vector(rot)
    np.testing.assert_allclose(np.linalg.norm(rv, axis=1), angles, atol=1e-7)
    for i in range(1, 5):  # sign is determined away from pi
        np.testing.assert_allclose(rv[i], axes[i] * angles[i], atol=1e-7)
    np.testing.assert_allclose(np.abs(rv[5]), np.abs(axes[5] * np.pi), atol=1e-7)
