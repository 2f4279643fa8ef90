"""TransportCore: the simulation core shared by the Gymnasium and PettingZoo envs.

One control tick (``tick``):

1. the cached kinematics of the current state give the CLIK terms
   ``qdd = a + b c_ddot + delta_u`` (eq. 10);
2. an optional control filter (the shield) replaces the held policy action;
3. the computed-torque inner loop tracks ``qdd`` for one control period;
4. c, c_dot integrate exactly under constant c_ddot; the human moves;
5. the new state's kinematics, safety field and safety metrics are computed
   and cached for the next tick.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hri_envs.cell import WorkCell
from hri_envs.clik import Clik, ClikGains
from hri_envs.errors import ConfigurationError, StateError
from hri_envs.formation import initial_configuration
from hri_envs.human import ScriptedHuman, VelocityHuman
from hri_envs.kinematics import KinematicsResult, forward_kinematics
from hri_envs.link_shapes import segment_radii
from hri_envs.perception import Perception, Tracker
from hri_envs.robot import RobotDynamicsParams, RobotLimits
from hri_envs.sim import BulletWorld, Capsule
from hri_envs.skeleton import BONES, HumanState
from hri_envs.task import NominalTrajectory, analytic_pose, scaled_reference, task_jacobian
from hri_envs.tick_state import TickKinematics
from shields.dict_init import dict_init
from shields.field import evaluate_field, evaluate_fields
from shields.robust import PerceptionBounds
from shields.state import ControlCommand, ShieldState

#: A control filter returns a ControlCommand, or a plain (c_ddot, delta_u) pair.
ControlFilter = Callable[
    [ShieldState, float, np.ndarray], "ControlCommand | tuple[float, np.ndarray]"]
HUMAN_MODES = ("scripted", "velocity", "none")
#: Every joint speed at most this (m/s, rad/s): the robots are stopped (DESIGN.md 5).
STOPPED_SPEED = 0.01


@dataclass(frozen=True)
class Rates:
    """Physics, control (CLIK + shield) and policy rates in Hz; each divides the previous."""

    physics_hz: float = 1000.0
    control_hz: float = 100.0
    policy_hz: float = 10.0

    def __post_init__(self) -> None:
        for name in ("physics_hz", "control_hz", "policy_hz"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ConfigurationError(f"{name} must be positive, got {v}")
        for hi, lo in (("physics_hz", "control_hz"), ("control_hz", "policy_hz")):
            ratio = getattr(self, hi) / getattr(self, lo)
            if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
                raise ConfigurationError(
                    f"{hi} / {lo} must be a whole number >= 1, got {ratio:g}"
                )

    @property
    def physics_per_control(self) -> int:
        return round(self.physics_hz / self.control_hz)

    @property
    def control_per_policy(self) -> int:
        return round(self.control_hz / self.policy_hz)


# F-bar sums the field over 3 robots x 8 segments, so with the robots still it is about
# 24 x the mean human-segment distance. The paper's 33 (calibrated to its robots) is
# reached here only when the human touches a link. The paper lets F-bar_min be chosen
# for a safety distance (Sec. IV); 68 is the field of this formation passing the
# human at ~0.5 m from its nearest link (the default scenario, agents/reproduce.py).
PAPER_FIELD_MIN = 33.0
CELL_FIELD_MIN = 68.0


@dataclass(frozen=True)
class SafetySpec:
    """Safety-field parameters (paper, Sec. VI) and the violation tolerance (DESIGN.md 5).

    ``field_min`` is calibrated to this cell (:data:`CELL_FIELD_MIN`), not the paper's
    :data:`PAPER_FIELD_MIN`: see its comment.

    Attributes:
        field_min, m_h, f_min: F-bar_min and the field's parameters (eq. 15).
        violation_rtol: a tick violates when F < F_min (1 - violation_rtol).
        robot_rate_rtol: a violating tick is robot-caused when the robots' share of
            dF/dt (the rate with the human frozen) is below -robot_rate_rtol * F_min
            per second: the numerical tolerance of DESIGN.md 5 (6.8e-5 /s at F_min = 68,
            about 1e-8 of F_min per control tick; robots held still by the protective
            stop show ~1e-10).
    """

    field_min: float = CELL_FIELD_MIN
    m_h: float = 0.1
    f_min: float = 0.1
    violation_rtol: float = 1e-6
    robot_rate_rtol: float = 1e-6


@dataclass(frozen=True)
class ActionScale:
    """Physical range of the normalised action: c_ddot in s/s^2, delta_u per joint.

    c_ddot_max brakes c_dot from 1 to 0 in 0.1 s; delta_u_max are the joint
    acceleration limits of the public 8-DOF model (m/s^2, rad/s^2).
    """

    c_ddot_max: float = 10.0
    delta_u_max: tuple[float, ...] = (0.5, 0.5, 20.0, 20.0, 20.0, 35.0, 45.0, 45.0)


@dict_init  # built every control tick (shields.dict_init)
@dataclass(frozen=True)
class TickRecord:
    """What one control tick did; the state fields are those at the END of the tick."""

    t: float
    c: float
    c_dot: float
    c_ddot: float
    delta_u: np.ndarray
    qdd_ref: np.ndarray
    qdd_measured: np.ndarray
    torques: np.ndarray
    saturated: int
    safety_field: float
    safety_field_per_robot: np.ndarray
    violation: bool
    robot_caused_violation: bool
    min_distance: float
    contact: bool
    tracking_error_pos: float
    tracking_error_rot: float
    robots_stopped: bool = True
    moving_contact: bool = False
    protective_stop: bool = False
    unavoidable_violation: bool = False
    #: the tick's speed-and-separation sample (hri_envs.ssm_metric), set by the views
    ssm: Any = None


class TransportCore:
    """Three mobile manipulators carrying loads through the cell while a human walks."""

    def __init__(
        self,
        *,
        cell: WorkCell | None = None,
        rates: Rates | None = None,
        safety: SafetySpec | None = None,
        clik_gains: ClikGains | None = None,
        action_scale: ActionScale | None = None,
        limits: RobotLimits | None = None,
        dynamics: RobotDynamicsParams | None = None,
        human: str = "scripted",
        human_schedule: list[tuple[float, float, float]] | None = None,
        human_jitter: tuple[float, float] | None = None,
        human_policy: Callable[[float, np.ndarray], np.ndarray] | None = None,
        clamp_time_scaling: bool = True,
        gui: bool = False,
        fidelity: str = "paper",
        plant: str = "chain",
        perception: Perception | None = None,
    ) -> None:
        if human not in HUMAN_MODES:
            raise ConfigurationError(f"human must be one of {HUMAN_MODES}, got {human!r}")
        self.cell = cell or WorkCell()
        self.rates = rates or Rates()
        self.clamp_time_scaling = bool(clamp_time_scaling)
        self.safety = safety or SafetySpec()
        self.limits = limits or RobotLimits()
        self.dynamics = dynamics or RobotDynamicsParams()
        self.action_scale = action_scale or ActionScale()
        self.human_mode = human
        self.human_jitter = human_jitter
        self.human_policy = human_policy
        self.n_robots = self.cell.n_robots
        self.dt = 1.0 / self.rates.control_hz
        if perception is not None and not isinstance(perception, Perception):
            raise ConfigurationError(
                f"perception must be a hri_envs.Perception or None, got {perception!r}")
        self.perception = perception if perception is not None else Perception()
        self.perception.check_rate(self.rates.control_hz)
        # what the shield reads of the human (hri_envs.perception); None: the true human
        self._tracker = None if self.perception.is_perfect else Tracker(self.perception, self.dt)
        self._seen: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

        gains = clik_gains or ClikGains()
        radius = gains.held_step_radius(self.dt)
        if radius >= 1.0 - 1e-9:
            raise ConfigurationError(
                f"control_hz = {self.rates.control_hz:g} makes the CLIK loop unstable with "
                f"its acceleration held over a period (spectral radius {radius:.3g} >= 1, "
                "ClikGains.held_step_radius): raise control_hz"
            )
        self.q0, self.rot_ref = initial_configuration(self.cell)
        self.j_sigma = task_jacobian(self.n_robots)
        self.clik = Clik(self.j_sigma, self.q0, gains)
        kin0 = forward_kinematics(self.q0, np.zeros_like(self.q0))
        pose0 = analytic_pose(
            kin0.ee_pos, kin0.ee_rot, kin0.ee_jacobian, kin0.ee_jdqd,
            np.zeros_like(self.q0), self.rot_ref,
        )
        self.trajectory = NominalTrajectory(
            self.j_sigma @ pose0.x.reshape(-1), self.cell.plan(),
            initial_rest=self.cell.initial_rest,
        )
        if human_schedule is None:
            human_schedule = self.cell.human_schedule()
        self._scripted = ScriptedHuman(human_schedule) if human == "scripted" else None
        start_xy = (human_schedule[0][1], human_schedule[0][2])
        self._velocity_human = VelocityHuman(start_xy) if human == "velocity" else None
        human_model = self._scripted or self._velocity_human
        capsules = () if human_model is None else _capsules(human_model)
        # the shield's clearance capsules (shields.clearance): links and bones
        self.seg_radius = segment_radii()
        self.human_bones = np.array([[c.i, c.j] for c in capsules], dtype=np.intp).reshape(-1, 2)
        self.bone_radius = np.array([c.radius for c in capsules], dtype=float)
        self.sim = BulletWorld(
            n_robots=self.n_robots,
            tau_max=self.limits.tau_max,
            friction=self.dynamics.viscous_friction,
            physics_hz=self.rates.physics_hz,
            gui=gui,
            human_capsules=capsules,
            stations=dict(self.cell.stations),
            n_loads=2,
            fidelity=fidelity,  # "paper" or "ideal" actuators (hri_envs.sim)
            plant=plant,  # who integrates the paper fidelity's plant
        )
        self._filter: ControlFilter | None = None
        self._human: ScriptedHuman | VelocityHuman | None = None
        self._tick_kinematics: TickKinematics | None = None  # built for trajectory, clik
        self._ready = False

    # ------------------------------------------------------------------ lifecycle
    def reset(self, rng: np.random.Generator) -> TickRecord:
        """Put robots at PS1, the human at its start, c = 0, c_dot = 1 (nominal speed)."""
        self.sim.reopen()  # after close(): a new client (gymnasium's and SB3's checkers do this)
        self.sim.reset_robots(self.q0, np.zeros_like(self.q0))
        self.t = 0.0
        self.c, self.c_dot = 0.0, 1.0
        if self._scripted is not None:
            self._human = (
                self._scripted.jittered(rng, *self.human_jitter)
                if self.human_jitter is not None
                else self._scripted
            )
        elif self._velocity_human is not None:
            self._velocity_human.reset()
            self._human = self._velocity_human
        else:
            self._human = None
        self._qdd = np.zeros_like(self.q0)
        if self._tracker is not None and self._human is not None:
            # its own stream, drawn after the human's jitter: perfect runs draw nothing
            self._tracker.reset(np.random.default_rng(int(rng.integers(2**63))),
                                self._current_human().positions)
        self._refresh(qdd_applied=self._qdd)
        self._ready = True
        self.task_complete = False
        return self._record(0.0, np.zeros_like(self.q0), self._qdd, self._qdd, None)

    def close(self) -> None:
        self.sim.close()
        self._ready = False

    def __getstate__(self) -> dict:
        # A filter marked reinstalled_on_copy (a shield wrapper's hook) stays out of a
        # copy: the wrapper, copied with it, installs its own. Any other filter is copied
        # along (or the copy fails), never silently dropped.
        if getattr(self._filter, "reinstalled_on_copy", False):
            return {**self.__dict__, "_filter": None}
        return self.__dict__

    def set_control_filter(self, fn: ControlFilter | None) -> None:
        """Install ``fn(state, c_ddot, delta_u) -> (c_ddot, delta_u)``, run every control tick.

        A copy of the core carries ``fn`` along, unless ``fn.reinstalled_on_copy`` is
        true (its owner installs a new one on the copy).
        """
        if fn is not None and not callable(fn):
            raise TypeError("the control filter must be callable or None")
        self._filter = fn

    def set_human_velocity(self, velocity: np.ndarray) -> np.ndarray:
        """Command the velocity human (m/s); returns the command after norm clipping."""
        if self._velocity_human is None:
            raise ConfigurationError("set_human_velocity needs human='velocity'")
        return self._velocity_human.set_velocity(np.asarray(velocity, dtype=float))

    # ------------------------------------------------------------------ one tick
    def tick(self, c_ddot: float, delta_u: np.ndarray,
             sample: Callable[[TransportCore], Any] | None = None) -> TickRecord:
        """Advance one control period with the (held) policy action in physical units.

        The control filter (the shield), if any, replaces the action. With
        ``clamp_time_scaling`` the env then saturates c_ddot to keep 0 <= c_dot <= 1 at
        the end of the tick (the plan is never run backwards or faster than planned).
        ``sample(core)``, if given, measures the tick's end state into ``record.ssm``.
        """
        if not self._ready:
            raise StateError("call reset() before stepping")
        command = ControlCommand(float(c_ddot), np.asarray(delta_u, dtype=float))
        if self._filter is not None:
            out = self._filter(self.shield_state(), c_ddot, delta_u)
            command = out if isinstance(out, ControlCommand) else ControlCommand(
                float(out[0]), np.asarray(out[1], dtype=float))
        c_ddot, delta_u = command.c_ddot, command.delta_u
        dt = self.dt
        if self.clamp_time_scaling:
            c_ddot = min(max(float(c_ddot), -self.c_dot / dt), (1.0 - self.c_dot) / dt)
        qdd_ref = self._clik.a + self._clik.b * c_ddot + delta_u
        # the link frames of the tick's start let the compiled plant rule out contacts
        report = self.sim.run_inner_loop(qdd_ref, self.rates.physics_per_control,
                                         link_pos=self.kin.link_pos, link_rot=self.kin.link_rot)
        self.c += self.c_dot * dt + 0.5 * c_ddot * dt**2
        self.c_dot += c_ddot * dt
        self.t += dt
        if self._human is self._velocity_human and self._human is not None:
            if self.human_policy is not None:
                self._human.set_velocity(self.human_policy(self.t, self._human_state.positions))
            self._human.step(dt)
        if self.clamp_time_scaling:  # round-off only: c_ddot was saturated above
            self.c_dot = min(max(self.c_dot, 0.0), 1.0)
        self._refresh(qdd_applied=qdd_ref)
        self.task_complete = self.c >= self.trajectory.duration
        return self._record(c_ddot, delta_u, qdd_ref, report.qdd_measured, report, command,
                            ssm=None if sample is None else sample(self))

    # ------------------------------------------------------------------ state
    def _refresh(self, qdd_applied: np.ndarray) -> None:
        """Kinematics, CLIK terms, human and safety field of the current state."""
        q, qd = self.sim.joint_state()
        self.q, self.qd = q, qd
        chain = self._tick_kinematics
        if chain is None or not chain.matches(self.trajectory, self.clik, self.rot_ref):
            chain = self._tick_kinematics = TickKinematics(self.trajectory, self.clik,
                                                           self.rot_ref)
        # FK, pose, reference and CLIK in one compiled call, or (NaN, a singular
        # Jacobian) the separate calls, which raise or fall back to numpy
        out = chain(q, qd, self.c, self.c_dot)
        if out is not None:
            kin, self.pose, self._clik, speed, e_pos, e_rot = out
        else:
            kin = forward_kinematics(q, qd)
            self.pose = analytic_pose(
                kin.ee_pos, kin.ee_rot, kin.ee_jacobian, kin.ee_jdqd, qd, self.rot_ref
            )
            ref = scaled_reference(self.trajectory, self.c, self.c_dot)
            self._clik = self.clik(self.pose, ref, q, qd)
            err = self._clik.error.reshape(self.n_robots, 6)
            speed = float(np.abs(qd).max())
            e_pos, e_rot = float(np.abs(err[:, :3]).max()), float(np.abs(err[:, 3:]).max())
        self.kin: KinematicsResult = kin
        self.max_joint_speed = speed  # |qdot|_inf, for the stop tests
        self._tracking_max = (e_pos, e_rot)  # max |sigma_r - sigma|: position, orientation
        self._human_state = self._current_human()
        self._place_bodies()
        h = self._human_state
        self.frozen_fields = None
        self._seen = None if self._tracker is None or h is None else self._tracker.observe(
            h.positions)
        if h is None:
            self.field_eval = None
            self.field_value, self.field_per_robot = np.inf, np.full(self.n_robots, np.inf)
            self.frozen_rate = 0.0
            self.min_distance = np.inf
            return
        s = self.safety
        if self._seen is None and getattr(self._filter, "wants_frozen_fields", False):
            # the shield's frozen fields (gated, ungated) in one pass with the real one:
            # they share the geometry, each equals its own call bit for bit (behind a
            # tracker the shield reads another human and evaluates its own fields)
            still = np.zeros(h.velocities.shape)
            ev, *frozen_pair = evaluate_fields(
                kin.seg_p0, kin.seg_p1, kin.seg_v0, kin.seg_v1, h.positions,
                ((h.velocities, h.accelerations, True), (still, still, True),
                 (still, still, False)), m_h=s.m_h, f_min=s.f_min,
            )
            self.frozen_fields = tuple(frozen_pair)
        else:
            ev = evaluate_field(
                kin.seg_p0, kin.seg_p1, kin.seg_v0, kin.seg_v1,
                h.positions, h.velocities, h.accelerations, m_h=s.m_h, f_min=s.f_min,
            )
        self.field_eval = ev
        self.field_value, self.field_per_robot = float(ev.value), np.asarray(ev.per_robot)
        self.frozen_rate = 0.0
        if self._is_violation(self.field_value):
            # dF/dt with the human frozen: the part of the field's change the robots
            # cause (DESIGN.md 5). Only a violating tick needs it.
            frozen = self.frozen_fields[0] if self.frozen_fields is not None else \
                evaluate_field(
                    kin.seg_p0, kin.seg_p1, kin.seg_v0, kin.seg_v1, h.positions,
                    np.zeros_like(h.velocities), np.zeros_like(h.accelerations),
                    m_h=s.m_h, f_min=s.f_min,
                )
            a0 = np.einsum("nlij,nj->nli", kin.seg_jac0, qdd_applied) + kin.seg_jdqd0
            a1 = np.einsum("nlij,nj->nli", kin.seg_jac1, qdd_applied) + kin.seg_jdqd1
            self.frozen_rate = float(frozen.rate(a0, a1))
        # exact on every tick (contacts are counted per tick); the link frames prune it
        self.min_distance = self.sim.min_human_robot_distance(
            link_pos=kin.link_pos, link_rot=kin.link_rot)

    def _is_violation(self, value: float) -> bool:
        """A tick with F-bar < F-bar_min (relative tolerance, DESIGN.md 5)."""
        s = self.safety
        return bool(value < s.field_min * (1.0 - s.violation_rtol))

    def _current_human(self) -> HumanState | None:
        if self._human is None:
            return None
        if isinstance(self._human, ScriptedHuman):
            return self._human.state(self.t)
        return self._human.state()

    def _place_bodies(self) -> None:
        if self._human_state is not None:
            self.sim.set_human_points(self._human_state.positions)
        centroid = self._clik.sigma[:3]
        for k, (pick, drop, start, end) in enumerate(self._load_windows()):
            pos = start if self.c < pick else (centroid if self.c <= drop else end)
            self.sim.set_load_pose(k, pos)  # read as floats: no alias is kept

    def _load_windows(self):
        """(pick time, drop time, start pos, end pos) of each carried load (kept per
        trajectory: the placement runs every tick)."""
        cached = getattr(self, "_windows", None)
        if cached is not None and cached[0] is self.trajectory \
                and cached[1] == self.cell.initial_rest:
            return cached[2]
        windows = self._compute_load_windows()
        self._windows = (self.trajectory, self.cell.initial_rest, windows)
        return windows

    def _compute_load_windows(self):
        windows = []
        traj = self.trajectory
        t = self.cell.initial_rest
        here = np.asarray(traj.sigma_start[:3])
        for move in traj.moves:
            if move.carrying:
                windows.append((t, t + move.duration, here.copy(), np.asarray(move.target)))
            t += move.duration + move.rest
            here = np.asarray(move.target)
        return windows

    def shield_state(self, *, true_human: bool = False) -> ShieldState:
        """The current tick's ShieldState (shields/state.py): the human as the tracker
        reports it (``perception``), or, with ``true_human``, as it is (the env's metrics)."""
        if not self._ready:
            raise StateError("call reset() before asking for the shield state")
        kin, h, lim = self.kin, self._human_state, self.limits
        empty = np.zeros((0, 3))
        seen = None if true_human else self._seen
        mass, bias = self.sim.current_dynamics()  # M(q), h(q, qd) of this tick's state
        if h is None:
            human = (empty, empty, empty)
        elif seen is None:
            human = (h.positions, h.velocities, h.accelerations)
        else:
            human = seen  # the tracker's: the shield evaluates its own field
        return ShieldState(
            q=self.q, qd=self.qd, c=self.c, c_dot=self.c_dot,
            clik_a=self._clik.a, clik_b=self._clik.b, task_jacobian=self.pose.jacobian,
            seg_p0=kin.seg_p0, seg_p1=kin.seg_p1, seg_v0=kin.seg_v0, seg_v1=kin.seg_v1,
            seg_jac0=kin.seg_jac0, seg_jac1=kin.seg_jac1,
            seg_jdqd0=kin.seg_jdqd0, seg_jdqd1=kin.seg_jdqd1,
            human_p=human[0], human_v=human[1], human_a=human[2],
            mass_matrix=mass, bias=bias,
            q_min=lim.q_min, q_max=lim.q_max, qd_max=lim.qd_max, tau_max=lim.tau_max,
            field_min=self.safety.field_min, dt=self.dt,
            c_ddot_max=self.action_scale.c_ddot_max,
            delta_u_max=np.asarray(self.action_scale.delta_u_max),
            m_h=self.safety.m_h, f_min=self.safety.f_min,
            field=self.field_eval if seen is None else None,
            # the env's frozen fields are the true human's: only when the shield reads it
            frozen_field=None if seen is not None or self.frozen_fields is None
            else self.frozen_fields[0],
            lower_field=None if seen is not None or self.frozen_fields is None
            else self.frozen_fields[1],
            seg_radius=self.seg_radius if h is not None else None,
            human_bones=self.human_bones if h is not None else None,
            bone_radius=self.bone_radius if h is not None else None,
        )

    def perception_bounds(self) -> PerceptionBounds | None:
        """What the shield may rely on about the human it reads (None: the true human)."""
        return self.perception.bounds(self.dt)

    def safety_state(self) -> dict[str, np.ndarray]:
        """The arrays that ``shields.field.safety_field`` takes, for the current tick."""
        kin, h = self.kin, self._human_state
        empty = np.zeros((0, 3))
        return {
            "seg_p0": kin.seg_p0, "seg_p1": kin.seg_p1,
            "seg_v0": kin.seg_v0, "seg_v1": kin.seg_v1,
            "human_p": empty if h is None else h.positions,
            "human_v": empty if h is None else h.velocities,
        }

    @property
    def human_state(self) -> HumanState | None:
        return self._human_state

    @property
    def centroid(self) -> np.ndarray:
        """Measured centroid of the end-effector positions (sigma_1 position part)."""
        return self._clik.sigma[:3]

    @property
    def tracking_error(self) -> np.ndarray:
        return self._clik.error

    def _record(self, c_ddot, delta_u, qdd_ref, qdd_measured, report, command=None, ssm=None):
        violation = self._is_violation(self.field_value)
        robot_caused = violation and self.frozen_rate < -(
            self.safety.robot_rate_rtol * self.safety.field_min)
        stopped = self.max_joint_speed <= STOPPED_SPEED
        contact = bool(self.min_distance <= 0.0)
        stop = command is not None and command.protective_stop
        unavoidable = robot_caused and command is not None and command.unavoidable
        e_pos, e_rot = self._tracking_max
        return TickRecord(
            t=self.t, c=self.c, c_dot=self.c_dot, c_ddot=float(c_ddot),
            delta_u=np.asarray(delta_u, dtype=float), qdd_ref=qdd_ref,
            qdd_measured=qdd_measured,
            torques=np.zeros_like(qdd_ref) if report is None else report.torques,
            saturated=0 if report is None else sum(report.saturated.ravel().tolist()),
            safety_field=self.field_value,
            safety_field_per_robot=self.field_per_robot,
            violation=violation,
            robot_caused_violation=robot_caused,
            min_distance=self.min_distance,
            contact=contact,
            tracking_error_pos=e_pos,
            tracking_error_rot=e_rot,
            robots_stopped=stopped,
            moving_contact=contact and not stopped,
            protective_stop=stop,
            unavoidable_violation=unavoidable,
            ssm=ssm,
        )


def _capsules(human: ScriptedHuman | VelocityHuman) -> tuple[Capsule, ...]:
    """Collision capsules of the human's bones (bone lengths are constant in the gait)."""
    p = (human.state(0.0) if isinstance(human, ScriptedHuman) else human.state()).positions
    radii = human.body.bone_radii()
    return tuple(
        Capsule(i, j, float(r), float(np.linalg.norm(p[j] - p[i])))
        for (i, j), r in zip(BONES, radii, strict=True)
    )
