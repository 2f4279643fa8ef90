"""When the protective stop engages, and when it lets the robots move again.

Two modes. In ``move`` the QP's point is applied. The stop engages on the first tick
on which the shield cannot certify the next one:

- the QP (every hard row and every barrier row of shields.barriers) is infeasible,
  or no backend returns an accurate point;
- the field's approach test fails: with the human's present share H of dF/dt and the
  robots' share under the brake R_b, ``F - F_min - eps + (min(H, 0) + min(R_b, 0)) T``
  < 0 for the time T the stop needs (stop time + reaction time): the human, keeping
  its approach, would push F below F_min before the robots are at rest;
- a capsule pair's approach test fails: ``c - c_min - v_r T_s / 2 - v_h T < 0`` with
  v_r, v_h the robot's and the bone's closing speeds (speed-and-separation in the
  sense of ISO/TS 15066, with the human's measured speed).

In ``stop`` the brake of shields.brake is applied until the robots are at rest and, for
``StopParams.release_time``, the QP is feasible, both approach tests pass at rest, and
the margins hold with ``StopParams.release_margin`` (F and F-hat) and
``ClearanceParams.release`` (every capsule barrier) to spare. The gap between F-bar
and F-hat at rest (f_min per unit of segment length, 2.4 for 24 segments) is then the
reserve that the speed gate can take while the robots pick up speed: a restart never
takes F-bar below F_min (docs/SHIELD.md, C.3).

A stop engaged on the first uncertifiable tick after a certified one is *clean*: from
then on the robots brake as the oracle of DESIGN.md 5 does, so the shield marks its
ticks, until rest, ``unavoidable``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Mode = Literal["move", "stop"]


@dataclass(frozen=True)
class Checks:
    """What the filter found on one tick.

    Attributes:
        qp_ok: the QP was solved and its point verified (every row holds).
        solver_failed: no backend returned an accurate point (the QP may be feasible).
        infeasible: why the QP has no point, if it has none (row names or a solver
            message); None when qp_ok.
        approach: why an approach test failed, or None.
        at_rest: every joint speed at most StopParams.rest_speed.
        release_ok: the release margins hold (see the module docstring).
    """

    qp_ok: bool
    solver_failed: bool
    infeasible: str | None
    approach: str | None
    at_rest: bool
    release_ok: bool


@dataclass(frozen=True)
class Decision:
    """The supervisor's answer for one tick.

    Attributes:
        apply_qp: apply the QP's point (else the protective stop).
        status: "optimal" (QP point), "stopped" (the stop holds, nothing is violated
            now), "relaxed" (the stop, because the QP is infeasible), "fallback" (the
            stop, because no backend solved the QP).
        reason: why the stop engaged or holds; None with the QP's point.
        unavoidable: a tick of a clean stop before rest.
        onset: the first tick of a clean stop.
    """

    apply_qp: bool
    status: str
    reason: str | None
    unavoidable: bool
    onset: bool = False


class Supervisor:
    """The two-mode machine of the module docstring (one per shielded env)."""

    def __init__(self, release_time: float) -> None:
        self.release_time = float(release_time)
        self.reset()

    def reset(self) -> None:
        """Back to ``move``, as at the start of an episode."""
        self.mode: Mode = "move"
        self._certified = True   # the previous tick applied a QP point
        self._clean = False
        self._release_clock = 0.0
        self._reason: str | None = None

    def step(self, checks: Checks, dt: float) -> Decision:
        return self.decide(checks.qp_ok, checks.solver_failed, checks.infeasible,
                           checks.approach, checks.at_rest, checks.release_ok, dt)

    def decide(self, qp_ok: bool, solver_failed: bool, infeasible: str | None,
               approach: str | None, at_rest: bool, release_ok: bool,
               dt: float) -> Decision:
        """:meth:`step` on the fields of :class:`Checks` as plain arguments."""
        if solver_failed:
            danger = f"solver: {infeasible}"
        elif not qp_ok:
            danger = f"infeasible: {infeasible}"
        else:
            danger = approach
        if self.mode == "move":
            if danger is None:
                self._certified = True
                return _APPLY_QP
            self.mode = "stop"
            self._clean = self._certified and not solver_failed
            onset = self._clean
            self._release_clock = 0.0
            self._reason = danger
        else:
            onset = False
            ready = danger is None and at_rest and release_ok
            self._release_clock = self._release_clock + dt if ready else 0.0
            if ready and self._release_clock >= self.release_time - 1e-12:
                self.mode = "move"
                self._certified = True
                self._clean = False
                return _APPLY_QP
            if danger is not None:
                self._reason = danger
        self._certified = False
        if at_rest:
            self._clean = False  # the brake has done its work: nothing left to excuse
        if solver_failed:
            status = "fallback"
        elif infeasible is not None:
            status = "relaxed"
        else:
            status = "stopped"
        reason = danger if danger is not None else f"holding since: {self._reason}"
        return Decision(False, status, reason, self._clean, onset and self._clean)


#: The decision to apply the QP's point (immutable: one instance serves every tick).
_APPLY_QP = Decision(True, "optimal", None, False)
