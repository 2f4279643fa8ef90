"""Speed-and-separation monitoring as a control filter: the baseline shield.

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
it counts against it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from shields.brake import protective_brake
from shields.clearance import clearances, min_clearance
from shields.errors import ShieldConfigError
from shields.filter import BACKENDS, STATUSES
from shields.ssm import REST_SPEED, plan_accel_interval, plan_separation
from shields.ssm_params import SSMParams
from shields.state import ControlCommand, ShieldState

__all__ = ["SSMFilter", "SSMReport", "SSMResult"]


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
        backend: "numba" (the shield tick's compiled brake and capsule pairs, the
            default) or "numpy" (the reference: shields.brake, shields.clearance).
    """

    def __init__(self, params: SSMParams | None = None, *, backend: str = "numba") -> None:
        if params is not None and not isinstance(params, SSMParams):
            raise ShieldConfigError(f"params must be an SSMParams, got {params!r}")
        if backend not in BACKENDS:
            raise ShieldConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.backend = backend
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
        if p.human_speed_mode == "constant":  # D alone: the least clearance
            clr, distance = None, min_clearance(state, backend=self.backend)
        else:  # the measured closing speed reads every pair
            clr = clearances(state)
            distance = math.inf if clr is None or not clr.n_pairs else clr.minimum()
        brake = protective_brake(state, p.torque_margin, backend=self.backend)
        model = plan_separation(state, p, clr, brake, lookahead=dt, backend=self.backend)
        allowed = model.allowed(distance)
        lo, hi = plan_accel_interval(state, p.torque_margin, backend=self.backend)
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
