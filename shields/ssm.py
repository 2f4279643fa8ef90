"""Speed-and-separation monitoring (ISO/TS 15066 5.5.4): the metric and a baseline shield.

:func:`protective_separation` is the protective separation distance of the present
state (shields.ssm_params for the formula and its constants)::

    S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r

with v_r the speed of the fastest robot point (a segment endpoint: on a rigid segment
the velocity is linear in s, so an endpoint is the fastest point), T_s the stop time of
the protective brake (shields.brake, the CBF shield's own stop: joint space, one common
rate, the largest the torque rows allow) and S_s = v_r T_s / 2, the distance a point
covers at the brake's constant deceleration (exact while a torque-limited joint sets the
rate, as the bases do here). The envs compare S_p with the true distance
(``ssm_margin = min_distance - S_p``, ``hri_envs.ssm_metric``).

The baseline shield built on it: ``shields.ssm_filter`` (the control filter) and
``shields.ssm_wrappers`` (``SSMShield``, ``ParallelSSMShield``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from shields.brake import Brake, protective_brake
from shields.clearance import Clearances, clearances
from shields.dict_init import dict_init
from shields.ssm_params import SSMParams
from shields.state import ShieldState

try:  # compiled (numba is a runtime dependency; the numpy form is the reference)
    from shields.ssm_kernel import fastest_point_speed as _speed_kernel
    from shields.ssm_kernel import plan_accel_interval as _interval_kernel
except ImportError:  # pragma: no cover - numba missing
    _interval_kernel = _speed_kernel = None

__all__ = ["PlanSeparation", "Separation", "plan_separation", "protective_separation",
           "separation"]

#: Every joint speed at most this counts as at rest for the release (as StopParams').
REST_SPEED = 1e-3
SSM_INFO_KEYS = ("separation", "ssm_margin", "c_dot_allowed")


@dict_init  # built every control tick (shields.dict_init)
@dataclass(frozen=True)
class Separation:
    """The protective separation distance of one state and its terms (m, s, m/s).

    Attributes:
        total: S_p = s_h + s_r + s_s + intrusion + human_uncertainty + robot_uncertainty.
        s_h, s_r, s_s: the human's approach, the robots' reaction travel and their
            stopping distance.
        intrusion, human_uncertainty, robot_uncertainty: C, Z_d, Z_r.
        reaction_time, stop_time: T_r, T_s.
        human_speed, robot_speed: v_h and v_r (the fastest robot point).
    """

    total: float
    s_h: float
    s_r: float
    s_s: float
    intrusion: float
    human_uncertainty: float
    robot_uncertainty: float
    reaction_time: float
    stop_time: float
    human_speed: float
    robot_speed: float

    def to_info(self) -> dict[str, float]:
        """The terms as a plain dict (the fields, in their order; all floats, so no deep
        copy as dataclasses.asdict makes: that costs ~14 us a policy step)."""
        return dict(self.__dict__)


def human_approach_speed(state: ShieldState, params: SSMParams,
                         clr: Clearances | None = None) -> float:
    """v_h: ``params.human_speed`` ("constant"), or the human's measured closing speed on
    the robots ("measured": its mean point velocity along the worst capsule pair's normal,
    >= 0; its speed when the state has no capsules)."""
    if params.human_speed_mode == "constant":
        return float(params.human_speed)
    if state.human_v.shape[0] == 0:
        return 0.0
    if clr is not None and clr.n_pairs:
        return float(clr.human_closing.max())
    return float(np.linalg.norm(state.human_v.mean(axis=0)))


def fastest_point_speed(seg_v0: np.ndarray, seg_v1: np.ndarray, *,
                        backend: str = "numba") -> float:
    """Largest speed of a segment endpoint, (N, L, 3) each, m/s (the largest squared
    speed's root: the same number as the largest norm, sqrt being monotone).
    ``backend="numba"`` runs shields.ssm_kernel's loop (the same number), "numpy" this."""
    v0, v1 = np.asarray(seg_v0), np.asarray(seg_v1)
    if backend == "numba" and _speed_kernel is not None and v0.dtype == v1.dtype == np.float64 \
            and v0.ndim == v1.ndim == 3 and v0.shape[-1] == v1.shape[-1] == 3:
        return _speed_kernel(v0, v1)
    return math.sqrt(max(float((v0 * v0).sum(axis=-1).max(initial=0.0)),
                         float((v1 * v1).sum(axis=-1).max(initial=0.0))))


def protective_separation(
    state: ShieldState, params: SSMParams | None = None, *,
    brake: Brake | None = None, clr: Clearances | None = None,
) -> Separation:
    """S_p of ``state`` at its present speed (module docstring).

    Args:
        brake: the protective brake at ``state`` (computed with params.torque_margin
            when not given).
        clr: the state's capsule clearances, for the measured human speed.
    """
    p = params if params is not None else SSMParams()
    if brake is None:
        brake = protective_brake(state, p.torque_margin)
    if clr is None and p.human_speed_mode == "measured":
        clr = clearances(state)
    return separation(p, state.dt, float(brake.stop_time),
                      human_approach_speed(state, p, clr),
                      fastest_point_speed(state.seg_v0, state.seg_v1))


def separation(params: SSMParams, dt: float, stop_time: float, human_speed: float,
               robot_speed: float) -> Separation:
    """S_p and its terms from the control period, the brake's stop time T_s, v_h and v_r
    (the arithmetic of :func:`protective_separation`)."""
    p, t_s, v_h, v_r = params, stop_time, human_speed, robot_speed
    t_r = p.reaction_time(dt)
    s_h, s_r = v_h * (t_r + t_s), v_r * t_r
    s_s = 0.5 * v_r * t_s if math.isfinite(t_s) else (math.inf if v_r > 0.0 else 0.0)
    total = s_h + s_r + s_s + p.fixed_terms
    return Separation(total=total, s_h=s_h, s_r=s_r, s_s=s_s, intrusion=p.intrusion,
                      human_uncertainty=p.human_uncertainty,
                      robot_uncertainty=p.robot_uncertainty, reaction_time=t_r,
                      stop_time=t_s, human_speed=v_h, robot_speed=v_r)


@dataclass(frozen=True)
class PlanSeparation:
    """S_p as a function of the plan speed: ``s0 + s1 c_dot + s2 c_dot^2`` (m).

    Attributes:
        s0, s1, s2: the coefficients (s0 = v_h T_r + C + Z_d + Z_r).
        point_speed: k, the fastest point's speed per unit c_dot on the plan, m/s.
        plan_decel: lambda_b, the brake's deceleration of c_dot, 1/s^2 (0: cannot brake).
        human_speed: v_h, m/s.
    """

    s0: float
    s1: float
    s2: float
    point_speed: float
    plan_decel: float
    human_speed: float

    def at(self, c_dot: float) -> float:
        return self.s0 + self.s1 * c_dot + self.s2 * c_dot * c_dot

    def allowed(self, distance: float) -> float:
        """The largest c_dot >= 0 with S_p(c_dot) <= distance (inf if every speed is;
        -inf if none is, the person being within S_p at rest)."""
        room = distance - self.s0
        if room < 0.0:
            return -math.inf
        if not math.isfinite(room):
            return math.inf
        if self.s2 > 0.0:
            return (-self.s1 + math.sqrt(self.s1 * self.s1 + 4.0 * self.s2 * room)) / (
                2.0 * self.s2)
        return room / self.s1 if self.s1 > 0.0 else math.inf


#: Below this plan speed (or this robot speed, m/s) the model of plan_separation comes
#: from the plan's direction instead of the present motion.
MOVING_C_DOT = 0.05
MOVING_SPEED = 0.01


def plan_separation(state: ShieldState, params: SSMParams, clr: Clearances | None = None,
                    brake: Brake | None = None, *, lookahead: float = 0.0,
                    backend: str = "numpy") -> PlanSeparation:
    """The quadratic model of S_p over c_dot at ``state`` (module docstring).

    While the robots move on the plan (c_dot >= MOVING_C_DOT) the model scales their
    present motion: the fastest point's speed and the brake's stop time at the present
    state (``brake``) both scale with c_dot, so at the present c_dot it equals
    :func:`protective_separation`. From (near) rest it takes the plan's direction b
    (qdot = b c_dot) and the brake's rate at unit plan speed. ``lookahead`` is added to
    the reaction time of both travel terms (the filter asks for S_p <= D at the end of
    the tick: one control period).
    """
    v_h = human_approach_speed(state, params, clr)
    t_r = params.reaction_time(state.dt) + lookahead
    s0 = v_h * t_r + params.fixed_terms
    if brake is None:
        brake = protective_brake(state, params.torque_margin, backend=backend)
    v_r = fastest_point_speed(state.seg_v0, state.seg_v1)
    t_s = float(brake.stop_time)
    if state.c_dot >= MOVING_C_DOT and v_r >= MOVING_SPEED and 0.0 < t_s < math.inf:
        k, lam = v_r / state.c_dot, state.c_dot / t_s
    else:
        b = state.clik_b
        k = fastest_point_speed(np.einsum("nlij,nj->nli", state.seg_jac0, b),
                                np.einsum("nlij,nj->nli", state.seg_jac1, b))
        if k <= 0.0:   # the plan does not move the robots here
            return PlanSeparation(s0, 0.0, 0.0, 0.0, math.inf, v_h)
        lam = protective_brake(dataclasses.replace(state, qd=b), params.torque_margin,
                               backend=backend).rate
    if lam <= 0.0:
        return PlanSeparation(s0, math.inf, math.inf, k, 0.0, v_h)
    return PlanSeparation(s0, v_h / lam + k * t_r, k / (2.0 * lam), k, lam, v_h)


def plan_accel_interval(state: ShieldState, torque_margin: float, *,
                        backend: str = "numpy") -> tuple[float, float]:
    """The c_ddot interval with delta_u = 0 in which every torque row (35, exact form)
    holds: ``|M (a + b c_ddot) + h| <= (1 - margin) tau_max`` (lo > hi: none).

    ``backend="numba"``: shields.ssm_kernel (the same interval to rounding).
    """
    if backend == "numba" and _interval_kernel is not None:
        lo, hi = _interval_kernel(state.mass_matrix, state.bias, state.clik_a, state.clik_b,
                                  state.tau_max, float(torque_margin))
        return float(lo), float(hi)
    tau = np.tile((1.0 - torque_margin) * state.tau_max, state.q.shape[0])
    base = (np.einsum("nij,nj->ni", state.mass_matrix, state.clik_a) + state.bias).ravel()
    coef = np.einsum("nij,nj->ni", state.mass_matrix, state.clik_b).ravel()
    lower, upper = -tau - base, tau - base
    moves = np.abs(coef) > 1e-12
    if not np.all((lower[~moves] <= 0.0) & (upper[~moves] >= 0.0)):
        return math.inf, -math.inf
    if not moves.any():
        return -math.inf, math.inf
    a, lo, hi = coef[moves], lower[moves], upper[moves]
    return (float((np.where(a > 0, lo, hi) / a).max()),
            float((np.where(a > 0, hi, lo) / a).min()))
