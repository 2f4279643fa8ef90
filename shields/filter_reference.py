"""The safety filter's reference tick: the numpy builders of shields.cbf, .barriers,
.clearance and .qp, which the tests hold the compiled tick (shields.filter_compiled) to.

:class:`ReferenceTick` is a part of :class:`shields.filter.SafetyFilter` (its methods
read the filter's parameters, solvers, supervisor and caches).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from shields.barriers import FieldRate, clearance_barrier, clearance_rows, field_rate, field_rows
from shields.brake import Brake, protective_brake
from shields.cbf import build_hard_rows, null_space_basis
from shields.clearance import Clearances, accelerating, human_closure
from shields.errors import ShieldConfigError
from shields.filter_fields import check_field_params
from shields.filter_report import FilterResult, ShieldReport
from shields.qp import ShieldQP, active_rows, build_qp, cost_matrix, residual
from shields.state import ControlCommand, ShieldState


class ReferenceTick:
    """SafetyFilter's numpy tick (``backend="numpy"``, and whatever the compiled tick
    does not take)."""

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


    def _solve(self, qp: ShieldQP) -> tuple[np.ndarray | None, str | None, str | None, bool]:
        """(x, backend, why infeasible, every backend failed) for the QP."""
        if qp.blocked:
            return None, None, "no input can meet " + ", ".join(qp.blocked), False
        return self._retry(lambda solve: solve(qp), lambda x: residual(qp, x))[:4]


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
            gap = (clr.clearance - cp.minimum - 0.5 * clr.robot_closing * brake.stop_time) \
                - human_closure(clr.human_closing, clr.human_accel, horizon,
                                stop.human_speed_cap)
            k = int(np.argmin(gap))
            if gap[k] < 0.0 and reason is None:
                reason = (f"clearance approach: robot_{int(clr.robot[k])}.seg"
                          f"{int(clr.segment[k])}|bone{int(clr.bone[k])} clearance "
                          f"{clr.clearance[k]:.3f} m, closing {clr.robot_closing[k]:.3g} + "
                          f"{clr.human_closing[k]:.3g} m/s"
                          + accelerating(clr.human_closing[k], clr.human_accel[k],
                                         stop.human_speed_cap))
            release = release and bool(gap.min() >= cp.release) and bool(
                clearance_barrier(clr, self.params).min() >= cp.release)
        return reason, release


def _brake_shortfall(barriers: Sequence, total: FieldRate, frozen: FieldRate,
                     lower: FieldRate, qdd: np.ndarray) -> float:
    """Largest shortfall of the field barriers under the brake's qdd (reporting only)."""
    rates = {"field": total.at(qdd), "robot_share": frozen.at(qdd), "lower_bound": lower.at(qdd)}
    worst = 0.0
    for row in barriers:
        if row.name in rates:
            worst = max(worst, row.bound - rates[row.name])
    return worst
