"""The PyBullet owner: the only module of hri-envs that imports pybullet.

:class:`BulletWorld` holds one PyBullet client (DIRECT by default, GUI on
request, PyBullet's banners silenced) with the robots, the human's capsules,
the load and the station markers; a copy (pickle, deepcopy) gets its own
client, and a closed world can reopen. It steps the physics at its own rate
and runs the inner loop of the paper's Assumption 1 as computed-torque
control in TORQUE_CONTROL mode::

    tau = M(q) qdd_ref + C(q, qd) qd + F qd + g(q),   clipped to |tau| <= tau_max

so that the joint acceleration the controller asks for is the one the
simulated robots get (checked, not assumed). Viscous friction ``F qd`` is
applied explicitly as a joint torque, so ``h = C qd + F qd + g`` is exactly
what the simulated plant feels.

The dynamics model, M(q), h(q, qd) and the inverse dynamics, is the URDF's rigid
chain (``hri_envs.dynamics``, compiled in ``hri_envs.dynamics_kernel``): the numbers
of PyBullet's ``calculateMassMatrix`` and ``calculateInverseDynamics`` to ~1e-15
relative (tests/hri_envs/test_dynamics.py), for every robot in one call instead of
one PyBullet call per robot and quantity.

Fidelity (``fidelity=``): ``"paper"`` (the default, and what ``hri reproduce`` runs)
steps that loop at ``physics_hz``. Who integrates its plant is ``plant=``. With
``"chain"`` (the default) the compiled rigid chain does (dynamics_kernel.plant_period):
the plant's acceleration M^-1 (tau - C qd - g) from the URDF's chain (qdd_ref itself
where no torque of a robot is clipped, since then tau = M qdd_ref + C qd + g), then
qd += qdd dt, q += qd dt, which is PyBullet's own step to ~1e-15 wherever PyBullet adds
nothing: no contact and no joint limit acting (its joint motors are off, its damping
zero).
A period goes to PyBullet instead when a joint is within LIMIT_MARGIN of a URDF limit or
faster than PLANT_SPEED_CAP at the start of any of its steps, or when the robots' hulls
at the period's start (sim_kernels.contact_free) do not keep every robot CONTACT_MARGIN
from the others and from the floor by more than the period's joint speeds can carry
any point. So PyBullet still decides every contact and every limit, and the cost of a
period falls from ~70 us a physics step (PyBullet's stepping, its state reads and
torque writes) to ~4. ``"bullet"`` steps PyBullet at every physics step, the reference
the tests hold the chain to (tests/hri_envs/test_plant.py). ``"ideal"`` is the
ideal-actuator mode for training: once per control period the torque M qdd_ref + h
of the period's start is clipped to the limits exactly as above; the acceleration
those torques give (qdd_ref, or M^-1 (tau - h) where a torque was clipped) is held
over the period and integrated exactly (q += qd T + qdd T^2 / 2, qd += qdd T), and
PyBullet measures every distance on the new joint state (sent to it lazily, robot by
robot, when a query reads it).

Cost: a PyBullet call through ``BulletClient`` costs a Python attribute lookup and a
wrapper call besides the call itself, and the inner loop makes seven calls per
physics step, so the hot paths call the ``pybullet`` functions with the client id
directly. The joint state is read once per physics state and cached (the control
tick's first read is the inner loop's last), and M(q), h(q, qd) are kept for the
current state, so the shield's dynamics terms cost no further call.
"""

from __future__ import annotations

import os
import sys
import warnings
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from hri_envs.checks import all_finite, check_number, check_positive_int
from hri_envs.distance_bounds import (
    DISTANCE_BOUND_SLACK,
    FIRST_BOUNDS,
    NEAREST_AXIS_ROUNDS,
    by_bound,
    capsule_poses,
    distance_bounds,
    link_hulls,
    robot_reach,
)
from hri_envs.dynamics import GRAVITY, RigidChain
from hri_envs.dynamics import bias as chain_bias
from hri_envs.dynamics import inverse_dynamics as chain_inverse_dynamics
from hri_envs.dynamics import mass_matrix as chain_mass_matrix
from hri_envs.errors import ConfigurationError, HeadlessGuiWarning, StateError
from hri_envs.native_output import quiet_native_output
from hri_envs.robot import LINK_NAMES

with quiet_native_output():  # PyBullet prints its build banner when imported
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

try:  # compiled per-tick geometry (numba is a runtime dependency; numpy is the reference)
    from hri_envs.sim_kernels import capsule_poses as _capsule_poses
    from hri_envs.sim_kernels import chain_period as _chain_period_kernel
    from hri_envs.sim_kernels import distance_bounds as _distance_bounds_kernel
    from hri_envs.sim_kernels import smallest as _smallest
    from hri_envs.sim_kernels import tighten as _tighten
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _capsule_poses = _chain_period_kernel = _distance_bounds_kernel = None
    _smallest = _tighten = None
try:
    from hri_envs.dynamics_kernel import computed_torque as _computed_torque
    from hri_envs.dynamics_kernel import ideal_step as _ideal_step
    from hri_envs.dynamics_kernel import mass_and_bias as _mass_and_bias
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _computed_torque = _ideal_step = _mass_and_bias = None

ROBOT_URDF = "mobile_smart_six.urdf"
ARM_JOINT_NAMES = ("base_x", "base_y", "j1", "j2", "j3", "j4", "j5", "j6")
# Distance (m) up to which closest points are searched for the true human-robot distance.
MAX_DISTANCE_QUERY = 20.0
STATION_MARKER_RADIUS = 0.35
STATION_MARKER_HEIGHT = 0.01
LOAD_HALF_EXTENTS = (0.45, 0.45, 0.04)
HUMAN_RGBA = (0.95, 0.55, 0.2, 1.0)
# Where bodies wait when not in the scene (below the floor, far from every query).
HIDDEN_POSITION = (0.0, 0.0, -50.0)
# "paper": computed torque at physics_hz; "ideal": ideal actuators (module docstring).
FIDELITIES = ("paper", "ideal")
# Who integrates the paper fidelity's plant: "chain", the compiled rigid chain wherever
# no contact or joint limit can act (PyBullet elsewhere), or "bullet", PyBullet always.
PLANTS = ("chain", "bullet")
# The compiled plant hands a control period to PyBullet when a joint comes this close to
# a URDF limit (m or rad; PyBullet's limit constraints act from the limit on), a joint
# is faster than PLANT_SPEED_CAP (PyBullet clamps coordinate speeds at 100), or a robot
# may come within CONTACT_MARGIN (m) of another robot or of the floor (Bullet's default
# contact breaking threshold is 0.02 m).
LIMIT_MARGIN = 1e-3
PLANT_SPEED_CAP = 50.0
CONTACT_MARGIN = 0.03
# The platform's frame (LINK_NAMES): only the horizontal base joints move it.
_PLATFORM_FRAME = LINK_NAMES.index("platform")


@dataclass(frozen=True)
class Capsule:
    """A human bone: a capsule of ``radius`` whose axis joins skeleton points i and j."""

    i: int
    j: int
    radius: float
    length: float


@dataclass(frozen=True)
class CameraSpec:
    """A fixed camera for headless rendering (TinyRenderer)."""

    target: tuple[float, float, float] = (0.0, 0.0, 0.5)
    distance: float = 15.0
    yaw: float = 30.0
    pitch: float = -55.0
    fov_deg: float = 45.0
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        if len(self.target) != 3:
            raise ConfigurationError(f"camera.target must be (x, y, z), got {self.target!r}")
        for k, value in enumerate(self.target):
            check_number(f"camera.target[{k}]", value)
        check_number("camera.distance", self.distance, low=0.0)
        check_number("camera.yaw", self.yaw)
        check_number("camera.pitch", self.pitch)
        check_number("camera.fov_deg", self.fov_deg, low=0.0, high=179.0)
        check_positive_int("camera.width", self.width)
        check_positive_int("camera.height", self.height)


@dataclass(frozen=True)
class InnerLoopReport:
    """What one control period of the computed-torque loop did.

    Attributes:
        torques: applied motor torques at the last physics step, (N, 8).
        saturated: per joint, number of physics steps whose torque was clipped, (N, 8).
        qdd_measured: mean measured joint acceleration over the period, (N, 8).
    """

    torques: np.ndarray
    saturated: np.ndarray
    qdd_measured: np.ndarray


class BulletWorld:
    """One PyBullet client with the cell: robots, human capsules, load, stations.

    Args:
        n_robots: number of mobile manipulators.
        tau_max: torque limits per joint, (8,).
        friction: viscous friction coefficients per joint, (8,).
        physics_hz: physics rate.
        gui: open the PyBullet GUI instead of DIRECT mode; without a display, or
            with another GUI world open, DIRECT with a HeadlessGuiWarning.
        human_capsules: the human's bones as capsules between two skeleton
            points; empty for a cell without a human body.
        stations: name -> (x, y) markers drawn on the floor.
        n_loads: number of load bodies (kinematic, posed by the caller).
        fidelity: ``"paper"`` (computed torque at ``physics_hz``) or ``"ideal"``
            (ideal actuators, for training); see the module docstring.
        plant: who integrates the paper fidelity's plant: ``"chain"`` (compiled,
            PyBullet's numbers to rounding; PyBullet where a contact or a joint limit may
            act) or ``"bullet"`` (PyBullet at every physics step); module docstring.
    """

    def __init__(
        self,
        *,
        n_robots: int,
        tau_max: np.ndarray,
        friction: np.ndarray,
        physics_hz: float = 1000.0,
        gui: bool = False,
        human_capsules: Sequence[Capsule] = (),
        stations: dict[str, tuple[float, float]] | None = None,
        n_loads: int = 1,
        fidelity: str = "paper",
        plant: str = "chain",
    ) -> None:
        if fidelity not in FIDELITIES:
            raise ConfigurationError(f"fidelity must be one of {FIDELITIES}, got {fidelity!r}")
        if plant not in PLANTS:
            raise ConfigurationError(f"plant must be one of {PLANTS}, got {plant!r}")
        if n_robots < 1:
            raise ConfigurationError(f"n_robots must be >= 1, got {n_robots}")
        if not np.isfinite(physics_hz) or physics_hz <= 0:
            raise ConfigurationError(f"physics_hz must be positive, got {physics_hz}")
        # What a copy or reopen() rebuilds the client from.
        self._config: dict[str, Any] = {
            "n_robots": n_robots, "tau_max": tau_max, "friction": friction,
            "physics_hz": physics_hz, "gui": gui, "human_capsules": tuple(human_capsules),
            "stations": dict(stations or {}), "n_loads": n_loads, "fidelity": fidelity,
            "plant": plant,
        }
        self._configure(self._config)
        self._connect()

    def _configure(self, config: dict[str, Any]) -> None:
        """The client-independent attributes, from the constructor arguments."""
        self._config = config
        self.n_robots = config["n_robots"]
        self.dt = 1.0 / config["physics_hz"]
        self.tau_max = np.asarray(config["tau_max"], dtype=float)
        self.friction = np.asarray(config["friction"], dtype=float)
        self.human_capsules = config["human_capsules"]
        self._bone_i = np.array([c.i for c in self.human_capsules], dtype=int)
        self._bone_j = np.array([c.j for c in self.human_capsules], dtype=int)
        self._bone_half = np.array([0.5 * c.length for c in self.human_capsules])
        self._bone_radius = np.array([c.radius for c in self.human_capsules])
        self.fidelity = config.get("fidelity", "paper")
        self.plant = config.get("plant", "chain")
        # the paper fidelity's control periods by who integrated them (diagnostics)
        self.plant_periods = {"chain": 0, "bullet": 0}
        # the robots' dynamics model, the URDF's rigid chain (module docstring)
        self._chain = _robot_chain()
        self._closed = True
        self.gui = False  # whether the open client is a GUI one (see _gui_mode)
        self._fell_back = False

    def _connect(self) -> None:
        """Open a client in the mode :func:`_gui_mode` allows and build the scene in it."""
        cfg = self._config
        self.gui = _gui_mode(cfg["gui"], warn=not self._fell_back)
        self._fell_back = bool(cfg["gui"]) and not self.gui  # reopen() does not warn again
        with quiet_native_output():  # "argv[0]=" on every connection
            self._bc = BulletClient(connection_mode=pybullet.GUI if self.gui else pybullet.DIRECT)
        self._closed = False
        self._cid = self._bc._client  # for direct pybullet calls (module docstring)
        self._state: tuple[np.ndarray, np.ndarray] | None = None  # (q, qd) of this state
        self._dynamics: dict[str, np.ndarray] = {}  # M, h at that state
        self._robot_pending = [False] * self.n_robots  # joints not yet sent (ideal mode)
        self._load_poses: dict[int, tuple] = {}  # the pose each load was last given
        self._load_pending: dict[int, tuple] = {}  # those PyBullet has not been sent
        if self.gui:
            global _gui_world
            _gui_world = weakref.ref(self)
        bc = self._bc
        bc.setGravity(0.0, 0.0, -9.81)
        bc.setTimeStep(self.dt)
        bc.setPhysicsEngineParameter(numSubSteps=0, deterministicOverlappingPairs=1)
        self._add_floor()
        self.robots = [self._load_robot() for _ in range(self.n_robots)]
        self.joint_indices = self._find_joints(self.robots[0])
        self._link_index = self._find_links(self.robots[0])
        self.human_bones = [self._add_capsule(c) for c in self.human_capsules]
        self._bone_axes: tuple[np.ndarray, np.ndarray] | None = None  # (centres, z axes)
        self._bone_pending = [False] * len(self.human_bones)  # poses not yet sent
        self._hulls = link_hulls(self._urdf_path(), self._link_index)
        self._q_lo, self._q_hi = self._joint_limits(self.robots[0])
        self._reach = robot_reach(self._urdf_path(), self._hulls)
        self._pairs: dict[tuple[int, ...], list[tuple[int, int, int, int]]] = {}
        self.loads = [self._add_load() for _ in range(cfg["n_loads"])]
        for xy in cfg["stations"].values():
            self._add_station_marker(xy)

    # ------------------------------------------------------------------ building
    def _add_floor(self) -> None:
        bc = self._bc
        col = bc.createCollisionShape(pybullet.GEOM_PLANE)
        vis = bc.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=[15.0, 15.0, 0.001], rgbaColor=[0.85, 0.85, 0.82, 1]
        )
        self.floor = bc.createMultiBody(0, col, vis, [0.0, 0.0, 0.0])

    @staticmethod
    def _urdf_path():
        return resources.files("hri_envs") / "assets" / ROBOT_URDF

    def _load_robot(self) -> int:
        path = self._urdf_path()
        if not path.is_file():
            raise ConfigurationError(f"robot URDF not found: {path}")
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        body = self._bc.loadURDF(str(path), [0, 0, 0], useFixedBase=True, flags=flags)
        n_joints = self._bc.getNumJoints(body)
        for link in range(-1, n_joints):
            # Bullet damps link velocities by default; the plant model has none.
            self._bc.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0)
        return body

    def _find_joints(self, body: int) -> list[int]:
        names = {
            self._bc.getJointInfo(body, j)[1].decode(): j
            for j in range(self._bc.getNumJoints(body))
        }
        missing = [n for n in ARM_JOINT_NAMES if n not in names]
        if missing:
            raise ConfigurationError(f"robot URDF lacks joints {missing}")
        return [names[n] for n in ARM_JOINT_NAMES]

    def _joint_limits(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """The URDF limits of the joints (lower, upper), +-inf where there is none."""
        lo, hi = np.full(len(self.joint_indices), -np.inf), np.full(len(self.joint_indices), np.inf)
        for k, j in enumerate(self.joint_indices):
            info = self._bc.getJointInfo(body, j)
            if info[8] <= info[9]:  # PyBullet: no limit when lower > upper
                lo[k], hi[k] = info[8], info[9]
        return lo, hi

    def _find_links(self, body: int) -> dict[str, int]:
        return {
            self._bc.getJointInfo(body, j)[12].decode(): j
            for j in range(self._bc.getNumJoints(body))
        }

    def _add_capsule(self, capsule: Capsule) -> int:
        bc = self._bc
        col = bc.createCollisionShape(
            pybullet.GEOM_CAPSULE, radius=capsule.radius, height=capsule.length
        )
        vis = bc.createVisualShape(
            pybullet.GEOM_CAPSULE, radius=capsule.radius, length=capsule.length,
            rgbaColor=HUMAN_RGBA,
        )
        # Static (mass 0) bodies, posed kinematically every control tick. They take
        # part in distance queries but not in contact dynamics: a touch is measured
        # (min distance <= 0) and reported, never a force on the robots.
        body = bc.createMultiBody(0, col, vis, HIDDEN_POSITION)
        bc.setCollisionFilterGroupMask(body, -1, 0, 0)
        return body

    def _add_load(self) -> int:
        vis = self._bc.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=LOAD_HALF_EXTENTS, rgbaColor=[0.55, 0.35, 0.2, 1]
        )
        return self._bc.createMultiBody(0, -1, vis, HIDDEN_POSITION)

    def _add_station_marker(self, xy: tuple[float, float]) -> None:
        vis = self._bc.createVisualShape(
            pybullet.GEOM_CYLINDER,
            radius=STATION_MARKER_RADIUS,
            length=STATION_MARKER_HEIGHT,
            rgbaColor=[0.2, 0.6, 0.3, 1],
        )
        self._bc.createMultiBody(0, -1, vis, [xy[0], xy[1], STATION_MARKER_HEIGHT / 2])

    # ------------------------------------------------------------------ robots
    def reset_robots(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Set joint positions and velocities of every robot, (N, 8) each."""
        q, qd = self._check_joint_array(q, "q"), self._check_joint_array(qd, "qd")
        self._state = None
        self._dynamics = {}
        self._robot_pending = [False] * self.n_robots
        for body, qi, qdi in zip(self.robots, q, qd, strict=True):
            for j, qj, qdj in zip(self.joint_indices, qi, qdi, strict=True):
                self._bc.resetJointState(body, j, qj, qdj)
            # Free the joints from PyBullet's default velocity motors.
            self._bc.setJointMotorControlArray(
                body, self.joint_indices, pybullet.VELOCITY_CONTROL, forces=[0.0] * 8
            )

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured joint positions and velocities, (N, 8) each."""
        if self._state is None:
            self._state = self._read_state()
        q, qd = self._state
        return q.copy(), qd.copy()

    def _read_state(self) -> tuple[np.ndarray, np.ndarray]:
        get, idx, cid = pybullet.getJointStates, self.joint_indices, self._cid
        q = np.empty((self.n_robots, 8))
        qd = np.empty((self.n_robots, 8))
        for i, body in enumerate(self.robots):
            states = get(body, idx, physicsClientId=cid)
            q[i] = [s[0] for s in states]
            qd[i] = [s[1] for s in states]
        return q, qd

    def _at_state(self, q: np.ndarray, qd: np.ndarray | None = None) -> bool:
        """Whether q (and qd) are the cached current state, so its memo applies."""
        if self._state is None:
            return False
        return np.array_equal(q, self._state[0]) and (
            qd is None or np.array_equal(qd, self._state[1]))

    def current_dynamics(self) -> tuple[np.ndarray, np.ndarray]:
        """M(q) (N, 8, 8) and h(q, qd) (N, 8) at the current physics state (copies).

        The numbers of ``mass_matrix(q)`` and ``bias(q, qd)`` at that state, computed
        once per state, without the argument checks and state comparisons of those
        calls (the env's per-tick path: the shield state and the SSM metric).
        """
        if self._closed:
            raise StateError("the simulation is closed")
        if self._state is None:
            self._state = self._read_state()
        dyn = self._dynamics
        if "M" not in dyn or "h" not in dyn:
            dyn["M"], dyn["h"] = self._chain_dynamics(*self._state)
        return dyn["M"].copy(), dyn["h"].copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) per robot, (N, 8, 8)."""
        q = self._check_joint_array(q, "q")
        if self._at_state(q) and "M" in self._dynamics:
            return self._dynamics["M"].copy()
        out = self._chain_dynamics(q, np.zeros(q.shape))[0]
        if self._at_state(q):
            self._dynamics["M"] = out.copy()
        return out

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """h(q, qd) = C qd + F qd + g per robot, (N, 8)."""
        q, qd = self._check_joint_array(q, "q"), self._check_joint_array(qd, "qd")
        if self._at_state(q, qd) and "h" in self._dynamics:
            return self._dynamics["h"].copy()
        out = self._chain_dynamics(q, qd)[1]
        if self._at_state(q, qd):
            self._dynamics["h"] = out.copy()
        return out

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Motor torques M qdd + C qd + F qd + g that give qdd, (N, 8)."""
        q = self._check_joint_array(q, "q")
        qd = self._check_joint_array(qd, "qd")
        qdd = self._check_joint_array(qdd, "qdd")
        return self._inverse_dynamics(q, qd, qdd)

    def _inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        mass, h = self._chain_dynamics(q, qd)
        return np.matmul(mass, qdd[..., None])[..., 0] + h

    def _chain_dynamics(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, h) of the robots' rigid chain (hri_envs.dynamics), the friction F qd in h."""
        c = self._chain
        if _mass_and_bias is None:  # pragma: no cover - numba missing: the reference
            mass = np.array([chain_mass_matrix(c, qi) for qi in q])
            h = np.array([chain_bias(c, qi, qdi) for qi, qdi in zip(q, qd, strict=True)])
            return mass, h + self.friction * qd
        return _mass_and_bias(np.ascontiguousarray(q), np.ascontiguousarray(qd), self.friction,
                              c.rot, c.pos, c.axis, c.prismatic, c.mass, c.com, c.inertia,
                              GRAVITY)

    def run_inner_loop(self, qdd_ref: np.ndarray, n_steps: int, *,
                       link_pos: np.ndarray | None = None,
                       link_rot: np.ndarray | None = None) -> InnerLoopReport:
        """Track ``qdd_ref`` (N, 8) for ``n_steps`` physics steps with computed torque.

        In the ideal-actuator mode the period is one exact step of n_steps * dt
        (module docstring); ``saturated`` then counts each clipped joint n_steps times.
        With ``plant="chain"`` the paper fidelity integrates the period itself when the
        robots' URDF link frames at the present state, ``link_pos`` (N, 10, 3) and
        ``link_rot`` (N, 10, 3, 3) as hri_envs.kinematics gives them, show that no
        contact can start; without them PyBullet steps it.
        """
        qdd_ref = self._check_joint_array(qdd_ref, "qdd_ref")
        if n_steps < 1:
            raise ConfigurationError(f"n_steps must be >= 1, got {n_steps}")
        if self.fidelity == "ideal":
            return self._ideal_period(qdd_ref, n_steps)
        if self.plant == "chain" and link_pos is not None and link_rot is not None \
                and _chain_period_kernel is not None and not self.gui:
            report = self._chain_period(qdd_ref, n_steps, link_pos, link_rot)
            if report is not None:
                self.plant_periods["chain"] += 1
                return report
        self.plant_periods["bullet"] += 1
        self.sync_robots()  # PyBullet steps from the state the chain integrated
        # One compiled call per physics step computes every robot's torque from the
        # chain (hri_envs.dynamics_kernel.computed_torque), between the joint reads and
        # the torque writes that PyBullet needs per robot.
        q, qd = self.joint_state()
        qd_start = qd.copy()  # q and qd are refilled in place
        c = self._chain
        torques, applied = np.empty(q.shape), np.empty(q.shape)
        saturated = np.zeros(q.shape, dtype=np.int64)
        get, motor = pybullet.getJointStates, pybullet.setJointMotorControlArray
        step, cid = pybullet.stepSimulation, self._cid
        torque_mode, idx = pybullet.TORQUE_CONTROL, self.joint_indices
        qdd_ref = np.ascontiguousarray(qdd_ref)
        for k in range(n_steps):
            if k:
                for i, body in enumerate(self.robots):
                    states = get(body, idx, physicsClientId=cid)
                    q[i] = [s[0] for s in states]
                    qd[i] = [s[1] for s in states]
            self._computed_torque(q, qd, qdd_ref, c, torques, saturated, applied)
            for body, forces in zip(self.robots, applied.tolist()):
                motor(body, idx, torque_mode, forces=forces, physicsClientId=cid)
            step(physicsClientId=cid)
        self._dynamics = {}
        self._state = self._read_state()
        qdd_measured = (self._state[1] - qd_start) / (n_steps * self.dt)
        return InnerLoopReport(torques=torques, saturated=saturated,
                               qdd_measured=qdd_measured)

    def _chain_period(self, qdd_ref: np.ndarray, n_steps: int, link_pos: np.ndarray,
                      link_rot: np.ndarray) -> InnerLoopReport | None:
        """The paper loop's period with the plant integrated by the compiled chain
        (dynamics_kernel.plant_period), or None where PyBullet must step it: a joint near
        a URDF limit or too fast, or a robot that may touch another or the floor within
        the period (sim_kernels.contact_free, on how far the period's joint speeds can
        carry any point: the base speeds plus the arm speeds times the robot's reach).
        Both in one compiled call, sim_kernels.chain_period."""
        if self._state is None:
            self._state = self._read_state()
        q0, qd0 = self._state
        c = self._chain
        _, frame, centre, axis, half, radius, box_axes, box_half = self._hulls
        status, q, qd, torques, saturated, qdd_measured = _chain_period_kernel(
            q0, qd0, qdd_ref, self.friction, self.tau_max, c.rot, c.pos, c.axis,
            c.prismatic, c.mass, c.com, c.inertia, GRAVITY, self.dt, n_steps, self._q_lo,
            self._q_hi, LIMIT_MARGIN, PLANT_SPEED_CAP,
            np.ascontiguousarray(link_pos, dtype=float),
            np.ascontiguousarray(link_rot, dtype=float), frame, centre, axis, half, radius,
            box_axes, box_half, _PLATFORM_FRAME, float(self._reach), CONTACT_MARGIN)
        if status:
            return None
        self._dynamics = {}
        self._state = (q, qd)
        self._robot_pending = [True] * self.n_robots  # sent when a query reads a robot
        return InnerLoopReport(torques=torques, saturated=saturated, qdd_measured=qdd_measured)

    def _computed_torque(self, q, qd, qdd_ref, c, torques, saturated, applied) -> None:
        """One physics step's clipped computed torque (dynamics_kernel.computed_torque)."""
        if _computed_torque is not None:
            _computed_torque(q, qd, qdd_ref, self.friction, self.tau_max, c.rot, c.pos, c.axis,
                             c.prismatic, c.mass, c.com, c.inertia, GRAVITY, torques,
                             saturated, applied)
            return
        for r in range(q.shape[0]):  # pragma: no cover - numba missing: the reference
            felt = self.friction * qd[r]
            tau = chain_inverse_dynamics(c, q[r], qd[r], qdd_ref[r]) + felt
            torques[r] = np.clip(tau, -self.tau_max, self.tau_max)
            saturated[r] += torques[r] != tau
            applied[r] = torques[r] - felt

    def _ideal_period(self, qdd_ref: np.ndarray, n_steps: int) -> InnerLoopReport:
        """One control period with ideal actuators: exact integration of the acceleration
        that the clipped computed torque gives at the period's start."""
        if self._state is None:
            self._state = self._read_state()
        q, qd = self._state  # read only: the new state replaces them
        # the paper loop's first torque, M qdd_ref + h, from the state's M(q), h(q, qd)
        # (the env asks for them every tick anyway: the shield's state, the SSM metric)
        mass, h = self.current_dynamics()
        period = n_steps * self.dt
        shape = q.shape
        torques, hit = np.empty(shape), np.empty(shape, dtype=np.bool_)
        q_new, qd_new = np.empty(shape), np.empty(shape)
        if _ideal_step is not None:
            clipped = _ideal_step(q, qd, np.ascontiguousarray(qdd_ref), mass, h, self.tau_max,
                                  period, torques, hit, q_new, qd_new)
        else:  # pragma: no cover - numba missing: the reference
            tau = np.matmul(mass, qdd_ref[..., None])[..., 0] + h
            torques[:] = np.minimum(np.maximum(tau, -self.tau_max), self.tau_max)
            hit[:] = torques != tau
            clipped = True  # integrated below
        qdd = qdd_ref.copy()
        if clipped:
            if hit.any():  # the acceleration the clipped torques give: M qdd = tau - h
                qdd = np.linalg.solve(mass, (torques - h)[..., None])[..., 0]
            q_new = q + qd * period + (0.5 * period * period) * qdd
            qd_new = qd + qdd * period
        self._dynamics = {}
        self._state = (q_new, qd_new)
        # PyBullet learns the new joints when a distance query reads a robot (the
        # state itself lives here): typically one or two of the robots a tick
        self._robot_pending = [True] * self.n_robots
        if self.gui:
            self.sync_robots()
        return InnerLoopReport(torques=torques, saturated=hit.astype(int) * n_steps,
                               qdd_measured=qdd)

    # ------------------------------------------------------------------ human and load
    def set_human_points(self, points: np.ndarray) -> None:
        """Pose the human's capsules on the skeleton ``points`` (n_o, 3).

        The capsules take no part in the physics (no collision group), so PyBullet is
        told a capsule's pose only when something reads it: the pruned distance query of
        that capsule, or :meth:`sync_human` (rendering, copies, the GUI, full queries).
        A query then sees the very pose an eager placement would have set.
        """
        points = np.ascontiguousarray(points, dtype=float)
        if _capsule_poses is not None:
            centres, quats, axes = _capsule_poses(points, self._bone_i, self._bone_j)
        else:
            centres, quats, axes = capsule_poses(points, self._bone_i, self._bone_j)
        self._bone_axes = (centres, axes)
        self._bone_poses = (centres, quats)
        self._bone_pending = [True] * len(self.human_bones)
        if self.gui:
            self.sync_human()

    def _place_bone(self, bone: int) -> None:
        """Send capsule ``bone``'s pending pose to PyBullet (see set_human_points)."""
        if self._bone_pending[bone]:
            centres, quats = self._bone_poses
            pybullet.resetBasePositionAndOrientation(
                self.human_bones[bone], centres[bone].tolist(), quats[bone].tolist(),
                physicsClientId=self._cid)
            self._bone_pending[bone] = False

    def _place_robot(self, r: int) -> None:
        """Send robot ``r``'s joint state to PyBullet (ideal mode, see _ideal_period)."""
        q, qd = self._state
        pybullet.resetJointStatesMultiDof(
            self.robots[r], self.joint_indices, [[v] for v in q[r].tolist()],
            [[v] for v in qd[r].tolist()], physicsClientId=self._cid)
        self._robot_pending[r] = False

    def sync_robots(self) -> None:
        """Send every robot's pending joint state to PyBullet (the ideal mode integrates
        the joints itself and tells PyBullet when a query reads them)."""
        for r, pending in enumerate(self._robot_pending):
            if pending:
                self._place_robot(r)

    def sync_human(self) -> None:
        """Send every pending capsule pose to PyBullet (see set_human_points)."""
        if any(self._bone_pending):
            for bone in range(len(self.human_bones)):
                self._place_bone(bone)

    def hide_human(self) -> None:
        self._bone_axes = None
        self._bone_pending = [False] * len(self.human_bones)
        for body in self.human_bones:
            self._bc.resetBasePositionAndOrientation(body, HIDDEN_POSITION, (0, 0, 0, 1))

    def set_load_pose(
        self, index: int, position: np.ndarray, quaternion: Sequence[float] = (0, 0, 0, 1)
    ) -> None:
        """Place load ``index``; loads are kinematic: their weight is not simulated.

        A load has no collision shape, so only a rendering (or a copy) reads its pose:
        PyBullet is told then (or at once in GUI mode).
        """
        pose = (tuple(np.asarray(position, dtype=float).tolist()), tuple(quaternion))
        if self._load_poses.get(index) == pose:  # a load at rest: nothing to send
            return
        self._load_poses[index] = pose
        self._load_pending[index] = pose
        if self.gui:
            self._sync_loads()

    def _sync_loads(self) -> None:
        """Send the loads' pending poses to PyBullet (see set_load_pose)."""
        for index, (position, quaternion) in self._load_pending.items():
            pybullet.resetBasePositionAndOrientation(self.loads[index], position, quaternion,
                                                     physicsClientId=self._cid)
        self._load_pending.clear()

    def min_human_robot_distance(
        self, robots: Sequence[int] | None = None, *,
        link_pos: np.ndarray | None = None, link_rot: np.ndarray | None = None,
    ) -> float:
        """True geometric distance between the human's capsules and robot links (m).

        Over every robot, or the given robot indices only. Negative values are
        penetration depths; ``inf`` when there is no human.

        With the robots' URDF link frames ``link_pos`` (N, 10, 3) and ``link_rot``
        (N, 10, 3, 3) (LINK_NAMES order, as hri_envs.kinematics gives them) the same
        value costs a few (bone, link) queries instead of every (bone, robot) one: a
        pair's distance is at least that between the capsule's axis and the axis of a
        capsule holding the link's collision primitive (or its bounding sphere), or the
        gap along an axis of the box holding the primitive or along the axis through
        the nearest points of bone and box, less the bone's radius and
        DISTANCE_BOUND_SLACK, so the pairs are queried in the order of that bound until
        the bound passes the best distance found (a link query returns the very number
        of the whole-body query).
        """
        if link_pos is None or link_rot is None or self._bone_axes is None \
                or not self.human_bones:
            bodies = self.robots if robots is None else [self.robots[i] for i in robots]
            closest, cid = pybullet.getClosestPoints, self._cid
            self.sync_human()
            self.sync_robots()
            best = np.inf
            for bone in self.human_bones:
                for robot in bodies:
                    pts = closest(bone, robot, MAX_DISTANCE_QUERY, physicsClientId=cid)
                    if pts:
                        best = min(best, min(pt[8] for pt in pts))
            return float(best)
        rows = tuple(range(self.n_robots)) if robots is None else tuple(robots)
        link_pos, link_rot = np.asarray(link_pos, dtype=float), np.asarray(link_rot, dtype=float)
        if robots is not None:
            link_pos, link_rot = link_pos[list(rows)], link_rot[list(rows)]
        flat = self._distance_bounds(link_pos, link_rot).ravel()
        pairs = self._pairs.get(rows)
        if pairs is None:  # (bone, its body, robot, its body, link) of each flat bound index
            links = self._hulls[0].tolist()
            pairs = self._pairs[rows] = [
                (bone, self.human_bones[bone], r, self.robots[r], link)
                for bone in range(len(self.human_bones)) for r in rows for link in links]
        if _smallest is not None and flat.size > FIRST_BOUNDS:
            # the smallest bounds, tightened by the nearest axis (only these need it),
            # then, if the best is not yet below every other bound, the rest in order
            idx, val = _smallest(flat, FIRST_BOUNDS + 1)
            first, tight = self._tightened(idx[:FIRST_BOUNDS], val[:FIRST_BOUNDS], link_pos,
                                           link_rot)
            best = self._closest_in_order(zip(first.tolist(), tight.tolist()), pairs, np.inf)
            if val[FIRST_BOUNDS] < best:
                best = self._closest_in_order(islice(by_bound(flat), FIRST_BOUNDS, None),
                                              pairs, best)
        else:
            best = self._closest_in_order(by_bound(flat), pairs, np.inf)
        return float(best)

    def _closest_in_order(self, ordered, pairs, best: float) -> float:
        """Query the (bone, link) pairs of ``ordered`` ((flat index, bound) in
        nondecreasing bound) until a bound reaches the best distance: the best."""
        pending, closest, cid = self._bone_pending, pybullet.getClosestPoints, self._cid
        moved = self._robot_pending
        for k, lb in ordered:
            if lb >= best or lb > MAX_DISTANCE_QUERY:
                return best
            bone, body, r, robot, link = pairs[k]
            if pending[bone]:
                self._place_bone(bone)
            if moved[r]:
                self._place_robot(r)
            for pt in closest(body, robot, MAX_DISTANCE_QUERY, linkIndexB=link,
                              physicsClientId=cid):
                if pt[8] < best:
                    best = pt[8]
        return best

    def _distance_bounds(self, link_pos: np.ndarray, link_rot: np.ndarray,
                         slack: float = DISTANCE_BOUND_SLACK) -> np.ndarray:
        """Lower bounds (bones, robots, links) on the (bone, link) surface distances: the
        compiled ones without the nearest axis (``_tightened`` adds it where it counts),
        or the numpy reference with it."""
        _, frame, centre, axis, half, radius, box_axes, box_half = self._hulls
        mid, bone_axis = self._bone_axes
        if _distance_bounds_kernel is not None:
            return _distance_bounds_kernel(
                np.ascontiguousarray(link_pos), np.ascontiguousarray(link_rot), frame, centre,
                axis, half, radius, box_axes, box_half, mid, bone_axis, self._bone_half,
                self._bone_radius, slack)
        return self._distance_bounds_numpy(link_pos, link_rot, slack)

    def _tightened(self, flat: np.ndarray, low: np.ndarray, link_pos: np.ndarray,
                   link_rot: np.ndarray, slack: float = DISTANCE_BOUND_SLACK):
        """(pairs, bounds) of the flat pair indices ``flat`` with bounds ``low``, each bound
        raised to the nearest axis's, in nondecreasing order (sim_kernels.tighten)."""
        _, frame, centre, _, _, _, box_axes, box_half = self._hulls
        mid, bone_axis = self._bone_axes
        return _tighten(flat, low, np.ascontiguousarray(link_pos),
                        np.ascontiguousarray(link_rot), frame, centre, box_axes, box_half, mid,
                        bone_axis, self._bone_half, self._bone_radius, slack,
                        NEAREST_AXIS_ROUNDS)

    def _distance_bounds_numpy(self, link_pos: np.ndarray, link_rot: np.ndarray,
                               slack: float = DISTANCE_BOUND_SLACK, *,
                               nearest: bool = True) -> np.ndarray:
        """The numpy reference of the bounds for this world's robots and human
        (hri_envs.distance_bounds.distance_bounds)."""
        return distance_bounds(link_pos, link_rot, self._hulls, self._bone_axes,
                               self._bone_half, self._bone_radius, slack, nearest=nearest)

    # ------------------------------------------------------------------ rendering
    def render(self, camera: CameraSpec = CameraSpec()) -> np.ndarray:
        """An RGB image (H, W, 3) uint8 from a fixed camera, headless."""
        self.sync_human()
        self.sync_robots()
        self._sync_loads()
        bc = self._bc
        view = bc.computeViewMatrixFromYawPitchRoll(
            camera.target, camera.distance, camera.yaw, camera.pitch, 0.0, 2
        )
        proj = bc.computeProjectionMatrixFOV(
            camera.fov_deg, camera.width / camera.height, 0.1, 100.0
        )
        _, _, rgba, _, _ = bc.getCameraImage(
            camera.width, camera.height, view, proj, renderer=pybullet.ER_TINY_RENDERER
        )
        rgba = np.reshape(np.asarray(rgba, dtype=np.uint8), (camera.height, camera.width, 4))
        return np.ascontiguousarray(rgba[:, :, :3])

    # ------------------------------------------------------------------ lifecycle
    @property
    def n_bodies(self) -> int:
        return self._bc.getNumBodies()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def client_id(self) -> int:
        """The PyBullet physics client id (see :func:`is_connected`).

        Poses are sent to PyBullet when a query of this class reads them: call
        ``sync_human()`` and ``sync_robots()`` before querying the client directly
        (the loads, which only a rendering sees, are sent by ``render``).
        """
        return self._bc._client

    def close(self) -> None:
        """Disconnect the client; calling it twice is harmless."""
        if not self._closed:
            self._bc.disconnect()
            self._closed = True
            self._state, self._dynamics = None, {}

    def reopen(self) -> None:
        """Reconnect a closed world: a new client with the same scene (a no-op when open)."""
        if self._closed:
            self._connect()

    def __getstate__(self) -> dict[str, Any]:
        # A PyBullet client is a process-local connection id: a copy gets its own client,
        # rebuilt from the constructor arguments, with the joint states and body poses.
        state: dict[str, Any] = {"config": self._config, "closed": self._closed}
        if not self._closed:
            self.sync_human()
            self._sync_loads()
            state["joints"] = self.joint_state()
            state["poses"] = [
                self._bc.getBasePositionAndOrientation(b) for b in (*self.human_bones, *self.loads)
            ]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._configure(state["config"])
        if state["closed"]:
            return
        self._connect()
        self.reset_robots(*state["joints"])
        for body, (position, orientation) in zip(
            (*self.human_bones, *self.loads), state["poses"], strict=True
        ):
            self._bc.resetBasePositionAndOrientation(body, position, orientation)

    def _check_joint_array(self, arr: np.ndarray, name: str) -> np.ndarray:
        if self._closed:
            raise StateError("the simulation is closed")
        arr = np.asarray(arr, dtype=float)
        if arr.shape != (self.n_robots, 8):
            raise ConfigurationError(
                f"{name} must have shape ({self.n_robots}, 8), got {arr.shape}"
            )
        if not all_finite(arr):
            raise ConfigurationError(f"{name} contains NaN or inf")
        return arr


@lru_cache(maxsize=1)
def _robot_chain() -> RigidChain:
    """The robot's rigid chain (its URDF read once per process)."""
    return RigidChain.from_urdf(Path(str(BulletWorld._urdf_path())), ARM_JOINT_NAMES)


# The one GUI world of the process: PyBullet allows a single GUI connection per process.
_gui_world: weakref.ref[BulletWorld] | None = None


def is_connected(client_id: int) -> bool:
    """Whether PyBullet physics client ``client_id`` is connected (tests, diagnostics)."""
    return bool(pybullet.getConnectionInfo(physicsClientId=client_id)["isConnected"])


def _gui_mode(requested: bool, *, warn: bool = True) -> bool:
    """Whether a world asking for the GUI gets it: it falls back to DIRECT, with a
    HeadlessGuiWarning, without a display or while another GUI world is open."""
    if not requested:
        return False
    if not _display_available():
        # PyBullet's GUI without an X server prints "cannot connect to X server" and
        # blocks forever instead of failing.
        reason = "no display (DISPLAY is not set)"
    elif _gui_world is not None and (w := _gui_world()) is not None and not w.closed:
        reason = "another PyBullet GUI is open in this process (one per process)"
    else:
        return True
    if warn:
        warnings.warn(
            f"render_mode='human': {reason}; running headless (DIRECT) and showing "
            "nothing. Use render_mode='rgb_array' for frames.",
            HeadlessGuiWarning, stacklevel=5,
        )
    return False


def _display_available() -> bool:
    """Whether a GUI window can open: always off Linux, with an X or Wayland display on it."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
