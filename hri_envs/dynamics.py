"""Rigid-body dynamics of one robot from its URDF: M(q) and h(q, qd) without PyBullet.

hri_envs.sim takes the robots' M(q), h(q, qd) (every control tick: the shield's state,
the SSM metric, the ideal fidelity's step) and the paper loop's computed torque (every
physics step) from here, for all robots in one call instead of one PyBullet call per
robot and quantity, and by default the paper fidelity's plant as well (its forward
dynamics, hri_envs.dynamics_kernel.plant_period). :class:`RigidChain`
reads the serial chain of the URDF (joint origins, axes and types; each link's mass,
centre of mass and inertia, fixed children merged into their parent), and the
recursive Newton-Euler algorithm (Craig, *Introduction to Robotics*, eqs. 6.45-6.53, in
link coordinates) gives

    tau = M(q) qdd + C(q, qd) qd + g(q):
    h(q, qd) = RNE(q, qd, 0, g),   column j of M(q) = RNE(q, 0, e_j, 0).

This module is the numpy reference; ``hri_envs.dynamics_kernel`` is the compiled
form the env runs, held to it by the tests (and both to PyBullet's
``calculateMassMatrix`` / ``calculateInverseDynamics``: ~1e-15 relative, the tests'
bound 1e-12). Viscous friction ``F qd`` is not part of the chain: the caller adds it,
as with PyBullet's.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hri_envs.errors import ConfigurationError

GRAVITY = 9.81  # m/s^2 along -z, as hri_envs.sim sets PyBullet's
_MOVING = {"revolute": 0, "continuous": 0, "prismatic": 1}


@dataclass(frozen=True, eq=False)
class RigidChain:
    """A serial chain of ``n`` moving joints, the base fixed in the world.

    Attributes (joint k moves body k; arrays in body k's frame unless said):
        rot: (n, 3, 3) rotation of body k's joint frame in its parent body's frame
            (the URDF joint origin) at q = 0.
        pos: (n, 3) origin of that frame in the parent's frame.
        axis: (n, 3) unit joint axis.
        prismatic: (n,) bool, a sliding joint (else revolute).
        mass: (n,) kg, fixed children included.
        com: (n, 3) centre of mass.
        inertia: (n, 3, 3) rotational inertia about the centre of mass.
    """

    rot: np.ndarray
    pos: np.ndarray
    axis: np.ndarray
    prismatic: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray

    @property
    def n_joints(self) -> int:
        return len(self.mass)

    @classmethod
    def from_urdf(cls, path: str | Path, joint_names: tuple[str, ...]) -> RigidChain:
        """The chain of ``joint_names`` (base to tip, each the parent of the next).

        Links that hang below the last joint or off the chain by fixed joints are
        merged into the moving body they are fixed to.
        """
        path = Path(path)
        if not path.is_file():
            raise ConfigurationError(f"robot URDF not found: {path}")
        root = ET.fromstring(path.read_text())
        links = {link.get("name"): _inertial(link) for link in root.iter("link")}
        joints = {j.get("name"): j for j in root.iter("joint")}
        missing = [name for name in joint_names if name not in joints]
        if missing:
            raise ConfigurationError(f"robot URDF lacks joints {missing}")
        rot, pos, axis, prismatic, bodies = [], [], [], [], []
        for name in joint_names:
            joint = joints[name]
            if joint.get("type") not in _MOVING:
                raise ConfigurationError(f"joint {name!r} is {joint.get('type')!r}, "
                                         "not revolute or prismatic")
            r, p = _origin(joint)
            a = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
            rot.append(r)
            pos.append(p)
            axis.append(a / np.linalg.norm(a))
            prismatic.append(_MOVING[joint.get("type")] == 1)
            bodies.append(joint.find("child").get("link"))
        # fixed children (recursively) join the body they hang on
        fixed = [j for j in joints.values() if j.get("type") == "fixed"]
        parts = {body: [(np.eye(3), np.zeros(3), links[body])] for body in bodies}
        owner = {body: (body, np.eye(3), np.zeros(3)) for body in bodies}
        grew = True
        while grew:
            grew = False
            for joint in fixed:
                parent, child = joint.find("parent").get("link"), joint.find("child").get("link")
                if parent in owner and child not in owner:
                    body, r0, p0 = owner[parent]
                    r, p = _origin(joint)
                    owner[child] = (body, r0 @ r, p0 + r0 @ p)
                    parts[body].append((r0 @ r, p0 + r0 @ p, links[child]))
                    grew = True
        mass, com, inertia = zip(*(_merge(parts[body]) for body in bodies), strict=True)
        return cls(rot=np.array(rot), pos=np.array(pos), axis=np.array(axis),
                   prismatic=np.array(prismatic, dtype=bool), mass=np.array(mass),
                   com=np.array(com), inertia=np.array(inertia))


def inverse_dynamics(chain: RigidChain, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                     gravity: float = GRAVITY) -> np.ndarray:
    """Joint forces M(q) qdd + C(q, qd) qd + g(q) of one robot (recursive Newton-Euler)."""
    n = chain.n_joints
    rots, origins = [], []
    omega, alpha = np.zeros(3), np.zeros(3)
    acc = np.array([0.0, 0.0, gravity])  # the base accelerates up: gravity on every body
    forces, torques = [], []
    for k in range(n):
        a = chain.axis[k]
        joint = _joint_rotation(a, 0.0 if chain.prismatic[k] else q[k])
        r = chain.rot[k] @ joint  # body k in its parent
        p = chain.pos[k] + (chain.rot[k] @ a) * q[k] if chain.prismatic[k] else chain.pos[k]
        rots.append(r)
        origins.append(p)
        acc = r.T @ (acc + np.cross(alpha, p) + np.cross(omega, np.cross(omega, p)))
        omega, alpha = r.T @ omega, r.T @ alpha
        if chain.prismatic[k]:
            acc = acc + 2.0 * np.cross(omega, qd[k] * a) + qdd[k] * a
        else:
            alpha = alpha + np.cross(omega, qd[k] * a) + qdd[k] * a
            omega = omega + qd[k] * a
        c, inertia = chain.com[k], chain.inertia[k]
        acc_c = acc + np.cross(alpha, c) + np.cross(omega, np.cross(omega, c))
        forces.append(chain.mass[k] * acc_c)
        torques.append(inertia @ alpha + np.cross(omega, inertia @ omega))
    tau = np.empty(n)
    f, t = np.zeros(3), np.zeros(3)
    for k in range(n - 1, -1, -1):
        if k + 1 < n:
            f_child = rots[k + 1] @ f
            t = rots[k + 1] @ t + np.cross(origins[k + 1], f_child)
            f = f_child
        t = t + torques[k] + np.cross(chain.com[k], forces[k])
        f = f + forces[k]
        tau[k] = (f if chain.prismatic[k] else t) @ chain.axis[k]
    return tau


def mass_matrix(chain: RigidChain, q: np.ndarray) -> np.ndarray:
    """M(q) of one robot, column j = RNE(q, 0, e_j) without gravity."""
    n = chain.n_joints
    zero = np.zeros(n)
    return np.column_stack([inverse_dynamics(chain, q, zero, np.eye(n)[j], gravity=0.0)
                            for j in range(n)])


def bias(chain: RigidChain, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """h(q, qd) = C(q, qd) qd + g(q) of one robot (no friction)."""
    return inverse_dynamics(chain, q, qd, np.zeros(chain.n_joints))


def _joint_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    s = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                  [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * s + (1.0 - np.cos(angle)) * (s @ s)


def rpy_matrix(rpy) -> np.ndarray:
    """URDF origin rotation Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, sr), (cp, sp), (cy, sy) = ((np.cos(a), np.sin(a)) for a in rpy)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _origin(element) -> tuple[np.ndarray, np.ndarray]:
    origin = element.find("origin")
    if origin is None:
        return np.eye(3), np.zeros(3)
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
    return rpy_matrix(rpy), np.array(xyz)


def _inertial(link) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, centre of mass, inertia about it) of a URDF link, in the link frame."""
    inertial = link.find("inertial")
    if inertial is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    r, p = _origin(inertial)
    m = float(inertial.find("mass").get("value"))
    i = {k: float(v) for k, v in inertial.find("inertia").attrib.items()}
    local = np.array([[i["ixx"], i["ixy"], i["ixz"]], [i["ixy"], i["iyy"], i["iyz"]],
                      [i["ixz"], i["iyz"], i["izz"]]])
    return m, p, r @ local @ r.T


def _merge(parts) -> tuple[float, np.ndarray, np.ndarray]:
    """One body's (mass, com, inertia about com) from (rotation, origin, inertial) parts."""
    total = sum(part[2][0] for part in parts)
    if total <= 0.0:
        raise ConfigurationError("a moving body of the robot URDF has no mass")
    coms = [r @ c + p for r, p, (_, c, _) in parts]
    com = sum(m * c for (_, _, (m, _, _)), c in zip(parts, coms, strict=True)) / total
    inertia = np.zeros((3, 3))
    for (r, _, (m, _, local)), c in zip(parts, coms, strict=True):
        d = c - com  # parallel axes
        inertia += r @ local @ r.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    return total, com, inertia
