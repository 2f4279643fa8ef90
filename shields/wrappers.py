"""Shield wrappers: the CBF safety filter in front of any policy.

``CBFShield`` wraps a Gymnasium env that provides the shield interface
(``shield_state``, ``set_control_filter``, ``action_to_physical``,
``physical_to_action`` on ``env.unwrapped``). It installs the filter as the
env's control-tick hook, so the QP runs every control tick on the held policy
action, and adds ``info["shield"]`` to every step, keeping every other key.
The PettingZoo counterpart, ``shields.parallel.ParallelCBFShield``, shares
:func:`filter_control_tick` and :func:`step_shield_info`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from shields.errors import IncompatibleEnvError
from shields.filter import STATUSES, SafetyFilter, ShieldReport
from shields.params import CBFParams
from shields.qp import SolveFn
from shields.state import ControlCommand, ShieldState

REQUIRED_METHODS = (
    "shield_state", "set_control_filter", "action_to_physical", "physical_to_action",
)
_SEVERITY = {status: rank for rank, status in enumerate(STATUSES)}


def check_shieldable(env: Any) -> None:
    """Raise IncompatibleEnvError (a TypeError) if ``env`` lacks the shield interface."""
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(env, m, None))]
    if missing:
        raise IncompatibleEnvError(
            f"{type(env).__name__} cannot be shielded: it lacks {missing} "
            "(see docs/ARCHITECTURE.md, 'The shield interface')"
        )


def make_filter(
    params: CBFParams | None, solve: SolveFn | None, overrides: dict[str, Any]
) -> tuple[CBFParams, SafetyFilter]:
    """The wrappers' filter from ``params`` or keyword overrides of CBFParams (not both)."""
    if params is not None and overrides:
        raise TypeError("give either params or keyword overrides, not both")
    params = params if params is not None else CBFParams(**overrides)
    return params, SafetyFilter(params, solve=solve)


def control_period(env: Any) -> float:
    """The control period of a shieldable env, s (``env.unwrapped.control_period``, or
    the core's ``dt``); ShieldConfigError from the filter if the shield cannot certify it."""
    period = getattr(env, "control_period", None)
    if period is None:
        period = getattr(getattr(env, "core", None), "dt", None)
    if period is None:
        raise IncompatibleEnvError(
            f"{type(env).__name__} does not tell its control period (control_period)"
        )
    return float(period() if callable(period) else period)


def summarize_reports(reports: Sequence[ShieldReport]) -> dict[str, Any]:
    """One step's ``info["shield"]`` from the reports of its control ticks.

    status is the worst tick's, slack and correction the largest, solve_time_s
    the sum, active the union of the active rows, unavoidable_ticks the ticks of a clean
    protective stop (shields.supervisor), reason the worst tick's.
    """
    if not reports:
        return {
            "status": "optimal", "slack": 0.0, "correction": 0.0, "solve_time_s": 0.0,
            "filter_time_s": 0.0, "active": [], "ticks": 0,
            "status_counts": dict.fromkeys(STATUSES, 0), "reason": None,
            "unavoidable_ticks": 0, "field_margin": None, "lower_margin": None,
            "clearance": None,
        }
    worst = max(reports, key=lambda r: _SEVERITY[r.status])
    counts = dict.fromkeys(STATUSES, 0)
    for r in reports:
        counts[r.status] += 1
    return {
        "status": worst.status,
        "slack": float(max(r.slack for r in reports)),
        "correction": float(max(r.correction for r in reports)),
        "solve_time_s": float(sum(r.solve_time_s for r in reports)),
        "filter_time_s": float(sum(r.filter_time_s for r in reports)),
        "active": sorted({name for r in reports for name in r.active}),
        "ticks": len(reports),
        "status_counts": counts,
        "reason": worst.reason,
        "unavoidable_ticks": int(sum(r.unavoidable for r in reports)),
        "field_margin": float(reports[-1].field_margin),
        "lower_margin": float(reports[-1].lower_margin),
        "clearance": float(min(r.clearance for r in reports)),
    }


def filter_control_tick(
    flt: SafetyFilter,
    reports: list[ShieldReport],
    state: ShieldState,
    c_ddot: float,
    delta_u: np.ndarray,
) -> ControlCommand:
    """One control tick of a shield wrapper: filter and record the report.

    The body of the control-tick hook that :class:`CBFShield` and
    :class:`shields.parallel.ParallelCBFShield` install with ``set_control_filter``.
    """
    result = flt.filter(state, c_ddot, delta_u)
    reports.append(result.report)
    return result.command


def step_shield_info(flt: SafetyFilter, reports: Sequence[ShieldReport]) -> dict[str, Any]:
    """``info["shield"]`` of one step: :func:`summarize_reports` plus ``fallback_total``."""
    summary = summarize_reports(reports)
    summary["fallback_total"] = int(flt.counts["fallback"])
    return summary


class CBFShield(gym.Wrapper):
    """Filter every action of any policy through the CBF trajectory-scaling QP.

    Args:
        env: an env whose ``unwrapped`` provides the shield interface.
        params: CBF gains and solver settings; keyword overrides of
            :class:`shields.cbf.CBFParams` may be given instead (``gamma_F=2.0``).
        solve: optional solver injection (tests, custom backends).

    Raises:
        IncompatibleEnvError (TypeError): the env does not provide the interface.
    """

    def __init__(
        self,
        env: gym.Env,
        params: CBFParams | None = None,
        *,
        solve: SolveFn | None = None,
        **overrides: Any,
    ) -> None:
        check_shieldable(env.unwrapped)
        super().__init__(env)
        self.params, self.filter = make_filter(params, solve, overrides)
        self.filter.check_period(control_period(env.unwrapped))
        self.tick_reports: list[ShieldReport] = []
        env.unwrapped.set_control_filter(self._on_control_tick)

    def _on_control_tick(self, state, c_ddot: float, delta_u: np.ndarray) -> ControlCommand:
        return filter_control_tick(self.filter, self.tick_reports, state, c_ddot, delta_u)

    def reset(self, **kwargs):
        self.tick_reports = []
        self.filter.start_episode()
        obs, info = self.env.reset(**kwargs)
        info = dict(info)
        info["shield"] = summarize_reports([])
        return obs, info

    def step(self, action):
        self.tick_reports = []
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["shield"] = step_shield_info(self.filter, self.tick_reports)
        return obs, reward, terminated, truncated, info

    def close(self):
        self.env.unwrapped.set_control_filter(None)
        super().close()
