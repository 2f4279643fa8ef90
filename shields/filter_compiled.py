"""The safety filter's compiled tick: shields.tick_kernel's one call for the rows, the
QP arrays, the brake and the approach numbers, and the result assembled from its arrays
(shields.tick_arrays), with the same statuses, reasons, rows and commands as the
reference (shields.filter_reference).

:class:`CompiledTick` is a part of :class:`shields.filter.SafetyFilter` (its methods
read the filter's parameters, solvers, supervisor and caches).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from shields.cbf import null_space_basis
from shields.errors import ShieldConfigError
from shields.filter_fields import check_field_params, evaluate_tick_fields
from shields.filter_report import FilterResult, ShieldReport
from shields.qp import DaqpSolve
from shields.state import ControlCommand, ShieldState

try:  # the compiled tick (numba is a runtime dependency; numpy is the reference)
    from shields import tick_arrays as _arrays
    from shields import tick_kernel as _tick
    from shields import tick_layout as _lay
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _tick = None


class CompiledTick:
    """SafetyFilter's compiled tick (``backend="numba"``, the default)."""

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
        mu2.setflags(write=False)  # (cheaper than through .flags)
        du_out.setflags(write=False)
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
                return work.x0.copy() if holds else solve.solve_clipped(
                    *builder.daqp_compact())
            return solve(builder())

        return self._retry(attempt, builder.residual)
