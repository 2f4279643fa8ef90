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
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np

from shields.barriers import (
    FieldRate,
    clearance_barrier,
    clearance_rows,
    field_rate,
    field_rows,
)
from shields.brake import Brake, protective_brake
from shields.cbf import build_hard_rows, null_space_basis
from shields.clearance import Clearances, clearances
from shields.errors import ShieldConfigError
from shields.params import CBFParams
from shields.qp import (
    DaqpSolve,
    ShieldQP,
    SolveFn,
    active_rows,
    build_qp,
    cost_matrix,
    residual,
    solve_function,
)
from shields.state import ControlCommand, ShieldState
from shields.supervisor import Supervisor

try:  # the compiled tick (numba is a runtime dependency; numpy is the reference)
    from shields import tick_arrays as _arrays
    from shields import tick_kernel as _tick
    from shields import tick_layout as _lay
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _tick = None

STATUSES: tuple[str, ...] = ("optimal", "stopped", "relaxed", "fallback")
BACKENDS = ("numba", "numpy")


class FieldLike(Protocol):
    """What the filter reads from a field evaluation (``shields.field.FieldEvaluation``).

    ``dF/dt = sum(W0 * a0) + sum(W1 * a1) + w`` for the segment endpoint
    accelerations a0, a1 (N, L, 3).
    """

    value: float
    W0: np.ndarray
    W1: np.ndarray
    w: float


@dataclass(frozen=True)
class FieldSet:
    """The three field evaluations of one tick: real, human frozen, ungated and frozen."""

    total: FieldLike
    frozen: FieldLike
    lower: FieldLike


FieldsFn = Callable[[ShieldState], FieldSet]
#: ``ShieldState -> Clearances | None``: the capsule clearances (default shields.clearance).
ClearancesFn = Callable[[ShieldState], "Clearances | None"]


@dataclass(frozen=True)
class _NoHuman:
    """The field of an empty cell: infinitely safe, insensitive to the robots."""

    value: float
    W0: np.ndarray
    W1: np.ndarray
    w: float


def evaluate_tick_fields(state: ShieldState) -> FieldSet:
    """Default :data:`FieldsFn`: the fields the env attached (``field``, and
    ``frozen_field`` and ``lower_field`` when it evaluated them in the same pass), and
    the others from one :func:`shields.field.evaluate_fields` call (they share their
    geometry)."""
    if state.field is not None and state.frozen_field is not None \
            and state.lower_field is not None:
        return FieldSet(state.field, state.frozen_field, state.lower_field)
    if state.human_p.shape[0] == 0:
        zeros = np.zeros_like(state.seg_p0)
        empty = _NoHuman(math.inf, zeros, zeros, 0.0)
        return FieldSet(empty, empty, empty)
    from shields.field import evaluate_fields  # local: keeps this module importable alone

    still = np.zeros_like(state.human_v)
    variants = [(still, still, True), (still, still, False)]
    if state.field is None:
        variants.insert(0, (state.human_v, state.human_a, True))
    fields = evaluate_fields(state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1,
                             state.human_p, tuple(variants), m_h=state.m_h, f_min=state.f_min)
    total = state.field if state.field is not None else fields[0]
    return FieldSet(total, fields[-2], fields[-1])


@dataclass(frozen=True)
class ShieldReport:
    """What the shield did on one control tick (``info["shield"]``).

    Attributes:
        status: "optimal" (the QP's point), "stopped" (the protective stop holds the
            robots; nothing is violated now), "relaxed" (the protective stop because
            the QP is infeasible), "fallback" (the protective stop because no backend
            solved the QP).
        reason: why the stop engaged or holds, else None.
        unavoidable: a tick of a stop engaged on the first uncertifiable tick, before
            rest (shields.supervisor); onset: the first such tick.
        slack: the largest shortfall of a barrier row at the applied action (units of
            that barrier's rate), 0 when all hold.
        correction: |filtered - policy| in normalised action units
            (c_ddot / c_ddot_max, delta_u / delta_u_max).
        solve_time_s, filter_time_s: the solves alone; the whole filter call.
        active: names of the rows at their bound, e.g. "field", "c_dot_min",
            "qd_max[robot_1.base_x]", "tau_min[robot_0.j2]".
        field, field_margin: F-bar and F-bar - F-bar_min.
        lower_margin: F-hat - F-bar_min (the ungated, frozen lower bound).
        clearance: the smallest capsule clearance, m (inf without bodies).
        stop_time: the protective stop's predicted time to rest, s.
        mu1, mu2, mu3: dF/dt = mu1 c_ddot + sum(mu2 * delta_u) + mu3 (eq. 25), mu2 (N, J).
        residual: worst row violation of the QP point (decision-space distance), inf
            when none was applied.
        solver: the backend that solved the QP ("injected", or None when none did).
    """

    status: str
    reason: str | None
    unavoidable: bool
    onset: bool
    slack: float
    correction: float
    solve_time_s: float
    filter_time_s: float
    active: tuple[str, ...]
    field: float
    field_margin: float
    lower_margin: float
    clearance: float
    stop_time: float
    mu1: float
    mu2: np.ndarray
    mu3: float
    residual: float
    solver: str | None

    def to_info(self) -> dict[str, Any]:
        """Plain-dict form for an env's ``info`` (arrays as lists)."""
        return {
            "status": self.status, "reason": self.reason, "unavoidable": self.unavoidable,
            "slack": self.slack, "correction": self.correction,
            "solve_time_s": self.solve_time_s, "filter_time_s": self.filter_time_s,
            "active": list(self.active), "field": self.field, "field_margin": self.field_margin,
            "lower_margin": self.lower_margin, "clearance": self.clearance,
            "stop_time": self.stop_time, "mu1": self.mu1, "mu2": self.mu2.tolist(),
            "mu3": self.mu3, "residual": self.residual, "solver": self.solver,
        }


class FilterResult:
    """The command for the env, its report, and the QP behind it (for logs).

    ``qp`` is built on first access when the compiled path gave only its arrays.
    """

    __slots__ = ("command", "report", "_qp")

    def __init__(self, command: ControlCommand, report: ShieldReport,
                 qp: ShieldQP | Callable[[], ShieldQP]) -> None:
        self.command = command
        self.report = report
        self._qp = qp

    @property
    def qp(self) -> ShieldQP:
        if not isinstance(self._qp, ShieldQP):
            self._qp = self._qp()
        return self._qp

    @property
    def c_ddot(self) -> float:
        return self.command.c_ddot

    @property
    def delta_u(self) -> np.ndarray:
        return self.command.delta_u

    def __repr__(self) -> str:
        return f"FilterResult(command={self.command!r}, report={self.report!r})"

    def __reduce__(self):  # a copy carries the QP itself, never the builder
        return (FilterResult, (self.command, self.report, self.qp))


class SafetyFilter:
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

    def _filter_numpy(self, state: ShieldState, c_ddot: float,
                      delta_u: np.ndarray) -> FilterResult:
        """The reference: the numpy builders of shields.cbf, .barriers, .clearance, .qp."""
        start = time.perf_counter()
        state.validate()
        if state.dt != self._checked_dt:
            self.check_period(state.dt)
        if (state.m_h, state.f_min) != self._checked_field:
            check_field_params(state.m_h, state.f_min)
            self._checked_field = (state.m_h, state.f_min)
        delta_u = np.asarray(delta_u, dtype=float)
        if delta_u.shape != state.q.shape or not np.all(np.isfinite(delta_u)):
            raise ShieldConfigError(
                f"delta_u must be a finite array of shape {state.q.shape}, got {delta_u.shape}"
            )
        if not math.isfinite(c_ddot):
            raise ShieldConfigError(f"c_ddot must be finite, got {c_ddot}")
        c_ddot = float(c_ddot)
        prm = self.params

        basis = null_space_basis(state.task_jacobian)
        fs = self._fields(state)
        total, frozen, lower = (field_rate(state, f) for f in (fs.total, fs.frozen, fs.lower))
        clr = self._clearances(state)
        rows = build_hard_rows(state, prm, basis)
        barriers = field_rows(state, total, frozen, lower, basis, prm) + clearance_rows(
            state, clr, basis, prm)
        n_x = rows.A.shape[1]
        if n_x not in self._cost:
            self._cost[n_x] = cost_matrix(n_x, prm)
        qp = build_qp(rows, barriers, basis, c_ddot, delta_u, prm, P=self._cost[n_x])
        brake = protective_brake(state, prm.torque_margin)
        at_rest = float(np.max(np.abs(state.qd), initial=0.0)) <= prm.stop.rest_speed
        approach, release_ok = self._approach(state, total, frozen, lower, clr, brake, at_rest)

        # In a held stop the QP matters only once the robots could be released.
        need_qp = self.supervisor.mode == "move" or (at_rest and release_ok and approach is None)
        x, solver, _, solve_time, decision = self._solve_and_decide(
            need_qp, lambda: (*self._solve(qp), math.inf), approach, at_rest, release_ok,
            state.dt)
        onset = decision.onset

        if decision.apply_qp:
            c_out = float(np.clip(x[0], -state.c_ddot_max, state.c_ddot_max))
            du = np.einsum("njk,nk->nj", basis, x[1:].reshape(basis.shape[0], -1))
            du_out = np.clip(du, -state.delta_u_max, state.delta_u_max)
            res = residual(qp, x)
            x_applied = x
        else:
            c_out, du_out, res = brake.c_ddot, brake.delta_u, math.inf
            x_applied = None
        qdd = state.clik_a + state.clik_b * c_out + du_out
        slack = max((row.shortfall(x_applied) for row in barriers), default=0.0) \
            if x_applied is not None else _brake_shortfall(barriers, total, frozen, lower, qdd)
        self._counts[decision.status] += 1

        du_scale = np.asarray(state.delta_u_max, dtype=float)
        correction = math.sqrt(
            ((c_out - c_ddot) / state.c_ddot_max) ** 2
            + float(np.sum(((du_out - delta_u) / du_scale) ** 2))
        )
        mu1, mu2, mu3 = total.mu(state)
        mu2 = mu2.copy()
        mu2.flags.writeable = False
        du_out = np.array(du_out)
        du_out.flags.writeable = False
        report = ShieldReport(
            status=decision.status, reason=decision.reason,
            unavoidable=decision.unavoidable, onset=onset, slack=float(slack),
            correction=correction, solve_time_s=solve_time,
            filter_time_s=time.perf_counter() - start,
            active=active_rows(qp, x_applied, prm.active_tol) if x_applied is not None else (),
            field=total.value, field_margin=total.value - state.field_min,
            lower_margin=lower.value - state.field_min,
            clearance=math.inf if clr is None else clr.minimum(),
            stop_time=brake.stop_time, mu1=mu1, mu2=mu2, mu3=mu3, residual=res,
            solver=solver if decision.apply_qp else None,
        )
        command = ControlCommand(c_out, du_out, protective_stop=not decision.apply_qp,
                                 unavoidable=decision.unavoidable, onset=onset)
        self.last = FilterResult(command=command, report=report, qp=qp)
        return self.last

    # ------------------------------------------------------------------ compiled tick
    def _filter_compiled(self, state: ShieldState, c_ddot: float,
                         delta_u: np.ndarray) -> FilterResult | None:
        """The tick through shields.tick_kernel: the same rows, QP, brake and approach
        tests as the reference, in one compiled call. None when the reference must run
        instead: a state, action or field it does not take (the reference then raises
        its message, or computes the tick)."""
        start = time.perf_counter()
        if state.dt != self._checked_dt or (state.m_h, state.f_min) != self._checked_field:
            state.validate()  # the reference's checks, in its order
            if state.dt != self._checked_dt:
                self.check_period(state.dt)
            if (state.m_h, state.f_min) != self._checked_field:
                check_field_params(state.m_h, state.f_min)
                self._checked_field = (state.m_h, state.f_min)
        prm = self.params
        if self._prm is None or self._prm[0] != state.dt:
            self._prm = (state.dt, _arrays.pack_params(prm, state.dt))
        q, seg_radius, bones, bone_radius = (state.q, state.seg_radius, state.human_bones,
                                             state.bone_radius)
        has_bodies = seg_radius is not None
        if has_bodies != (bones is not None) or has_bodies != (bone_radius is not None):
            return None
        try:
            c_val = float(c_ddot)
            du = np.asarray(delta_u, dtype=float)
            n, n_j = q.shape
            n_l, n_b = state.seg_p0.shape[1], bones.shape[0] if has_bodies else 0
        except (TypeError, ValueError, AttributeError):
            return None
        key = (n, n_j, n_l, n_b)
        work = self._work.get(key)
        if work is None:
            work = self._work[key] = _arrays.TickWork(n, n_j, n_l, n_b, prm)
        total, frozen, lower = state.field, state.frozen_field, state.lower_field
        if self._fields is not evaluate_tick_fields or total is None or frozen is None \
                or lower is None:  # (evaluate_tick_fields takes the env's when it has all)
            fs = self._fields(state)
            total, frozen, lower = fs.total, fs.frozen, fs.lower
        if prm.torque_rows == "paper":
            try:
                acc_lo, acc_hi = _arrays.paper_torque_bounds(state, prm)
            except (TypeError, ValueError, np.linalg.LinAlgError):
                return None
        else:
            acc_lo = acc_hi = work.zeros
        if not has_bodies:
            seg_radius, bones, bone_radius = work.no_radius, work.no_bones, work.no_radius
        try:
            scalars = np.array((state.c, state.c_dot, state.field_min, state.dt,
                                state.c_ddot_max, state.m_h, state.f_min, c_val, total.value,
                                frozen.value, lower.value, total.w, frozen.w, lower.w),
                               dtype=float)
            Cb = np.empty(work.sizes[0])
            barb = np.empty(work.sizes[1])
            srcb = np.empty(work.sizes[2], dtype=np.int64)
            args = (q, state.qd, state.clik_a, state.clik_b, state.task_jacobian,
                    state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1, state.seg_jac0,
                    state.seg_jac1, state.seg_jdqd0, state.seg_jdqd1, state.human_p,
                    state.human_v, state.human_a, state.mass_matrix, state.bias,
                    state.q_min, state.q_max, state.qd_max, state.tau_max,
                    state.delta_u_max, du, seg_radius, bones, bone_radius, has_bodies,
                    total.W0, total.W1, frozen.W0, frozen.W1, lower.W0, lower.W1, acc_lo,
                    acc_hi, scalars, self._prm[1], work.wsf, work.wsi, Cb, barb, srcb)
            _tick.shield_tick(*args)
        except (TypeError, ValueError, AttributeError):  # a type the kernel does not take
            return None
        io = work.io.tolist()
        if io[_lay.I_STATUS] == 2:
            # an ill-conditioned task Jacobian: the reference's SVD basis, whose choice
            # among the null directions the QR's would not repeat (tick_kernel.condition)
            work.basis[...] = null_space_basis(state.task_jacobian)
            work.io[_lay.I_BASIS_GIVEN] = 1
            try:
                _tick.shield_tick(*args)
            finally:
                work.io[_lay.I_BASIS_GIVEN] = 0
            io = work.io.tolist()
        if io[_lay.I_STATUS] == 0:
            return None  # the reference raises the message
        if not math.isfinite(c_val):
            raise ShieldConfigError(f"c_ddot must be finite, got {c_ddot}")
        so = work.so.tolist()
        m, n_x = work.m, work.n_x
        n_bar, n_kept = io[_lay.I_N_BAR], io[_lay.I_N_KEPT]
        n_rows = m + n_kept
        builder = _arrays.CompiledQP(work, self._cost_matrix(n_x), work.qvec.copy(), Cb,
                                     barb, srcb, n_rows, n_bar,
                                     barb[:n_bar, n_x + 4].tolist(),
                                     (so[_lay.S_C_LO], so[_lay.S_C_HI]))
        at_rest = so[_lay.S_MAX_QD] <= prm.stop.rest_speed
        approach, release_ok = _arrays.approach(so, io, prm)

        need_qp = self.supervisor.mode == "move" or (at_rest and release_ok and approach is None)
        x, solver, res, solve_time, decision = self._solve_and_decide(
            need_qp, lambda: self._solve_compiled(builder, io[_lay.I_HOLDS] == 1, work),
            approach, at_rest, release_ok, state.dt)
        onset = decision.onset

        du_max = state.delta_u_max
        if decision.apply_qp:
            du_out = np.empty((n, n_j))
            active_flags = np.empty(n_rows, dtype=np.int64)
            out = work.out
            _tick.apply_point(x, work.basis, Cb, n_rows, barb, n_bar, prm.active_tol,
                              du_max, state.c_ddot_max, c_val, du, du_out, active_flags, out)
            c_out, slack, correction = out.tolist()
            active = builder.active_names(active_flags)
        else:
            c_out, slack, res = so[_lay.S_BRAKE_C_DDOT], so[_lay.S_BRAKE_SLACK], math.inf
            du_out = work.brake_du.copy()
            correction = _tick.correction(c_out, c_val, du_out, du, state.c_ddot_max, du_max)
            active = ()
        self._counts[decision.status] += 1
        mu2 = work.g[0].copy()
        mu2.flags.writeable = False
        du_out.flags.writeable = False
        fs_t = work.fs[0].tolist()
        total_value, lower_value = float(total.value), float(lower.value)
        # ShieldReport's fields in their order, without __init__'s per-field setattr
        report = object.__new__(ShieldReport)
        report.__dict__.update({
            "status": decision.status, "reason": decision.reason,
            "unavoidable": decision.unavoidable, "onset": onset, "slack": float(slack),
            "correction": correction, "solve_time_s": solve_time,
            "filter_time_s": time.perf_counter() - start, "active": active,
            "field": total_value, "field_margin": total_value - state.field_min,
            "lower_margin": lower_value - state.field_min, "clearance": so[_lay.S_CLR_MIN],
            "stop_time": so[_lay.S_STOP_TIME], "mu1": fs_t[1], "mu2": mu2, "mu3": fs_t[2],
            "residual": res, "solver": solver if decision.apply_qp else None})
        command = ControlCommand(c_out, du_out, protective_stop=not decision.apply_qp,
                                 unavoidable=decision.unavoidable, onset=onset)
        self.last = FilterResult(command, report, builder)
        return self.last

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

    def _solve_compiled(
        self, builder: _arrays.CompiledQP, holds: bool, work: _arrays.TickWork,
    ) -> tuple[np.ndarray | None, str | None, str | None, bool, float]:
        """_solve on the kernel's arrays: daqp (the default backend) takes them as they
        are, with the unconstrained minimiser when it meets every row (as DaqpSolve); any
        other backend gets the ShieldQP. Also returns the accepted point's residual."""
        if builder.blocked:
            return None, None, "no input can meet " + ", ".join(builder.blocked), False, \
                math.inf

        def attempt(solve: Any) -> Any:
            if type(solve) is DaqpSolve:
                return work.x0.copy() if holds else solve.solve_compact(
                    *builder.compact(copy=False))
            return solve(builder())

        return self._retry(attempt, builder.residual)

    # ------------------------------------------------------------------ pieces
    def _solve(self, qp: ShieldQP) -> tuple[np.ndarray | None, str | None, str | None, bool]:
        """(x, backend, why infeasible, every backend failed) for the QP."""
        if qp.blocked:
            return None, None, "no input can meet " + ", ".join(qp.blocked), False
        return self._retry(lambda solve: solve(qp), lambda x: residual(qp, x))[:4]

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

    def _approach(
        self, state: ShieldState, total: FieldRate, frozen: FieldRate, lower: FieldRate,
        clr: Clearances | None, brake: Brake, at_rest: bool,
    ) -> tuple[str | None, bool]:
        """(why an approach test fails or None, whether the release margins hold)."""
        stop = self.params.stop
        eps = self.params.sampling_margin(state.dt)
        horizon = brake.stop_time + stop.reaction_time
        margin = total.value - state.field_min - eps
        robots = frozen.at(brake.qdd)
        human = total.at(brake.qdd) - robots
        predicted = margin + (min(human, 0.0) + min(robots, 0.0)) * horizon
        reason = None
        if predicted < 0.0:
            reason = (f"field approach: F - F_min - eps = {margin:.3g}, human share "
                      f"{human:.3g}/s, robots' share braking {robots:.3g}/s over {horizon:.3g} s")
        release = (margin >= stop.release_margin and predicted >= stop.release_margin
                   and lower.value - state.field_min - eps >= stop.release_margin)
        if clr is not None and clr.n_pairs:
            cp = self.params.clearance
            gap = (clr.clearance - cp.minimum - 0.5 * clr.robot_closing * brake.stop_time
                   - clr.human_closing * horizon)
            k = int(np.argmin(gap))
            if gap[k] < 0.0 and reason is None:
                reason = (f"clearance approach: robot_{int(clr.robot[k])}.seg"
                          f"{int(clr.segment[k])}|bone{int(clr.bone[k])} clearance "
                          f"{clr.clearance[k]:.3f} m, closing {clr.robot_closing[k]:.3g} + "
                          f"{clr.human_closing[k]:.3g} m/s")
            release = release and bool(gap.min() >= cp.release) and bool(
                clearance_barrier(clr, self.params).min() >= cp.release)
        return reason, release


def check_field_params(m_h: float, f_min: float) -> None:
    """ShieldConfigError unless the ungated field bounds the gated one from below.

    With the human frozen, a robot point slower than m_h (where m < 1) has
    |d_dot| <= |p_dot| < m_h, and f >= d + tanh(d_dot) holds there iff
    tanh(d_dot) <= f_min (docs/SHIELD.md, C.1): so tanh(m_h) <= f_min is needed. The
    paper's values pass with little to spare (tanh(0.1) = 0.0997 <= 0.1).
    """
    if math.tanh(m_h) > f_min:
        raise ShieldConfigError(
            f"the shield's lower bound F-hat <= F-bar needs tanh(m_h) <= f_min; got m_h = "
            f"{m_h}, f_min = {f_min} (tanh(m_h) = {math.tanh(m_h):.4g})"
        )


def _brake_shortfall(barriers: Sequence, total: FieldRate, frozen: FieldRate,
                     lower: FieldRate, qdd: np.ndarray) -> float:
    """Largest shortfall of the field barriers under the brake's qdd (reporting only)."""
    rates = {"field": total.at(qdd), "robot_share": frozen.at(qdd), "lower_bound": lower.at(qdd)}
    worst = 0.0
    for row in barriers:
        if row.name in rates:
            worst = max(worst, row.bound - rates[row.name])
    return worst
