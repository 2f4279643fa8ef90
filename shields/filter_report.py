"""What the safety filter returns for one tick: the report and the result."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from shields.dict_init import dict_init
from shields.qp import ShieldQP
from shields.state import ControlCommand

STATUSES: tuple[str, ...] = ("optimal", "stopped", "relaxed", "fallback")


@dict_init  # built every control tick (shields.dict_init)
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
