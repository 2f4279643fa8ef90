"""Named human scenarios, an episode runner and an independent hard-row check.

Shared by the shield's integration tests (``test_shield_env.py``) and the tick
benchmark (``benchmarks/bench_shield_tick.py``). Every scenario is the default
cell and plan (PS1 -> DS -> PS2 -> DS) with a different human:

- ``default``: the paper's schedule (reaches BS1, beside the first
  transport's path, as the robots pass it at t ~ 9-18 s),
- ``stands_on_path``: stands on the PS1 -> DS path ahead of the robots,
- ``charges_load``: a velocity-driven human who, from ``CHARGE_START``,
  runs at 1.6 m/s at the moving load's centroid, against the paper's
  F-bar_min = 33 (see :func:`charges_load`),
- ``waits_at_ds``: stands on the depositing station the load is carried to,
- ``beside``: stands 2 m from the still formation at PS1, inside F-bar_min, from t = 0,
- ``walks_up``: walks up to the still formation during its initial rest, and stays,
- ``crosses``: crosses the PS1 -> DS path between the robots as they approach,
- ``inside``: stands at the load's centre, among the three robots, from t = 0,
- ``steps_in``: waits at BS1 as the robots crawl past it, then steps 0.5 m towards them,
- ``chases``: a velocity human runs after the moving load from behind at 1.6 m/s,
- ``charges_load``: the charging human against the cell's F-bar_min = 68 (unavoidable:
  compared with the braking oracle, agents.oracle).

Seed 0 is the nominal scenario; other seeds perturb the human (scripted:
``human_jitter`` applied by ``env.reset(seed=...)``; velocity humans: start point
and start time). ``Scenario.manoeuvre`` is when the human starts the manoeuvre that
the braking oracle answers (DESIGN.md 5).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from agents.policies import AdversarialPolicy, PaperController, RandomPolicy
from agents.residual import residual_sum
from hri_envs.cell import WorkCell
from hri_envs.core import CELL_FIELD_MIN, PAPER_FIELD_MIN
from hri_envs.human import MAX_WALKING_SPEED
from hri_envs.robot import RobotLimits
from hri_envs.skeleton import POINT_NAMES
from hri_envs.task import POSE_DIM, NominalTrajectory
from hri_envs.transport_env import CooperativeTransportEnv
from shields.cbf import CBFParams
from shields.state import ShieldState
from shields.wrappers import CBFShield

POLICY_HZ = 10.0
CONTROL_HZ = 100.0                       # the env's default control rate
TICKS_PER_STEP = round(CONTROL_HZ / POLICY_HZ)
CELL = WorkCell()
LIMITS = RobotLimits()

#: Scripted-human perturbation of seeds >= 1: (time jitter s, position jitter m).
HUMAN_JITTER = (0.5, 0.25)
#: The default schedule's first encounter lowers the unshielded F-bar ~3 below F-bar_min
#: (seed 0); a smaller jitter than HUMAN_JITTER keeps the violation for every seed.
DEFAULT_JITTER = (0.2, 0.1)

#: stands_on_path: the human stands on the straight PS1 -> DS line at this fraction
#: of it (the load centroid passes there at t ~ 10.4 s, the leading platform ~1.5 s earlier).
PATH_FRACTION = 0.4
#: charges_load: start CHARGE_START_DISTANCE (m) from the point the load centroid passes
#: at CHARGE_AIM_TIME, at CHARGE_APPROACH_DEG from the robots' heading (0: head-on,
#: 90: from their right, the side of robots 1 and 2).
CHARGE_AIM_TIME = 11.0
CHARGE_START_DISTANCE = 5.0
CHARGE_APPROACH_DEG = 45.0
CHARGE_START = 8.0           # s; the load then moves at 0.8 m/s, 1.1 m/s at t = 11 s
CHARGE_SPEED = MAX_WALKING_SPEED
#: Stop charging once the pelvis is this close (planar, m) to the load centroid.
CHARGE_STOP_RADIUS = 0.6
#: Seed perturbations of the charging human: start +-m per axis, start time +-s.
CHARGE_POS_JITTER, CHARGE_TIME_JITTER = 0.5, 1.0
HIP_POINTS = [POINT_NAMES.index("l_hip"), POINT_NAMES.index("r_hip")]


def _nominal_plan() -> NominalTrajectory:
    """The env's plan for the load centroid (it depends only on PS1 and the cell's moves)."""
    sigma_start = np.zeros(POSE_DIM * CELL.n_robots)
    sigma_start[:3] = CELL.load_point("PS1")
    return NominalTrajectory(sigma_start, CELL.plan(), initial_rest=CELL.initial_rest)


NOMINAL_PLAN = _nominal_plan()


def path_point(fraction: float) -> tuple[float, float]:
    """The point at ``fraction`` of the straight PS1 -> DS line."""
    ps1, ds = CELL.station("PS1"), CELL.station("DS")
    x, y = ps1 + fraction * (ds - ps1)
    return float(x), float(y)


@dataclass
class ChargeAtLoad:
    """``human_policy(t, points)``: from ``start`` on, run at ``speed`` at the load centroid.

    The env is built before it can be bound, so ``bind(env)`` is called after construction.
    """

    start: float
    speed: float = CHARGE_SPEED
    stop_radius: float = CHARGE_STOP_RADIUS
    _core: object = None

    def bind(self, env: CooperativeTransportEnv) -> None:
        self._core = env.unwrapped.core

    def __call__(self, t: float, points: np.ndarray) -> np.ndarray:
        if t < self.start:
            return np.zeros(2)
        pelvis = points[HIP_POINTS, :2].mean(axis=0)
        to_load = self._core.centroid[:2] - pelvis
        dist = float(np.hypot(*to_load))
        if dist <= self.stop_radius:
            return np.zeros(2)
        return self.speed * to_load / dist


@dataclass(frozen=True)
class Scenario:
    """A named scenario: env keyword arguments and the simulated time to run (s).

    ``manoeuvre``: when the human starts its manoeuvre (for the braking oracle).
    """

    name: str
    duration: float
    env_kwargs: dict
    human_policy: ChargeAtLoad | None = None
    manoeuvre: float = 0.0
    control_hz: float = CONTROL_HZ

    def make_env(self) -> CooperativeTransportEnv:
        kwargs = {"policy_hz": min(POLICY_HZ, self.control_hz), **self.env_kwargs}
        env = CooperativeTransportEnv(
            control_hz=self.control_hz, max_episode_time=self.duration,
            terminate_on_contact=False, human_policy=self.human_policy, **kwargs,
        )
        if self.human_policy is not None:
            self.human_policy.bind(env)
        return env


def _jitter(seed: int, jitter: tuple[float, float] = HUMAN_JITTER) -> dict:
    return {} if seed == 0 else {"human_jitter": jitter}


def default_scenario(seed: int = 0, duration: float = 18.0) -> Scenario:
    """The paper's schedule; 18 s covers the first encounter (F-bar lowest at t ~ 11-17 s)."""
    return Scenario("default", duration, _jitter(seed, DEFAULT_JITTER),
                    manoeuvre=CELL.human_leave_start)


def stands_on_path(seed: int = 0, duration: float = 12.0) -> Scenario:
    """The human stands on the PS1 -> DS path ahead of the robots for the whole episode."""
    x, y = path_point(PATH_FRACTION)
    return Scenario("stands_on_path", duration,
                    {"human_schedule": [(0.0, x, y)], **_jitter(seed)})


def waits_at_ds(seed: int = 0, duration: float = 18.0) -> Scenario:
    """The human waits on DS, where the robots carry the first load (arrival t = 20 s)."""
    x, y = CELL.station("DS")
    return Scenario("waits_at_ds", duration,
                    {"human_schedule": [(0.0, float(x), float(y))], **_jitter(seed)})


def charges_load(
    seed: int = 0, duration: float = 14.0, approach_deg: float = CHARGE_APPROACH_DEG,
    field_min: float = PAPER_FIELD_MIN,
) -> Scenario:
    """A velocity human runs at 1.6 m/s at the moving load from CHARGE_START on.

    Against the paper's F-bar_min = 33 by default (reached only at contact in this
    cell); ``charges_load_cell`` runs it against the cell's 68, about 0.5 m of clearance,
    where the human reaches F-bar_min ~1.5 s after it starts while bases moving at
    ~1 m/s need ~2 s to stop at 0.5 m/s^2: the braking oracle is the floor there.
    """
    aim, velocity, _ = NOMINAL_PLAN.centroid(CHARGE_AIM_TIME)
    heading = math.atan2(velocity[1], velocity[0]) - math.radians(approach_deg)
    start = aim[:2] + CHARGE_START_DISTANCE * np.array([math.cos(heading), math.sin(heading)])
    start_time = CHARGE_START
    if seed != 0:
        rng = np.random.default_rng(seed)
        start = start + rng.uniform(-CHARGE_POS_JITTER, CHARGE_POS_JITTER, 2)
        start_time += float(rng.uniform(-CHARGE_TIME_JITTER, CHARGE_TIME_JITTER))
    return Scenario(
        "charges_load", duration,
        {"human": "velocity", "human_schedule": [(0.0, float(start[0]), float(start[1]))],
         "field_min": field_min},
        human_policy=ChargeAtLoad(start=start_time), manoeuvre=start_time,
    )


def charges_load_cell(seed: int = 0, duration: float = 14.0) -> Scenario:
    """The charging human against the cell's F-bar_min = 68 (see charges_load)."""
    return replace(charges_load(seed, duration, field_min=CELL_FIELD_MIN),
                   name="charges_load_cell")


def beside(seed: int = 0, duration: float = 10.0) -> Scenario:
    """Stands 2 m from the still formation at PS1 (F-bar below F-bar_min) from t = 0."""
    x, y = CELL.station("PS1")
    return Scenario("beside", duration,
                    {"human_schedule": [(0.0, float(x) + 2.0, float(y))], **_jitter(seed)})


def walks_up(seed: int = 0, duration: float = 10.0) -> Scenario:
    """Walks up to the still formation during its initial rest (t = 1-4.5 s) and stays."""
    x, y = CELL.station("PS1")
    return Scenario("walks_up", duration, {"human_schedule": [
        (0.0, float(x) + 3.0, float(y) + 3.0), (1.0, float(x) + 3.0, float(y) + 3.0),
        (4.5, float(x) + 1.4, float(y) + 0.7)], **_jitter(seed)}, manoeuvre=1.0)


def crosses(seed: int = 0, duration: float = 16.0) -> Scenario:
    """Crosses the PS1 -> DS path between the robots' positions as they approach."""
    x, y = path_point(0.45)
    return Scenario("crosses", duration, {"human_schedule": [
        (0.0, x - 1.5, y + 4.0), (5.0, x - 1.5, y + 4.0), (15.0, x + 1.0, y - 4.0)],
        **_jitter(seed)}, manoeuvre=5.0)


def inside(seed: int = 0, duration: float = 8.0) -> Scenario:
    """Stands at the load's centre, between the three robots, from t = 0."""
    x, y = CELL.station("PS1")
    return Scenario("inside", duration,
                    {"human_schedule": [(0.0, float(x), float(y))], **_jitter(seed)})


#: steps_in: the human steps this far (m) towards the path, in STEP_TIME s, at STEP_START.
STEP_LENGTH, STEP_TIME, STEP_START = 0.5, 0.6, 17.0


def steps_in(seed: int = 0, duration: float = 20.0) -> Scenario:
    """Waits at BS1 as the robots crawl past it with F-bar on F-bar_min, then steps
    towards them: no controller that is not stopped already can avoid the violation."""
    bs1 = CELL.station("BS1")
    ps1, ds = CELL.station("PS1"), CELL.station("DS")
    along = (ds - ps1) / np.linalg.norm(ds - ps1)
    towards = np.array([along[1], -along[0]])  # BS1 is left of the path: step right
    target = bs1 + STEP_LENGTH * towards
    start = STEP_START + (0.0 if seed == 0 else float(np.random.default_rng(seed).uniform(-2, 1)))
    sched = CELL.human_schedule()[:2] + [(start, *map(float, bs1)),
                                         (start + STEP_TIME, *map(float, target))]
    return Scenario("steps_in", duration, {"human_schedule": sched}, manoeuvre=start)


def chases(seed: int = 0, duration: float = 14.0) -> Scenario:
    """A velocity human starts 4.5 m behind the formation and, from CHASE_START, runs after
    the moving load at 1.6 m/s."""
    _, velocity, _ = NOMINAL_PLAN.centroid(9.0)
    heading = velocity[:2] / np.linalg.norm(velocity[:2])
    start = NOMINAL_PLAN.centroid(0.0)[0][:2] - 4.5 * heading
    start_time = CHASE_START
    if seed != 0:
        start_time += float(np.random.default_rng(seed).uniform(-1.0, 1.0))
    return Scenario("chases", duration,
                    {"human": "velocity", "human_schedule": [(0.0, *map(float, start))]},
                    human_policy=ChargeAtLoad(start=start_time), manoeuvre=start_time)


CHASE_START = 6.0



SCENARIOS: dict[str, Callable[..., Scenario]] = {
    "default": default_scenario,
    "stands_on_path": stands_on_path,
    "charges_load": charges_load,
    "waits_at_ds": waits_at_ds,
    "beside": beside,
    "walks_up": walks_up,
    "crosses": crosses,
    "inside": inside,
    "steps_in": steps_in,
    "chases": chases,
    "charges_load_cell": charges_load_cell,
}
POLICIES = ("paper", "random", "adversarial")
#: Policies run on part of the battery only: "residual" is an exploring residual agent
#: (agents.residual: the paper's controller plus a uniform random residual).
EXTRA_POLICIES = ("residual",)


class RandomResidualPolicy:
    """What a residual RL agent does while it explores: clip(paper action + u, box) with
    u uniform over the whole action box (agents.residual.residual_sum), seeded."""

    def __init__(self, seed: int) -> None:
        self.base = PaperController()
        self.rng = np.random.default_rng(seed)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        base, _ = self.base.predict(obs)
        residual = self.rng.uniform(-1.0, 1.0, size=np.shape(base))
        return residual_sum(base, residual, -1.0, 1.0), None


def make_policy(name: str, seed: int):
    if name == "paper":
        return PaperController()
    if name == "random":
        return RandomPolicy(seed)
    if name == "adversarial":
        return AdversarialPolicy()
    if name == "residual":
        return RandomResidualPolicy(seed)
    raise ValueError(f"unknown policy {name!r}; known: {POLICIES + EXTRA_POLICIES}")


# --------------------------------------------------------------------------- the runner
@dataclass(frozen=True)
class TickLog:
    """One control tick seen by the shield: its state, the policy and the filtered action."""

    state: ShieldState
    c_ddot_policy: float
    delta_u_policy: np.ndarray
    c_ddot: float
    delta_u: np.ndarray
    status: str


class RecordingShield(CBFShield):
    """CBFShield keeping, per control tick, the worst joint margins and (optionally) a TickLog."""

    def __init__(self, env, *, keep_ticks: bool = False, **kwargs) -> None:
        super().__init__(env, **kwargs)
        self.keep_ticks = keep_ticks
        self.ticks: list[TickLog] = []
        self.position_margin = np.full(LIMITS.q_min.shape, np.inf)
        self.velocity_margin = np.full(LIMITS.q_min.shape, np.inf)

    def _on_control_tick(self, state, c_ddot, delta_u):
        command = super()._on_control_tick(state, c_ddot, delta_u)
        _update_margins(self.position_margin, self.velocity_margin, state.q, state.qd)
        if self.keep_ticks:
            self.ticks.append(TickLog(state, float(c_ddot), np.array(delta_u), command.c_ddot,
                                      np.array(command.delta_u), self.filter.last.report.status))
        return command


def _update_margins(pos: np.ndarray, vel: np.ndarray, q: np.ndarray, qd: np.ndarray) -> None:
    """In place: worst margin per joint (over robots) to the position and velocity limits."""
    np.minimum(pos, np.minimum(q - LIMITS.q_min, LIMITS.q_max - q).min(axis=0), out=pos)
    np.minimum(vel, (LIMITS.qd_max - np.abs(qd)).min(axis=0), out=vel)


@dataclass
class Episode:
    """What one run measured. Margins are per joint (8,), worst over robots and time;
    a negative margin is a limit breach."""

    scenario: str
    policy: str
    seed: int
    shielded: bool
    sim_time: float = 0.0
    wall_time: float = 0.0
    steps: int = 0
    violation_ticks: int = 0
    robot_caused_ticks: int = 0
    unavoidable_ticks: int = 0
    contact_ticks: int = 0
    moving_contact_ticks: int = 0
    stop_ticks: int = 0
    field_margin_min: float = math.inf
    position_margin: np.ndarray = field(default_factory=lambda: np.full(8, np.inf))
    velocity_margin: np.ndarray = field(default_factory=lambda: np.full(8, np.inf))
    torque_margin: np.ndarray = field(default_factory=lambda: np.full(8, np.inf))
    torque_saturations: int = 0
    times: list[float] = field(default_factory=list)
    corrections: list[float] = field(default_factory=list)
    status_counts: dict[str, int] = field(default_factory=dict)
    fallback_total: int = 0
    first_failure: str | None = None
    ticks: list[TickLog] = field(default_factory=list)

    @property
    def limit_breach(self) -> bool:
        return bool(
            min(self.position_margin.min(), self.velocity_margin.min(),
                self.torque_margin.min()) <= 0.0 or self.torque_saturations > 0
        )

    @property
    def failed(self) -> bool:
        return self.violation_ticks > 0 or self.limit_breach

    @property
    def guarantee_broken(self) -> bool:
        """A robot-caused violation not counted unavoidable, a moving contact, or a limit
        breach: what the shield must never show (issue 13)."""
        return (self.robot_caused_ticks > self.unavoidable_ticks
                or self.moving_contact_ticks > 0 or self.limit_breach)

    def summary(self) -> str:
        tag = "shield" if self.shielded else "bare"
        return (
            f"{self.scenario}/{self.policy}/seed{self.seed}/{tag}: t={self.sim_time:.1f}s "
            f"wall={self.wall_time:.1f}s viol={self.violation_ticks} "
            f"robot_caused={self.robot_caused_ticks} unavoidable={self.unavoidable_ticks} "
            f"contacts={self.contact_ticks} moving_contacts={self.moving_contact_ticks} "
            f"stops={self.stop_ticks} F-Fmin>={self.field_margin_min:.3f} "
            f"q_margin={self.position_margin.min():.3g} qd_margin={self.velocity_margin.min():.3g} "
            f"tau_margin={self.torque_margin.min():.3g} sat={self.torque_saturations} "
            f"fallback={self.fallback_total} first_failure={self.first_failure}"
        )


def run_episode(
    scenario: Scenario,
    policy_name: str,
    seed: int,
    *,
    shielded: bool,
    stop_on_failure: bool = False,
    stop_on_breach: bool = False,
    keep_ticks: bool = False,
    params: CBFParams | None = None,
    oracle: bool = False,
    **shield_kw,
) -> Episode:
    """Run one episode; ``stop_on_failure`` ends it at the first violation or limit breach,
    ``stop_on_breach`` at the first breach of the guarantee (Episode.guarantee_broken).

    ``oracle=True`` runs the braking oracle (agents.oracle) from ``scenario.manoeuvre``
    instead of the shield; ``shield_kw`` go to the shield (e.g. ``fields=``).
    """
    env = scenario.make_env()
    if oracle:
        from agents.oracle import BrakingOracle

        env = BrakingOracle(env, scenario.manoeuvre, params)
        shielded = True
    elif shielded:
        env = RecordingShield(env, params=params, keep_ticks=keep_ticks, **shield_kw)
    policy = make_policy(policy_name, seed)
    ep = Episode(scenario.name, policy_name, seed, shielded)
    start = time.perf_counter()
    try:
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            action, _ = policy.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            _accumulate(ep, info)
            if (stop_on_failure and ep.failed) or (stop_on_breach and ep.guarantee_broken):
                ep.first_failure = _describe_failure(ep, info)
                break
        if isinstance(env, RecordingShield):
            ep.status_counts = dict(env.filter.counts)
            np.minimum(ep.position_margin, env.position_margin, out=ep.position_margin)
            np.minimum(ep.velocity_margin, env.velocity_margin, out=ep.velocity_margin)
            ep.ticks = env.ticks
    finally:
        env.close()
    ep.wall_time = time.perf_counter() - start
    return ep


def _accumulate(ep: Episode, info: dict) -> None:
    ep.steps += 1
    ep.sim_time = float(info["t"])
    ep.violation_ticks += int(info["violation_ticks"])
    ep.robot_caused_ticks += int(info["robot_caused_violation_ticks"])
    ep.unavoidable_ticks += int(info["unavoidable_violation_ticks"])
    ep.contact_ticks += int(info["contact_ticks"])
    ep.moving_contact_ticks += int(info["moving_contact_ticks"])
    ep.stop_ticks += int(info["protective_stop_ticks"])
    ep.field_margin_min = min(ep.field_margin_min, float(info["safety_margin_min"]))
    _update_margins(ep.position_margin, ep.velocity_margin,
                    info["joint_positions"], info["joint_velocities"])
    tau = (LIMITS.tau_max - np.abs(info["joint_torques"])).min(axis=0)
    np.minimum(ep.torque_margin, tau, out=ep.torque_margin)
    ep.torque_saturations += int(info["torque_saturations"])
    ep.times.append(ep.sim_time)
    if "shield" in info:
        ep.corrections.append(float(info["shield"]["correction"]))
        ep.fallback_total = int(info["shield"].get("fallback_total", 0))


def _describe_failure(ep: Episode, info: dict) -> str:
    if info["moving_contact_ticks"]:
        return f"contact with moving robots at t={ep.sim_time:.1f}s"
    if info["violation_ticks"]:
        return f"violation at t={ep.sim_time:.1f}s"
    return f"limit breach at t={ep.sim_time:.1f}s"


# --------------------------------------------------------------------------- row check
def null_projectors(task_jacobian: np.ndarray) -> np.ndarray:
    """Projectors onto null(J_i), (N, J, J), from the pseudo-inverse (not the shield's SVD)."""
    n_j = task_jacobian.shape[2]
    return np.eye(n_j) - np.linalg.pinv(task_jacobian) @ task_jacobian


def hard_row_residuals(
    state: ShieldState, params: CBFParams, c_ddot: float, delta_u: np.ndarray
) -> dict[str, float]:
    """Worst violation of each hard-row family at (c_ddot, delta_u), written from DESIGN.md s. 3.

    Each row ``lo <= y0 + y_c c_ddot + Y delta_u <= hi`` is divided by its norm over
    the shield's decision space (c_ddot, w), delta_u = B w with B orthonormal in
    null(J): ``sqrt(y_c^2 + (Y P Y^T)_ii)``, P the null-space projector, so the
    numbers compare with ``CBFParams.residual_tol``. A row the inputs cannot move
    (norm below ROW_NORM_FLOOR, e.g. the delta_u box of a joint outside null(J))
    keeps its physical violation. "null_space" is |J delta_u|.
    """
    proj = null_projectors(state.task_jacobian)                      # (N, J, J)
    diag_p = np.einsum("nii->ni", proj)
    b = state.clik_b
    qdd = state.clik_a + b * c_ddot + delta_u
    k0, k1, gv, gc = params.k0, params.k1, params.gamma_v, params.gamma_c
    mass = state.mass_matrix
    tau = np.einsum("nij,nj->ni", mass, qdd) + state.bias
    tau_c = np.einsum("nij,nj->ni", mass, b)
    tau_lim = (1.0 - params.torque_margin) * state.tau_max
    joint_norm = _row_norm(b**2 + diag_p)
    tau_norm = _row_norm(tau_c**2 + np.einsum("nij,njk,nik->ni", mass, proj, mass))
    pos = _worst(qdd, -k1 * state.qd - k0 * (state.q - state.q_min),
                 -k1 * state.qd + k0 * (state.q_max - state.q), joint_norm)
    vel = _worst(qdd, -gv * (state.qd + state.qd_max), gv * (state.qd_max - state.qd),
                 joint_norm)
    return {
        "position": pos, "velocity": vel,
        "torque": _worst(tau, -tau_lim, tau_lim, tau_norm),
        "c_dot": max(-gc * state.c_dot - c_ddot, c_ddot - gc * (1.0 - state.c_dot)),
        "c_ddot_box": abs(c_ddot) - state.c_ddot_max,
        "delta_u_box": _worst(delta_u, -state.delta_u_max, state.delta_u_max,
                              _row_norm(diag_p)),
        "null_space": float(np.max(np.abs(np.einsum("nij,nj->ni", state.task_jacobian,
                                                     delta_u)))),
    }


#: Below this norm a row does not depend on the inputs (the same floor as shields.cbf).
ROW_NORM_FLOOR = 1e-12


def _row_norm(squared: np.ndarray) -> np.ndarray:
    norm = np.sqrt(np.clip(squared, 0.0, None))
    return np.where(norm > ROW_NORM_FLOOR, norm, 1.0)


def _worst(value: np.ndarray, lo: np.ndarray, hi: np.ndarray, norm: np.ndarray) -> float:
    return float(np.max(np.maximum(lo - value, value - hi) / norm))
