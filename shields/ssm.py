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

:class:`SSMFilter` is the baseline shield of industrial practice: it scales the plan
speed c_dot and zeroes delta_u. Scaling c_dot scales the robots' motion on the plan:
the fastest point's speed is ``k c_dot`` and the brake's stop time ``c_dot / lambda_b``
(a constant deceleration of c_dot), with k and lambda_b read off the present motion
and the present brake (so the model equals :func:`protective_separation` at the
present c_dot) or, from rest, off the plan's direction b = clik_b and the brake at unit
plan speed. S_p is then a quadratic in c_dot,

    S_p(c_dot) = v_h T + C + Z_d + Z_r + (v_h / lambda_b + k T) c_dot
                 + k / (2 lambda_b) c_dot^2,       T = T_r + one control period,

(the extra period: the filter asks for S_p <= D at the end of the tick), and the filter
keeps c_dot at most the root ``c_dot_allowed`` of S_p = D, D the conservative separation
(the smallest capsule clearance, shields.clearance, never above the true distance).
c_ddot is the policy's, lowered to reach c_dot_allowed at the end of the tick and kept
within the torque rows (35, exact form) with delta_u = 0. When that cannot be done (the
person is within S_p even at rest, or the torque rows cannot slow the plan enough in one
tick) it applies the protective stop (shields.brake) and holds the robots until the
separation exceeds S_p at rest by ``release_margin`` for ``release_time`` (ISO/TS 15066
allows the automatic restart of SSM).

The filter makes no claim about the safety field F-bar: its stop ticks are never marked
unavoidable (ControlCommand.unavoidable), so every robot-caused F-bar violation behind
it counts against it. ``SSMShield`` / ``ParallelSSMShield`` install it through the same
hook and report ``info["shield"]`` with the CBF shield's keys (``shields.wrappers``),
plus ``separation``, ``ssm_margin`` and ``c_dot_allowed``; status "optimal" is a tick on
which the scaled command was applied, "stopped" one of the protective stop. The shield
imports nothing from an env: it reads a ShieldState.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import RecordConstructorArgs
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from shields.brake import Brake, protective_brake
from shields.clearance import Clearances, clearances
from shields.errors import ShieldConfigError
from shields.filter import STATUSES
from shields.ssm_params import SSMParams
from shields.state import ControlCommand, ShieldState
from shields.wrappers import (
    ShieldHookMixin,
    ShieldTimings,
    check_shieldable,
    control_period,
    step_shield_info,
    summarize_reports,
)

__all__ = [
    "ParallelSSMShield", "SSMFilter", "SSMReport", "SSMShield", "Separation",
    "protective_separation", "plan_separation",
]

#: Every joint speed at most this counts as at rest for the release (as StopParams').
REST_SPEED = 1e-3
SSM_INFO_KEYS = ("separation", "ssm_margin", "c_dot_allowed")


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
        return dataclasses.asdict(self)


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


def fastest_point_speed(seg_v0: np.ndarray, seg_v1: np.ndarray) -> float:
    """Largest speed of a segment endpoint, (N, L, 3) each, m/s."""
    return float(max(np.linalg.norm(seg_v0, axis=-1).max(initial=0.0),
                     np.linalg.norm(seg_v1, axis=-1).max(initial=0.0)))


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
    t_r = p.reaction_time(state.dt)
    t_s = float(brake.stop_time)
    v_h = human_approach_speed(state, p, clr)
    v_r = fastest_point_speed(state.seg_v0, state.seg_v1)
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
                    brake: Brake | None = None, *, lookahead: float = 0.0) -> PlanSeparation:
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
        brake = protective_brake(state, params.torque_margin)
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
        lam = protective_brake(dataclasses.replace(state, qd=b), params.torque_margin).rate
    if lam <= 0.0:
        return PlanSeparation(s0, math.inf, math.inf, k, 0.0, v_h)
    return PlanSeparation(s0, v_h / lam + k * t_r, k / (2.0 * lam), k, lam, v_h)


def plan_accel_interval(state: ShieldState, torque_margin: float) -> tuple[float, float]:
    """The c_ddot interval with delta_u = 0 in which every torque row (35, exact form)
    holds: ``|M (a + b c_ddot) + h| <= (1 - margin) tau_max`` (lo > hi: none)."""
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


@dataclass(frozen=True)
class SSMReport:
    """What the SSM shield did on one control tick (the CBF ShieldReport's summary
    fields, so ``shields.wrappers.summarize_reports`` reads both).

    Attributes:
        status: "optimal" (the scaled command) or "stopped" (the protective stop).
        reason: why the stop engaged or holds, else None.
        unavoidable, onset: always False (module docstring).
        slack: S_p at the applied speed minus the separation, >= 0, m.
        correction: |filtered - policy| in normalised action units.
        solve_time_s: 0 (no QP); filter_time_s: the whole filter call; solver: None.
        active: "ssm_speed" when c_dot_allowed bound c_ddot, "tau" when the torque rows
            did, "c_ddot_max" for the action box.
        field, field_margin: F-bar and F-bar - F-bar_min when the env attached its field,
            else NaN; lower_margin: NaN (not computed). NaN becomes None in
            ``info["shield"]``.
        clearance: D, the smallest capsule clearance, m (inf without a human).
        stop_time: the protective brake's time to rest, s.
        separation: S_p at the applied plan speed, m; ssm_margin: D - separation.
        c_dot_allowed: the largest plan speed with S_p <= D (-inf: none).
        human_speed: v_h, m/s.
    """

    status: str
    reason: str | None
    slack: float
    correction: float
    filter_time_s: float
    active: tuple[str, ...]
    field: float
    field_margin: float
    clearance: float
    stop_time: float
    separation: float
    ssm_margin: float
    c_dot_allowed: float
    human_speed: float
    unavoidable: bool = False
    onset: bool = False
    solve_time_s: float = 0.0
    lower_margin: float = math.nan
    solver: str | None = None

    def to_info(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["active"] = list(self.active)
        return out


@dataclass(frozen=True)
class SSMResult:
    """The command for the env and its report."""

    command: ControlCommand
    report: SSMReport


class SSMFilter:
    """Speed-and-separation monitoring as a control filter (module docstring).

    Args:
        params: the separation's constants and the restart rule.
    """

    def __init__(self, params: SSMParams | None = None) -> None:
        if params is not None and not isinstance(params, SSMParams):
            raise ShieldConfigError(f"params must be an SSMParams, got {params!r}")
        self.params = params if params is not None else SSMParams()
        self._counts = dict.fromkeys(STATUSES, 0)
        self.start_episode()

    @property
    def counts(self) -> Mapping[str, int]:
        """Filter calls per status since construction or :meth:`reset`."""
        return MappingProxyType(dict(self._counts))

    def reset(self) -> None:
        self._counts = dict.fromkeys(STATUSES, 0)
        self.start_episode()

    def start_episode(self) -> None:
        """Move mode, as at the start of an episode (the counts go on)."""
        self.stopped = False
        self._release_clock = 0.0
        self._reason: str | None = None
        self.last: SSMResult | None = None

    def check_period(self, dt: float) -> None:
        """ShieldConfigError unless dt is a finite positive control period."""
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0.0):
            raise ShieldConfigError(f"control period dt must be finite and > 0, got {dt}")

    def control_hook(self, state: ShieldState, c_ddot: float,
                     delta_u: np.ndarray) -> ControlCommand:
        """``env.set_control_filter`` signature."""
        return self.filter(state, c_ddot, delta_u).command

    def filter(self, state: ShieldState, c_ddot: float, delta_u: np.ndarray) -> SSMResult:
        """Filter one policy action; ShieldConfigError on a bad state or action."""
        start = time.perf_counter()
        state.validate()
        self.check_period(state.dt)
        delta_u = np.asarray(delta_u, dtype=float)
        if delta_u.shape != state.q.shape or not np.all(np.isfinite(delta_u)):
            raise ShieldConfigError(
                f"delta_u must be a finite array of shape {state.q.shape}, got {delta_u.shape}")
        if not math.isfinite(c_ddot):
            raise ShieldConfigError(f"c_ddot must be finite, got {c_ddot}")
        c_ddot = float(c_ddot)
        p, dt = self.params, state.dt
        clr = clearances(state)
        distance = math.inf if clr is None or not clr.n_pairs else clr.minimum()
        brake = protective_brake(state, p.torque_margin)
        model = plan_separation(state, p, clr, brake, lookahead=dt)
        allowed = model.allowed(distance)
        lo, hi = plan_accel_interval(state, p.torque_margin)
        lo_box, hi_box = -state.c_ddot_max, state.c_ddot_max
        floor = max(lo, lo_box) if lo <= hi else lo_box
        at_rest = float(np.max(np.abs(state.qd), initial=0.0)) <= REST_SPEED

        danger = None
        if allowed == -math.inf:
            danger = (f"separation {distance:.3f} m below S_p at rest {model.s0:.3f} m")
        elif state.c_dot + floor * dt > allowed + 1e-12:
            danger = (f"cannot slow to c_dot {allowed:.3g} (now {state.c_dot:.3g}) within "
                      f"the torque rows: separation {distance:.3f} m, "
                      f"S_p {model.at(state.c_dot):.3f} m")
        if self.stopped:
            ready = danger is None and at_rest and distance - model.s0 >= p.release_margin
            self._release_clock = self._release_clock + dt if ready else 0.0
            if ready and self._release_clock >= p.release_time - 1e-12:
                self.stopped = False
            elif danger is not None:
                self._reason = danger
        elif danger is not None:
            self.stopped, self._release_clock, self._reason = True, 0.0, danger

        active: list[str] = []
        if self.stopped:
            c_out, du_out, status = brake.c_ddot, brake.delta_u, "stopped"
            reason = danger if danger is not None else f"holding since: {self._reason}"
        else:
            c_out, reason, status = c_ddot, None, "optimal"
            limit = (allowed - state.c_dot) / dt
            if c_out > limit:
                c_out = limit
                active.append("ssm_speed")
            if c_out < floor:   # only reached by the action box (danger checks the rows)
                c_out = floor
                active.append("c_ddot_max")
            upper = min(hi, hi_box) if lo <= hi else hi_box
            if c_out > upper:
                c_out = upper
                active.append("tau" if lo <= hi and hi < hi_box else "c_ddot_max")
            du_out = np.zeros_like(delta_u)
        self._counts[status] += 1

        c_next = min(max(state.c_dot + c_out * dt, 0.0), 1.0)
        separation = model.at(c_next) if not self.stopped else model.at(0.0)
        slack = max(0.0, separation - distance) if math.isfinite(distance) else 0.0
        correction = math.sqrt(
            ((c_out - c_ddot) / state.c_ddot_max) ** 2
            + float(np.sum(((du_out - delta_u) / np.asarray(state.delta_u_max)) ** 2)))
        field = math.nan if state.field is None else float(state.field.value)
        du_out = np.array(du_out)
        du_out.flags.writeable = False
        report = SSMReport(
            status=status, reason=reason, slack=float(slack), correction=correction,
            filter_time_s=time.perf_counter() - start, active=tuple(active), field=field,
            field_margin=field - state.field_min, clearance=distance,
            stop_time=brake.stop_time, separation=float(separation),
            ssm_margin=float(distance - separation), c_dot_allowed=float(allowed),
            human_speed=model.human_speed,
        )
        command = ControlCommand(float(c_out), du_out, protective_stop=self.stopped)
        self.last = SSMResult(command, report)
        return self.last


def _ssm_step_info(flt: SSMFilter, reports: list[SSMReport], timings: bool) -> dict[str, Any]:
    """``info["shield"]``: the CBF shield's keys (step_shield_info) plus the separation
    (last tick), the smallest ssm_margin and the last c_dot_allowed."""
    summary = step_shield_info(flt, reports, timings=timings)
    if reports:
        summary["separation"] = float(reports[-1].separation)
        summary["ssm_margin"] = float(min(r.ssm_margin for r in reports))
        summary["c_dot_allowed"] = float(reports[-1].c_dot_allowed)
    else:
        summary.update(dict.fromkeys(SSM_INFO_KEYS, None))
    return _nan_to_none(summary)


def _nan_to_none(summary: dict[str, Any]) -> dict[str, Any]:
    """What the SSM shield does not compute (lower_margin, a field the env did not attach)
    is None, not NaN: info must compare equal between two runs of the same seed."""
    return {k: None if isinstance(v, float) and math.isnan(v) else v
            for k, v in summary.items()}


def _ssm_reset_info(timings: bool) -> dict[str, Any]:
    return {**summarize_reports([], timings=timings), **dict.fromkeys(SSM_INFO_KEYS, None)}


class _SSMHooks(ShieldHookMixin):
    """ShieldHookMixin with the SSM report's extra keys."""

    def _step_info(self) -> dict[str, Any]:
        return _ssm_step_info(self.filter, self.tick_reports, self.record_timings)

    def _reset_info(self) -> dict[str, Any]:
        return _ssm_reset_info(self.record_timings)

    def _setup(self, env: Any, params: SSMParams | None, timings: bool) -> None:
        self.params = params if params is not None else SSMParams()
        self.filter = SSMFilter(self.params)
        self.filter.check_period(control_period(env.unwrapped))
        self.record_timings = bool(timings)
        self.timings = ShieldTimings()
        self.tick_reports = []
        self._install_hook()


class SSMShield(_SSMHooks, gym.Wrapper, RecordConstructorArgs):
    """Speed-and-separation monitoring in front of any policy (Gymnasium).

    The drop-in alternative to :class:`shields.CBFShield`: the same env interface, hook
    and ``info["shield"]`` keys (plus ``separation``, ``ssm_margin``, ``c_dot_allowed``).

    Args:
        env: an env whose ``unwrapped`` provides the shield interface.
        params: :class:`SSMParams`; keyword overrides of its fields may be given instead
            (``human_speed_mode="measured"``).
        timings: also put the step's wall-clock times in ``info["shield"]``.

    Raises:
        IncompatibleEnvError (TypeError): the env does not provide the interface.
    """

    def __init__(self, env: gym.Env, params: SSMParams | None = None, *,
                 timings: bool = False, **overrides: Any) -> None:
        check_shieldable(env.unwrapped)
        RecordConstructorArgs.__init__(self, params=params, timings=timings,
                                       _disable_deepcopy=True, **overrides)
        gym.Wrapper.__init__(self, env)
        self._setup(env, _params(params, overrides), timings)

    def reset(self, **kwargs):
        self.tick_reports = []
        self._install_hook()
        self.filter.start_episode()
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "shield": self._reset_info()}

    def step(self, action):
        self.tick_reports = []
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "shield": self._step_info()}

    def close(self):
        self._remove_hook()
        super().close()


class ParallelSSMShield(_SSMHooks, BaseParallelWrapper, RecordConstructorArgs):
    """Speed-and-separation monitoring in front of a PettingZoo ParallelEnv.

    The robots' and the scaler's actions form one collective (c_ddot, delta_u), filtered
    every control tick as by :class:`SSMShield`; any other agent's action (the human's)
    passes untouched. Every agent's info gains ``info["shield"]``.
    """

    def __init__(self, env: ParallelEnv, params: SSMParams | None = None, *,
                 timings: bool = False, **overrides: Any) -> None:
        check_shieldable(env.unwrapped)
        RecordConstructorArgs.__init__(self, params=params, timings=timings,
                                       _disable_deepcopy=True, **overrides)
        BaseParallelWrapper.__init__(self, env)
        self._setup(env, _params(params, overrides), timings)

    @property
    def max_cycles(self) -> int:
        return self.env.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.env.max_cycles = value

    def reset(self, seed: int | None = None, options: dict | None = None):
        self.tick_reports = []
        self._install_hook()
        self.filter.start_episode()
        observations, infos = self.env.reset(seed=seed, options=options)
        return observations, {a: {**i, "shield": self._reset_info()} for a, i in infos.items()}

    def step(self, actions):
        self.tick_reports = []
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        return observations, rewards, terminations, truncations, {
            a: {**i, "shield": self._step_info()} for a, i in infos.items()}

    def close(self) -> None:
        self._remove_hook()
        super().close()


def _params(params: SSMParams | None, overrides: dict[str, Any]) -> SSMParams:
    if params is not None and overrides:
        raise TypeError("give either params or keyword overrides, not both")
    if params is not None:
        if not isinstance(params, SSMParams):
            raise ShieldConfigError(f"params must be an SSMParams, got {params!r}")
        return params
    known = {f.name for f in dataclasses.fields(SSMParams)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"unknown SSMParams fields {unknown}; known: {sorted(known)}")
    return SSMParams(**overrides)
