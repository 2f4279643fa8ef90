"""Shield wrappers: the CBF safety filter in front of any policy.

``CBFShield`` wraps a Gymnasium env that provides the shield interface
(``shield_state``, ``set_control_filter``, ``action_to_physical``,
``physical_to_action`` on ``env.unwrapped``). It installs the filter as the
env's control-tick hook, so the QP runs every control tick on the held policy
action, and adds ``info["shield"]`` to every step, keeping every other key.
The PettingZoo counterpart, ``shields.parallel.ParallelCBFShield``, shares
:func:`filter_control_tick` and :func:`step_shield_info`.

``info`` is a pure function of the seed and the actions (Gymnasium's and
PettingZoo's determinism checkers compare two runs): the wall-clock solve and
filter times are kept on the wrapper as running statistics (``wrapper.timings``,
a :class:`ShieldTimings`) and enter ``info["shield"]`` only with ``timings=True``.

The env holds the wrapper's hook through a :class:`ControlTickHook`, which
refers to the wrapper weakly: no reference cycle, so a dropped wrapper frees its
PyBullet client at once. Copies (pickle, deepcopy, cloudpickle) of a wrapper
install their own hook on their own copy of the env.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import RecordConstructorArgs

from shields.errors import IncompatibleEnvError, ShieldConfigError
from shields.filter import STATUSES, SafetyFilter, ShieldReport
from shields.params import CBFParams
from shields.qp import SolveFn
from shields.robust import PerceptionBounds, RobustClearances, RobustFields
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
    params: CBFParams | None, solve: SolveFn | None, overrides: dict[str, Any],
    *, env: Any = None, robust: bool = False,
) -> tuple[CBFParams, SafetyFilter]:
    """The wrappers' filter from ``params`` or keyword overrides of CBFParams (not both);
    with ``robust``, tightened by the perception bounds ``env`` declares (shields.robust)."""
    if params is not None and overrides:
        raise TypeError("give either params or keyword overrides, not both")
    params = params if params is not None else CBFParams(**overrides)
    if not isinstance(robust, bool):
        raise ShieldConfigError(f"robust must be True or False, got {robust!r}")
    bounds = perception_bounds(env) if robust else None
    if bounds is None or bounds.is_zero:  # perfect perception: the nominal filter, exactly
        return params, SafetyFilter(params, solve=solve)
    return params, SafetyFilter(params, solve=solve, fields=RobustFields(bounds),
                                clearances_fn=RobustClearances(bounds))


def perception_bounds(env: Any) -> PerceptionBounds | None:
    """The bounds a shieldable env declares for what its shield reads of the human
    (``env.perception_bounds()``; None: perfect perception)."""
    fn = getattr(env, "perception_bounds", None)
    if not callable(fn):
        raise IncompatibleEnvError(
            f"{type(env).__name__} declares no perception bounds (perception_bounds()): "
            "the robust shield needs them")
    bounds = fn()
    if bounds is not None and not isinstance(bounds, PerceptionBounds):
        raise IncompatibleEnvError(
            f"{type(env).__name__}.perception_bounds() must return a "
            f"shields.robust.PerceptionBounds or None, got {type(bounds).__name__}")
    return bounds


def control_period(env: Any) -> float:
    """The control period of a shieldable env, s (``env.control_period``, or the core's
    ``dt``); the filter refuses one it cannot certify (CBFParams.check_period)."""
    period = getattr(env, "control_period", None)
    if period is None:
        period = getattr(getattr(env, "core", None), "dt", None)
    if period is None:
        raise IncompatibleEnvError(
            f"{type(env).__name__} does not tell its control period (control_period)"
        )
    return float(period() if callable(period) else period)


TIMING_KEYS = ("solve_time_s", "filter_time_s")


def summarize_reports(
    reports: Sequence[ShieldReport], *, timings: bool = False
) -> dict[str, Any]:
    """One step's ``info["shield"]`` from the reports of its control ticks.

    status is the worst tick's (and reason its reason), slack and correction the largest,
    active the union of the active rows, unavoidable_ticks the ticks of a clean
    protective stop (shields.supervisor), clearance the smallest capsule clearance,
    solvers the backends that solved the step's QPs (a retry shows as a second name);
    with ``timings``, solve_time_s and filter_time_s are the sums of the ticks'
    wall-clock times (not reproducible from the seed).
    """
    if not reports:
        summary: dict[str, Any] = {
            "status": "optimal", "slack": 0.0, "correction": 0.0,
            "active": [], "ticks": 0, "status_counts": dict.fromkeys(STATUSES, 0),
            "reason": None, "unavoidable_ticks": 0, "field_margin": None,
            "lower_margin": None, "clearance": None, "solvers": [],
        }
        if timings:
            summary.update(dict.fromkeys(TIMING_KEYS, 0.0))
        return summary
    worst = max(reports, key=lambda r: _SEVERITY[r.status])
    counts = dict.fromkeys(STATUSES, 0)
    for r in reports:
        counts[r.status] += 1
    summary = {
        "status": worst.status,
        "slack": float(max(r.slack for r in reports)),
        "correction": float(max(r.correction for r in reports)),
        "active": sorted({name for r in reports for name in r.active}),
        "ticks": len(reports),
        "status_counts": counts,
        "reason": worst.reason,
        "unavoidable_ticks": int(sum(r.unavoidable for r in reports)),
        "field_margin": float(reports[-1].field_margin),
        "lower_margin": float(reports[-1].lower_margin),
        "clearance": float(min(r.clearance for r in reports)),
        "solvers": sorted({r.solver for r in reports if r.solver is not None}),
    }
    if timings:
        summary["solve_time_s"] = float(sum(r.solve_time_s for r in reports))
        summary["filter_time_s"] = float(sum(r.filter_time_s for r in reports))
    return summary


@dataclass
class ShieldTimings:
    """Running wall-clock statistics of a wrapper's filter calls since construction.

    Attributes:
        ticks: filter calls.
        solve_time_s, filter_time_s: their summed solve and whole-filter times.
        filter_time_max_s: the longest filter call.
    """

    ticks: int = 0
    solve_time_s: float = 0.0
    filter_time_s: float = 0.0
    filter_time_max_s: float = 0.0

    def add(self, report: ShieldReport) -> None:
        self.ticks += 1
        self.solve_time_s += report.solve_time_s
        self.filter_time_s += report.filter_time_s
        self.filter_time_max_s = max(self.filter_time_max_s, report.filter_time_s)

    @property
    def filter_time_mean_s(self) -> float:
        """Mean filter time per control tick (NaN before the first)."""
        return self.filter_time_s / self.ticks if self.ticks else float("nan")


class ControlTickHook:
    """What a shield wrapper installs with ``set_control_filter``.

    It calls the wrapper's ``_on_control_tick`` through a weak reference, so the env
    does not keep its wrapper alive (no cycle). If the wrapper is gone while the env
    is still stepped, the held filter keeps filtering: an unfiltered action never
    passes. A copy of the env leaves it out (``reinstalled_on_copy``): a copied
    wrapper installs its own.
    """

    reinstalled_on_copy = True

    def __init__(self, wrapper: Any, flt: SafetyFilter) -> None:
        self._wrapper = weakref.ref(wrapper)
        self._filter = flt

    def __call__(
        self, state: ShieldState, c_ddot: float, delta_u: np.ndarray
    ) -> ControlCommand:
        wrapper = self._wrapper()
        if wrapper is None:
            return filter_control_tick(self._filter, [], state, c_ddot, delta_u)
        return wrapper._on_control_tick(state, c_ddot, delta_u)


class ShieldHookMixin:
    """The hook, timing and copy plumbing shared by :class:`CBFShield` and
    :class:`shields.parallel.ParallelCBFShield` (``self.env``, ``self.filter``)."""

    filter: SafetyFilter
    tick_reports: list[ShieldReport]
    timings: ShieldTimings
    record_timings: bool

    def _install_hook(self) -> None:
        """(Re)install the hook: at construction, on every reset (close() removes it)
        and on a copy."""
        self._hook = ControlTickHook(self, self.filter)
        self.env.unwrapped.set_control_filter(self._hook)

    def _on_control_tick(
        self, state: ShieldState, c_ddot: float, delta_u: np.ndarray
    ) -> ControlCommand:
        out = filter_control_tick(self.filter, self.tick_reports, state, c_ddot, delta_u)
        self.timings.add(self.tick_reports[-1])
        return out

    def _step_info(self) -> dict[str, Any]:
        return step_shield_info(self.filter, self.tick_reports, timings=self.record_timings)

    def _reset_info(self) -> dict[str, Any]:
        return summarize_reports([], timings=self.record_timings)

    def _remove_hook(self) -> None:
        self.env.unwrapped.set_control_filter(None)

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_hook"}  # a weak reference

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._install_hook()  # the copied env was copied without the original's hook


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


def step_shield_info(
    flt: SafetyFilter, reports: Sequence[ShieldReport], *, timings: bool = False
) -> dict[str, Any]:
    """``info["shield"]`` of one step: :func:`summarize_reports` plus ``fallback_total``."""
    summary = summarize_reports(reports, timings=timings)
    summary["fallback_total"] = int(flt.counts["fallback"])
    return summary


class CBFShield(ShieldHookMixin, gym.Wrapper, RecordConstructorArgs):
    """Filter every action of any policy through the CBF trajectory-scaling QP.

    Args:
        env: an env whose ``unwrapped`` provides the shield interface.
        params: CBF gains and solver settings; keyword overrides of
            :class:`shields.cbf.CBFParams` may be given instead (``gamma_F=2.0``).
        solve: optional solver injection (tests, custom backends).
        timings: also put the step's wall-clock ``solve_time_s`` and ``filter_time_s``
            in ``info["shield"]`` (then ``info`` is no longer reproducible from the seed).
        robust: keep the guarantee for every human state consistent with what the env's
            person tracker reports, within the bounds it declares
            (``env.unwrapped.perception_bounds()``, docs/SHIELD.md G); with perfect
            perception this is the nominal shield, bit for bit.

    Attributes:
        filter: the :class:`SafetyFilter` (its ``counts`` and ``last`` result).
        tick_reports: the reports of the last step's control ticks.
        timings: :class:`ShieldTimings`, running wall-clock statistics.

    Raises:
        IncompatibleEnvError (TypeError): the env does not provide the interface.
    """

    def __init__(
        self,
        env: gym.Env,
        params: CBFParams | None = None,
        *,
        solve: SolveFn | None = None,
        timings: bool = False,
        robust: bool = False,
        **overrides: Any,
    ) -> None:
        check_shieldable(env.unwrapped)
        # gym.make(wrapper.spec) rebuilds the wrapper from these (before Wrapper.__init__).
        RecordConstructorArgs.__init__(
            self, params=params, solve=solve, timings=timings, robust=robust,
            _disable_deepcopy=True, **overrides,
        )
        gym.Wrapper.__init__(self, env)
        self.params, self.filter = make_filter(params, solve, overrides, env=env.unwrapped,
                                               robust=robust)
        self.filter.check_period(control_period(env.unwrapped))
        self.record_timings = bool(timings)
        self.timings = ShieldTimings()
        self.tick_reports: list[ShieldReport] = []
        self._install_hook()

    def reset(self, **kwargs):
        self.tick_reports = []
        self._install_hook()
        self.filter.start_episode()
        obs, info = self.env.reset(**kwargs)
        info = dict(info)
        info["shield"] = self._reset_info()
        return obs, info

    def step(self, action):
        self.tick_reports = []
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["shield"] = self._step_info()
        return obs, reward, terminated, truncated, info

    def close(self):
        self._remove_hook()
        super().close()
