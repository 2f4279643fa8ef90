"""The Python side of the compiled shield tick (shields.tick_kernel, SafetyFilter's
"numba" backend): the parameters packed for it, its scratch per problem size, the QP
rebuilt from its arrays when it is asked for, and the approach tests' messages from its
numbers. The decisions stay in shields.filter and shields.supervisor.
"""

from __future__ import annotations

import math

import numpy as np

from shields import tick_kernel as _tick
from shields import tick_layout as _lay
from shields.barriers import BarrierRow
from shields.cbf import HardRows, _name_tables
from shields.clearance import accelerating
from shields.params import CBFParams
from shields.qp import DAQP_INF, ShieldQP
from shields.state import ShieldState


def pack_params(params: CBFParams, dt: float) -> np.ndarray:
    """The parameters as shields.tick_kernel reads them (its P_* indices)."""
    cp, sp = params.clearance, params.stop
    out = np.zeros(_lay.N_PRM)
    for index, value in (
            (_lay.P_GAMMA_F, params.gamma_F), (_lay.P_GAMMA_C, params.gamma_c),
            (_lay.P_K0, params.k0), (_lay.P_K1, params.k1),
            (_lay.P_GAMMA_V, params.gamma_v), (_lay.P_DELTA1, params.delta1),
            (_lay.P_DELTA2, params.delta2), (_lay.P_TORQUE_MARGIN, params.torque_margin),
            (_lay.P_EPS, params.sampling_margin(dt)), (_lay.P_C_MIN, cp.minimum),
            (_lay.P_C_DECEL, cp.decel), (_lay.P_C_GAMMA, cp.gamma),
            (_lay.P_C_HORIZON, cp.horizon), (_lay.P_C_MAX_ROWS, cp.max_rows),
            (_lay.P_C_RELEASE, cp.release), (_lay.P_REACTION, sp.reaction_time),
            (_lay.P_REST, sp.rest_speed), (_lay.P_RELEASE_MARGIN, sp.release_margin),
            (_lay.P_EXACT, params.torque_rows == "exact"),
            (_lay.P_HUMAN_CAP, sp.human_speed_cap)):
        out[index] = value
    return out


def paper_torque_bounds(state: ShieldState, params: CBFParams) -> tuple[np.ndarray, ...]:
    """The qdd bounds of eq. (5) (torque_rows="paper"), as shields.cbf.kinematic_bounds."""
    tau = (1.0 - params.torque_margin) * state.tau_max
    rhs = np.stack([tau - state.bias, -tau - state.bias], axis=-1)
    acc = np.linalg.solve(state.mass_matrix, rhs)
    return acc.min(axis=-1), acc.max(axis=-1)


class TickWork:
    """The compiled tick's scratch for one problem size, and its views into it.

    A copy (pickle, deepcopy) is a fresh allocation: copied views would no longer share
    the scratch that the kernel writes, and no tick reads what an earlier one left.
    """

    def __init__(self, n: int, n_j: int, n_l: int, n_b: int, params: CBFParams) -> None:
        self._args = (n, n_j, n_l, n_b, params)
        exact = params.torque_rows == "exact"
        self.n, self.n_j, self.torque = n, n_j, exact
        self.wsf, self.wsi, self.sizes = _lay.workspace(n, n_j, n_l, n_b,
                                                         params.clearance.max_rows, exact)
        (self.basis, self.g, self.fs, self.qvec, self.x0, self.pair_f, self.brake_qdd,
         self.brake_du, self.so, self.pair_i, self.io) = _lay.views(
            self.wsf, self.wsi, n, n_j, n_j - 6, n_l, n_b)
        self.n_x = 1 + n * (n_j - 6)
        self.m = 1 + n * n_j * (3 if exact else 2)
        self.zeros = np.zeros((n, n_j))
        self.no_radius = np.zeros(0)
        self.no_bones = np.zeros((0, 2), dtype=np.int64)
        self.out = np.empty(3)
        self.name_tables = _name_tables(n, n_j, exact)  # the hard rows' names, per side
        self._names: dict[tuple[int, int, int], str] = {}

    def __reduce__(self) -> tuple:
        return (TickWork, self._args)

    def barrier_names(self, ids: np.ndarray, n_bar: int) -> list[str]:
        """The barrier rows' names (shields.barriers): the field rows, then clearance[..]."""
        names = list(_FIELD_ROWS)
        for i, seg, bone in ids[3:n_bar].tolist():
            names.append(self._clearance_name(i, seg, bone))
        return names

    def barrier_name(self, ids: np.ndarray, b: int) -> str:
        """The name of barrier row ``b`` alone (barrier_names()[b])."""
        if b < len(_FIELD_ROWS):
            return _FIELD_ROWS[b]
        return self._clearance_name(*ids[b].tolist())

    def _clearance_name(self, i: int, seg: int, bone: int) -> str:
        name = self._names.get((i, seg, bone))
        if name is None:
            name = self._names[(i, seg, bone)] = f"clearance[robot_{i}.seg{seg}|bone{bone}]"
        return name


_FIELD_ROWS = ("field", "robot_share", "lower_bound")


class CompiledQP:
    """The ShieldQP of a compiled tick, built from its arrays when it is asked for.

    The barrier rows' kinds (``flags``: 1.0 kept, 2.0 blocked, 0.0 neither), their
    names (``names``) and the blocked rows (``blocked``) are read on first use: a
    stopped tick that needs no QP reads none of them.
    """

    __slots__ = ("work", "P", "q", "Cb", "barb", "srcb", "n_rows", "n_bar", "_flags",
                 "c_bounds", "_blocked", "_names", "_qp")

    def __init__(self, work: TickWork, P: np.ndarray, q: np.ndarray, Cb: np.ndarray,
                 barb: np.ndarray, srcb: np.ndarray, n_rows: int, n_bar: int,
                 c_bounds: tuple[float, float]) -> None:
        self.work, self.P, self.q, self.Cb, self.barb, self.srcb = work, P, q, Cb, barb, srcb
        self.n_rows, self.n_bar, self.c_bounds = n_rows, n_bar, c_bounds
        self._flags = self._names = self._qp = self._blocked = None

    @property
    def blocked(self) -> tuple[str, ...]:
        """The names of the blocked barrier rows (input-independent and violated)."""
        if self._blocked is None:
            blocked = ()
            if self.n_rows < self.work.m + self.n_bar:  # (every row kept: none blocked)
                flags = self.flags
                if 2.0 in flags:
                    names = self.names
                    blocked = tuple(names[b] for b in range(self.n_bar) if flags[b] == 2.0)
            self._blocked = blocked
        return self._blocked

    @property
    def flags(self) -> list[float]:
        """Each barrier row's kind: 1.0 kept, 2.0 blocked, 0.0 neither."""
        if self._flags is None:
            self._flags = self.barb[: self.n_bar, self.work.n_x + 4].tolist()
        return self._flags

    @property
    def names(self) -> list[str]:
        """The barrier rows' names (TickWork.barrier_names)."""
        if self._names is None:
            self._names = self.work.barrier_names(
                self.srcb[2 * self.work.m:].reshape(-1, 3), self.n_bar)
        return self._names

    def compact(self, copy: bool = True) -> tuple[np.ndarray, ...]:
        """(P, q, C, lower, upper) for DaqpSolve.solve_compact; ``copy=False`` gives
        lower and upper as views into the kernel's rows (solve_compact reads them into
        arrays of its own)."""
        n_x, rows = self.work.n_x, self.Cb[: self.n_rows]
        lower, upper = rows[:, n_x], rows[:, n_x + 1]
        if copy:
            lower, upper = lower.copy(), upper.copy()
        return self.P, self.q, np.ascontiguousarray(rows[:, :n_x]), lower, upper

    def daqp_compact(self) -> tuple[np.ndarray, ...]:
        """(P, q, C, lower, upper) for DaqpSolve.solve_clipped: the arrays solve_compact
        makes of compact()'s, in one compiled pass."""
        n_rows, n_x = self.n_rows, self.work.n_x
        C, lower, upper = np.empty((n_rows, n_x)), np.empty(n_rows), np.empty(n_rows)
        _tick.daqp_rows(self.Cb, n_rows, DAQP_INF, C, lower, upper)
        return self.P, self.q, C, lower, upper

    def residual(self, x: object) -> float:
        """shields.qp.residual of x (inf when it is not a finite vector of the QP's size)."""
        try:
            x = np.asarray(x, dtype=float)
        except (TypeError, ValueError):
            return math.inf
        if x.shape != (self.work.n_x,):
            return math.inf
        return _tick.residual(self.Cb, self.n_rows, x)

    def _row_names(self) -> tuple[np.ndarray, np.ndarray]:
        work, m = self.work, self.work.m
        lo_table, hi_table = _name_tables(work.n, work.n_j, work.torque)
        cols = np.arange(m)
        return lo_table[self.srcb[:m], cols], hi_table[self.srcb[m: 2 * m], cols]

    def active_names(self, flags: np.ndarray) -> tuple[str, ...]:
        """active_rows from apply_point's flags: the upper sides, then the lower sides."""
        rows = flags.nonzero()[0].tolist()
        if not rows:
            return ()
        work, m, src = self.work, self.work.m, self.srcb
        lo_table, hi_table = work.name_tables
        if rows[-1] < m:  # only hard rows: no barrier name needed
            kept = ()
        else:  # the kept barrier rows' indices; only the active ones are named
            kinds = self.flags  # (a property: read once, not per row)
            kept = [b for b in range(self.n_bar) if kinds[b] == 1.0]
            ids = src[2 * m:].reshape(-1, 3)
        up, lo = [], []
        for k in rows:
            side = flags.item(k)
            name = None if k < m else work.barrier_name(ids, kept[k - m])
            if side & 1:
                up.append(hi_table[src.item(m + k), k] if k < m else name)
            if side & 2:
                lo.append(lo_table[src.item(k), k] if k < m else name)
        return (*up, *lo)

    def __call__(self) -> ShieldQP:
        if self._qp is None:
            m, n_x = self.work.m, self.work.n_x
            lo_names, up_names = self._row_names()
            rows = HardRows(A=self.Cb[:m, :n_x].copy(), lower=self.Cb[:m, n_x + 2].copy(),
                            upper=self.Cb[:m, n_x + 3].copy(), lower_names=lo_names,
                            upper_names=up_names, c_bounds=self.c_bounds)
            bar, names, flags = self.barb, self.names, self.flags
            barriers = tuple(BarrierRow(names[b], bar[b, :n_x].copy(), float(bar[b, n_x]),
                                        float(bar[b, n_x + 1]), float(bar[b, n_x + 2]))
                             for b in range(self.n_bar))
            kept = np.array([names[b] for b in range(self.n_bar) if flags[b] == 1.0],
                            dtype=object)
            P, q, C, lower, upper = self.compact()
            self._qp = ShieldQP(P=P, q=q, C=C, lower=lower, upper=upper,
                                lower_names=np.concatenate((lo_names, kept)),
                                upper_names=np.concatenate((up_names, kept)), rows=rows,
                                barriers=barriers, blocked=self.blocked)
        return self._qp


def approach(so: list[float], io: list[int], params: CBFParams) -> tuple[str | None, bool]:
    """SafetyFilter._approach from the kernel's numbers: (the reason the field or a
    clearance approach gives to stop, or None; whether they allow a release), with the
    same tests and messages."""
    stop = params.stop
    margin, predicted = so[_lay.S_MARGIN], so[_lay.S_PREDICTED]
    reason = None
    if predicted < 0.0:
        reason = (f"field approach: F - F_min - eps = {margin:.3g}, human share "
                  f"{so[_lay.S_HUMAN]:.3g}/s, robots' share braking "
                  f"{so[_lay.S_ROBOTS]:.3g}/s over {so[_lay.S_HORIZON]:.3g} s")
    release = (margin >= stop.release_margin and predicted >= stop.release_margin
               and so[_lay.S_LOWER_MARGIN] >= stop.release_margin)
    if io[_lay.I_N_PAIRS]:
        cp = params.clearance
        if so[_lay.S_GAP_K] < 0.0 and reason is None:
            reason = (f"clearance approach: robot_{io[_lay.I_K_ROBOT]}.seg"
                      f"{io[_lay.I_K_SEG]}|bone{io[_lay.I_K_BONE]} clearance "
                      f"{so[_lay.S_CLR_K]:.3f} m, closing {so[_lay.S_RC_K]:.3g} + "
                      f"{so[_lay.S_HC_K]:.3g} m/s"
                      + accelerating(so[_lay.S_HC_K], so[_lay.S_HA_K],
                                     params.stop.human_speed_cap))
        release = release and so[_lay.S_GAP_MIN] >= cp.release and \
            so[_lay.S_BARRIER_MIN] >= cp.release
    return reason, release
