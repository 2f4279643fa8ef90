"""The safety filter: (ShieldState, policy action) -> (ControlCommand, ShieldReport).

One call per control tick: the field three ways (the real one, with the human frozen,
and ungated with the human frozen, eqs. 14-25), the capsule clearances, the hard rows
(32)-(36), the barrier rows (31), (31r), (31b), (31c), the reduced QP (30) solved by
a chain of backends and checked independently, the protective brake and the approach
tests, and the supervisor's choice between the QP's point and the protective stop.
The unfiltered action is never passed through (docs/SHIELD.md).

A policy ``delta_u`` outside the null space of the task Jacobians is projected onto
it (eq. 36 by construction): the filtered ``delta_u`` never disturbs the cooperative
task, and the removed part counts in ``correction``.

Parts, every public name importable from here as well: shields.filter_fields (what the
filter reads of the field: FieldSet, evaluate_tick_fields, check_field_params),
shields.filter_report (ShieldReport, FilterResult, STATUSES), shields.filter_compiled
(the compiled tick, the default) and shields.filter_reference (the numpy reference).
This module keeps SafetyFilter itself: its state, the backend chain and the decision.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np

from shields.clearance import clearances
from shields.errors import ShieldConfigError
from shields.filter_compiled import CompiledTick, _tick
from shields.filter_fields import (  # noqa: F401 - shields.filter's public names
    ClearancesFn,
    FieldLike,
    FieldSet,
    FieldsFn,
    check_field_params,
    evaluate_tick_fields,
)
from shields.filter_reference import ReferenceTick
from shields.filter_report import STATUSES, FilterResult, ShieldReport  # noqa: F401
from shields.params import CBFParams
from shields.qp import SolveFn, cost_matrix, solve_function
from shields.state import ControlCommand, ShieldState
from shields.supervisor import Supervisor

BACKENDS = ("numba", "numpy")


class SafetyFilter(CompiledTick, ReferenceTick):
    """CBF trajectory-scaling safety filter with a protective stop, env independent.

    Args:
        params: gains and solver settings.
        solve: in place of the chain of qpsolvers backends (``CBFParams.solvers``), one
            solve function ``ShieldQP -> x | None`` (reported as "injected") or a chain of
            ``(name, function)`` pairs, tried in order; whatever they return is checked.
        fields: ``ShieldState -> FieldSet``; default :func:`evaluate_tick_fields`.
        clearances_fn: ``ShieldState -> Clearances | None``; default
            :func:`shields.clearance.clearances` (the robust shield inflates them).
        backend: "numba" (the default: shields.tick_kernel, one compiled call for the
            rows, the clearances, the brake and the approach numbers) or "numpy" (the
            reference, which the tests hold the compiled path to). Without numba, or
            with a ``clearances_fn`` of one's own (the kernel computes the default
            clearances itself), numpy.
    """

    def __init__(
        self,
        params: CBFParams | None = None,
        *,
        solve: SolveFn | Sequence[tuple[str, SolveFn]] | None = None,
        fields: FieldsFn | None = None,
        clearances_fn: ClearancesFn | None = None,
        backend: str = "numba",
    ) -> None:
        if backend not in BACKENDS:
            raise ShieldConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.backend = backend if _tick is not None and clearances_fn is None else "numpy"
        self.params = params if params is not None else CBFParams()
        if solve is None:
            self._solvers: list[tuple[str, SolveFn]] = [
                (name, solve_function(name)) for name in self.params.solvers]
        elif callable(solve):
            self._solvers = [("injected", solve)]
        else:
            self._solvers = [(str(name), fn) for name, fn in solve]
            if not self._solvers or not all(callable(fn) for _, fn in self._solvers):
                raise ShieldConfigError("solve must be a function or (name, function) pairs")
        self._fields = fields if fields is not None else evaluate_tick_fields
        self._clearances = clearances_fn if clearances_fn is not None else clearances
        self._cost: dict[int, np.ndarray] = {}     # P depends only on the QP size
        self._checked_dt: float | None = None
        self._checked_field: tuple[float, float] | None = None
        self.supervisor = Supervisor(self.params.stop.release_time)
        self._counts = dict.fromkeys(STATUSES, 0)
        self.last: FilterResult | None = None
        self._prm: tuple[float, np.ndarray] | None = None   # (dt, packed parameters)
        self._work: dict[tuple, tuple] = {}                  # compiled path's scratch

    @property
    def counts(self) -> Mapping[str, int]:
        """Filter calls per status since construction or :meth:`reset`."""
        return MappingProxyType(dict(self._counts))

    def reset(self) -> None:
        """Forget the counts and the last result, and start the next episode moving."""
        self._counts = dict.fromkeys(STATUSES, 0)
        self.last = None
        self.supervisor.reset()

    def start_episode(self) -> None:
        """Start the supervisor of a new episode (the counts go on)."""
        self.supervisor.reset()
        self.last = None

    @property
    def reads_frozen_fields(self) -> bool:
        """Whether the filter reads ShieldState.frozen_field and lower_field when the env
        attaches them (the default ``fields``, :func:`evaluate_tick_fields`)."""
        return self._fields is evaluate_tick_fields

    def control_hook(
        self, state: ShieldState, c_ddot: float, delta_u: np.ndarray
    ) -> ControlCommand:
        """``env.set_control_filter`` signature; the full result is kept in ``self.last``."""
        return self.filter(state, c_ddot, delta_u).command

    def check_period(self, dt: float) -> None:
        """ShieldConfigError unless the control period is certified (CBFParams.check_period)."""
        self.params.check_period(dt)
        self._checked_dt = dt

    # ------------------------------------------------------------------ one tick
    def filter(self, state: ShieldState, c_ddot: float, delta_u: np.ndarray) -> FilterResult:
        """Filter one policy action; raises ShieldConfigError on a bad state or action."""
        if self.backend == "numba":
            result = self._filter_compiled(state, c_ddot, delta_u)
            if result is not None:
                return result
        return self._filter_numpy(state, c_ddot, delta_u)

    def _cost_matrix(self, n_x: int) -> np.ndarray:
        if n_x not in self._cost:
            self._cost[n_x] = cost_matrix(n_x, self.params)
        return self._cost[n_x]

    def _solve_and_decide(
        self, need_qp: bool,
        solve: Callable[[], tuple[np.ndarray | None, str | None, str | None, bool, float]],
        approach: str | None, at_rest: bool, release_ok: bool, dt: float,
    ) -> tuple[np.ndarray | None, str | None, float, float, Any]:
        """Solve the QP when it matters, then let the supervisor decide (C.6):
        (x, backend, residual, solve time s, the supervisor's decision)."""
        x, solver, infeasible, failed, res = None, None, None, False, math.inf
        solve_time = 0.0
        if need_qp:
            t0 = time.perf_counter()
            x, solver, infeasible, failed, res = solve()
            solve_time = time.perf_counter() - t0
        decision = self.supervisor.decide(x is not None or not need_qp, failed, infeasible,
                                          approach, at_rest, release_ok and need_qp, dt)
        return x, solver, res, solve_time, decision

    def _retry(
        self, attempt: Callable[[Any], Any], residual_of: Callable[[Any], float],
    ) -> tuple[np.ndarray | None, str | None, str | None, bool, float]:
        """Each backend in turn (CBFParams.solver, then its fallbacks) until one returns a
        point within residual_tol: (x, backend, why not, every backend failed, residual).
        A failure is data, not a crash; when every backend said "no solution" the QP is
        infeasible, anything else counts as a failure of the backends."""
        errors = []
        none_count = 0
        for name, solve in self._solvers:
            try:
                x = attempt(solve)
            except Exception as exc:  # noqa: BLE001 - any solver failure is data, not a crash
                errors.append(f"{name} raised {type(exc).__name__}: {exc}")
                continue
            if x is None:
                none_count += 1
                errors.append(f"{name}: no solution")
                continue
            res = residual_of(x)
            if res <= self.params.residual_tol:
                return np.asarray(x, dtype=float), name, None, False, res
            errors.append(f"{name}: point violates a row by {res:.3g}" if math.isfinite(res)
                          else f"{name}: non-finite or malformed point")
        return None, None, "; ".join(errors), none_count < len(self._solvers), math.inf
