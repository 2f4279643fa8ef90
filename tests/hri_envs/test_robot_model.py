"""The robot model: URDF vs the paper's limits, the generator, masses, geometry, DH convention."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet
import pytest

from hri_envs.errors import ConfigurationError, HriEnvsError, StateError
from hri_envs.kinematics import forward_kinematics
from hri_envs.robot import (
    DEFAULT_GEOMETRY,
    JOINT_NAMES,
    LINK_NAMES,
    N_JOINTS,
    N_SEGMENTS,
    SEGMENT_NAMES,
    URDF_PATH,
    VIRTUAL_LINKS,
    RobotDynamicsParams,
    RobotGeometry,
    RobotLimits,
)

REPO = Path(__file__).resolve().parents[2]
# The paper's limits, written out here independently of robot.py (DESIGN.md sec. 2).
PAPER = {
    "lower": [-30, -30, -2.97, -3.00, -1.57, -3.70, -2.27, -44],
    "upper": [30, 30, 2.97, 1.13, 1.40, 3.70, 2.27, 50],
    "velocity": [2, 2, 2.4, 2.8, 3.0, 7.85, 6.5, 9.5],
    "effort": [500, 500, 877, 1460, 558, 46, 58, 46],
}


@pytest.fixture(scope="module")
def urdf() -> ET.Element:
    return ET.parse(URDF_PATH).getroot()


@pytest.fixture(scope="module")
def bullet():
    client = pybullet.connect(pybullet.DIRECT)
    pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
    body = pybullet.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client,
                             flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    yield client, body
    pybullet.disconnect(client)


def _links(urdf: ET.Element) -> dict[str, ET.Element]:
    return {link.get("name"): link for link in urdf.findall("link")}


def _mass(link: ET.Element) -> float:
    inertial = link.find("inertial")
    return 0.0 if inertial is None else float(inertial.find("mass").get("value"))


def test_urdf_limits_are_the_papers(urdf):
    joints = {j.get("name"): j for j in urdf.findall("joint")}
    for i, name in enumerate(JOINT_NAMES):
        limit = joints[name].find("limit")
        for key, values in PAPER.items():
            assert float(limit.get(key)) == pytest.approx(values[i], abs=1e-12), (name, key)
        dynamics = joints[name].find("dynamics")
        assert float(dynamics.get("damping")) == 0.0 and float(dynamics.get("friction")) == 0.0
    movable = [j.get("name") for j in urdf.findall("joint") if j.get("type") != "fixed"]
    assert movable == list(JOINT_NAMES)


def test_robot_limits_defaults_are_the_papers():
    lim = RobotLimits()
    for field, key in (("q_min", "lower"), ("q_max", "upper"), ("qd_max", "velocity"),
                       ("tau_max", "effort")):
        np.testing.assert_allclose(getattr(lim, field), PAPER[key], atol=1e-12)
        assert getattr(lim, field).shape == (N_JOINTS,)
        assert not getattr(lim, field).flags.writeable
    assert lim == RobotLimits() and hash(lim) == hash(RobotLimits())
    assert lim != dataclasses.replace(lim, q_max=np.array(PAPER["upper"]) + 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        lim.q_min = np.zeros(8)


def test_shipped_urdf_equals_generator_output():
    spec = importlib.util.spec_from_file_location("make_urdf", REPO / "tools" / "make_urdf.py")
    make_urdf = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = make_urdf  # dataclasses look their module up while executing
    spec.loader.exec_module(make_urdf)
    generated = make_urdf.build_urdf()
    assert generated == make_urdf.build_urdf()  # deterministic
    assert URDF_PATH.read_text() == generated, "stale URDF: run python tools/make_urdf.py"


def test_masses_are_plausible(urdf):
    masses = {name: _mass(link) for name, link in _links(urdf).items()}
    arm = sum(masses[name] for name in LINK_NAMES[3:])
    assert 160.0 <= arm <= 180.0  # Smart Six ~165 kg + gripper
    assert 5.0 <= masses["tool"] <= 10.0
    assert masses == pytest.approx(DEFAULT_GEOMETRY.link_masses)
    # 500 N on the base of robot + arm gives about the 0.5 m/s^2 of the MATLAB model.
    moving_x = sum(masses.values()) - masses["anchor"]
    assert 500.0 / moving_x == pytest.approx(0.5, abs=0.05)


def test_every_link_has_inertia_and_every_physical_link_geometry(urdf):
    for name, link in _links(urdf).items():
        if _mass(link) > 0:
            inertia = link.find("inertial/inertia")
            i = np.array([float(inertia.get(k)) for k in ("ixx", "iyy", "izz")])
            off = [float(inertia.get(k)) for k in ("ixy", "ixz", "iyz")]
            assert np.all(i > 0) and off == [0.0, 0.0, 0.0], name
            assert i.sum() >= 2 * i.max() - 1e-12, f"{name}: triangle inequality"
        physical = name not in VIRTUAL_LINKS
        assert (link.find("collision") is not None) == physical, name
        assert (link.find("visual") is not None) == physical, name


def test_pybullet_reads_the_urdf_inertias_and_limits(bullet, urdf):
    client, body = bullet
    links = _links(urdf)
    for k, name in enumerate(LINK_NAMES[1:]):
        info = pybullet.getJointInfo(body, k, physicsClientId=client)
        assert info[12].decode() == name
        if k < N_JOINTS:
            assert info[1].decode() == JOINT_NAMES[k]
            assert (info[8], info[9], info[10], info[11]) == pytest.approx(
                (PAPER["lower"][k], PAPER["upper"][k], PAPER["effort"][k],
                 PAPER["velocity"][k]))
        dyn = pybullet.getDynamicsInfo(body, k, physicsClientId=client)
        inertia = links[name].find("inertial/inertia")
        assert dyn[0] == pytest.approx(_mass(links[name]))
        assert dyn[2] == pytest.approx([float(inertia.get(a)) for a in ("ixx", "iyy", "izz")])


def test_gravity_torques_stay_well_below_the_limits(bullet):
    client, body = bullet
    lim = RobotLimits()
    rng = np.random.default_rng(7)
    worst = np.zeros(N_JOINTS)
    for _ in range(300):
        q = rng.uniform(lim.q_min, lim.q_max)
        tau = pybullet.calculateInverseDynamics(body, q.tolist(), [0.0] * 8, [0.0] * 8,
                                                physicsClientId=client)
        worst = np.maximum(worst, np.abs(tau) / lim.tau_max)
    assert worst.max() < 0.6, worst  # leaves room for the load and for acceleration


def test_dh_table_is_the_anthropomorphic_smart_six():
    rng = np.random.default_rng(3)
    for q in (np.zeros((1, 8)), rng.uniform(-1.0, 1.0, (1, 8))):
        kin = forward_kinematics(q)
        z = kin.link_rot[0, 3:9, :, 2]  # joint axes j1..j6
        o = kin.link_pos[0, 3:9]
        assert abs(z[0] @ z[1]) < 1e-12  # shoulder pitch perpendicular to the vertical j1
        assert abs(z[0] @ np.array([0.0, 0.0, 1.0])) == pytest.approx(1.0)
        assert abs(z[1] @ z[2]) == pytest.approx(1.0)  # shoulder and elbow parallel
        assert abs(z[2] @ z[3]) < 1e-12 and abs(z[3] @ z[4]) < 1e-12 and abs(z[4] @ z[5]) < 1e-12
        # Spherical wrist: the j4, j5, j6 axes meet at the wrist centre.
        for k in (3, 5):
            assert np.linalg.norm(np.cross(z[k], o[4] - o[k])) < 1e-12


def test_the_table_read_as_standard_dh_is_not_the_robot():
    g = RobotGeometry()
    theta, d, a, alpha = g.dh_theta[0], g.dh_d[0], g.dh_a[0], g.dh_alpha[0]
    c, s = np.cos(theta), np.sin(theta)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    rx = np.array([[1, 0, 0], [0, np.cos(alpha), -np.sin(alpha)], [0, np.sin(alpha),
                                                                    np.cos(alpha)]])
    z1 = (rz @ rx)[:, 2]  # standard DH: T1 = Rz(theta) Tz(d) Tx(a) Rx(alpha)
    assert abs(z1 @ np.array([0.0, 0.0, 1.0])) == pytest.approx(1.0)  # j2 parallel to j1
    assert d < 0 and a == 0.0


def _standard_dh(theta, d, a, alpha) -> np.ndarray:
    """Flange frame of a standard-DH chain, T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)."""
    out = np.eye(4)
    for th, di, ai, al in zip(theta, d, a, alpha, strict=True):
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        out = out @ np.array([[ct, -st * ca, st * sa, ai * ct], [st, ct * ca, -ct * sa, ai * st],
                              [0, sa, ca, di], [0, 0, 0, 1.0]])
    return out


def test_modified_reading_equals_the_textbook_standard_table():
    # Textbook Smart Six (standard DH) with q_std = [-q1, pi/2 - q2, pi/2 + q3, -q4, -q5,
    # pi/2 - q6]: same arm base frame, flange frames differ by one constant rotation.
    d, a = (0.45, 0, 0, 0.64707, 0, 0.095), (0.15, 0.59, 0.13, 0, 0, 0)
    alpha = (np.pi / 2, 0, np.pi / 2, -np.pi / 2, np.pi / 2, 0)
    sign, offset = np.array([-1, -1, 1, -1, -1, -1]), np.array([0, 1, 1, 0, 0, 1]) * np.pi / 2
    rng = np.random.default_rng(5)
    q = np.zeros((6, 8))
    q[:, 2:] = rng.uniform(-2.0, 2.0, (6, 6))
    kin = forward_kinematics(q)
    mount = np.array([0.0, 0.0, DEFAULT_GEOMETRY.mount_height])
    offsets = []
    for r in range(len(q)):
        flange = _standard_dh(offset + sign * q[r, 2:], d, a, alpha)
        k = LINK_NAMES.index("flange")
        np.testing.assert_allclose(flange[:3, 3] + mount, kin.link_pos[r, k], atol=1e-12)
        offsets.append(flange[:3, :3].T @ kin.link_rot[r, k])
    np.testing.assert_allclose(offsets, np.broadcast_to(offsets[0], (6, 3, 3)), atol=1e-12)


@pytest.mark.parametrize(
    ("q", "tcp"),
    [
        # Upright: mount 0.50 + shoulder 0.45 + upper arm 0.59 + forearm 0.64707 + flange
        # 0.095 + tool 0.20 up; x = shoulder offset 0.15 - elbow offset 0.13.
        ([0, 0, 0, 0, 0, 0, 0, 0], (0.02, 0.0, 2.48207)),
        ([1.0, -2.0, 0, 0, 0, 0, 0, 0], (1.02, -2.0, 2.48207)),
        # j1 turns about -z (z1 points down): +90 deg takes +x to -y.
        ([0, 0, np.pi / 2, 0, 0, 0, 0, 0], (0.0, -0.02, 2.48207)),
        # j2 = +90 deg about +y tips the arm forward: horizontal arm, elbow offset up.
        ([0, 0, 0, np.pi / 2, 0, 0, 0, 0], (0.15 + 0.59 + 0.64707 + 0.295, 0.0, 0.95 + 0.13)),
    ],
)
def test_tcp_by_hand(q, tcp):
    kin = forward_kinematics(np.array([q], dtype=float))
    np.testing.assert_allclose(kin.ee_pos[0], tcp, atol=1e-12)
    if q[2] == q[3] == 0:
        np.testing.assert_allclose(kin.ee_rot[0], np.eye(3), atol=1e-12)  # TCP z = approach


def test_segments_follow_the_dh_table():
    g = RobotGeometry()
    assert tuple(s.name for s in g.segments) == SEGMENT_NAMES and len(g.segments) == N_SEGMENTS
    lengths = {s.name: float(np.linalg.norm(np.subtract(s.p1, s.p0))) for s in g.segments}
    assert lengths == pytest.approx({
        "platform_long": 1.0, "platform_lat": 0.8, "column": np.hypot(0.45, 0.15),
        "upper_arm": 0.59, "elbow": 0.13, "forearm": 0.64707, "wrist": 0.095, "tool": 0.20})
    assert g.mount_height == pytest.approx(0.50) and g.arm_mass == pytest.approx(170.0)


def test_parameter_validation_and_errors():
    assert issubclass(ConfigurationError, HriEnvsError) and issubclass(ConfigurationError,
                                                                       ValueError)
    assert issubclass(StateError, HriEnvsError) and issubclass(StateError, RuntimeError)
    with pytest.raises(ConfigurationError, match=r"shape \(8,\)"):
        RobotLimits(q_min=np.zeros(7))
    with pytest.raises(ConfigurationError, match="q_min must be < q_max"):
        RobotLimits(q_min=np.full(8, 100.0))
    with pytest.raises(ConfigurationError, match="NaN"):
        RobotGeometry(dh_d=[np.nan] * 6)
    with pytest.raises(ConfigurationError):
        RobotGeometry(tool_mass=-1.0)
    with pytest.raises(ConfigurationError):
        RobotDynamicsParams(viscous_friction=-np.ones(8))
    friction = RobotDynamicsParams()
    np.testing.assert_array_equal(np.diag(friction.friction_matrix), friction.viscous_friction)
    assert np.all(friction.viscous_friction > 0)
