"""Parameters of the shield: CBF gains, the clearance barrier, the protective stop.

Frozen dataclasses; defaults are the paper's where it gives them (delta1 = delta2 = 1,
and the field's own parameters live with the env), the others are chosen from
measurements written down beside each one and in docs/SHIELD.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal

from shields.errors import ShieldConfigError

TorqueRows = Literal["exact", "paper"]
TORQUE_MODES: tuple[str, ...] = ("exact", "paper")
#: Held-step limit on lambda*dt for the position ECBF (33): for the cascade
#: h1 = e' + lambda e with qdd held over dt, h1 stays >= 0 iff
#: 1 - lambda dt - (lambda dt)^2 >= 0, i.e. lambda dt <= (sqrt(5) - 1) / 2.
POSITION_STEP_LIMIT = (math.sqrt(5.0) - 1.0) / 2.0
#: Backends tried, in this order, after the configured one fails or returns an
#: inaccurate point (those installed).
FALLBACK_SOLVERS: tuple[str, ...] = ("daqp", "piqp", "clarabel", "proxqp")


def _available_solvers() -> list[str]:
    import qpsolvers  # local import: qpsolvers probes its backends on import

    return list(qpsolvers.available_solvers)


def _check_numbers(obj: object, names: tuple[str, ...], *, positive: bool = True) -> None:
    """ShieldConfigError unless every named attribute is a finite number (> 0, or >= 0)."""
    cls = type(obj).__name__
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ShieldConfigError(f"{cls}.{name} must be a number, got {value!r}")
        if not math.isfinite(value) or value < 0.0 or (positive and value == 0.0):
            sign = "> 0" if positive else ">= 0"
            raise ShieldConfigError(f"{cls}.{name} must be finite and {sign}, got {value}")


@dataclass(frozen=True)
class ClearanceParams:
    """The clearance barrier between link and bone capsules (shields.clearance).

    The robots may approach the person only as fast as they can still stop short of
    ``minimum``: the barrier ``h_c = c - minimum - v^2 / (2 decel)``, v the robots'
    closing speed, is kept by an exponential CBF at rate ``gamma`` on their own
    motion, and the protective stop takes over when the human's closing speed would
    close the rest before the robots stop (shields.supervisor).

    Attributes:
        minimum: clearance the robots never close below, m.
        decel: closing deceleration the barrier assumes, m/s^2. Below the bases'
            0.51 m/s^2 at full torque (500 N on 971 kg), the slowest joints.
        gamma: ECBF rate of the barrier, 1/s.
        horizon: pairs with a clearance above this get no row, m (a row with
            c > horizon cannot bind at closing speeds the bases reach, 1 m/s).
        max_rows: at most this many pairs (the lowest barriers) become rows.
        release: extra clearance a held stop needs before the robots restart, m.
    """

    minimum: float = 0.05
    decel: float = 0.4
    gamma: float = 2.0
    horizon: float = 2.0
    max_rows: int = 12
    release: float = 0.05

    def __post_init__(self) -> None:
        _check_numbers(self, ("decel", "gamma", "horizon"))
        _check_numbers(self, ("minimum", "release"), positive=False)
        if isinstance(self.max_rows, bool) or not isinstance(self.max_rows, int) \
                or self.max_rows < 1:
            raise ShieldConfigError(f"ClearanceParams.max_rows must be an int >= 1, "
                                    f"got {self.max_rows!r}")


@dataclass(frozen=True)
class StopParams:
    """When the protective stop engages and when it lets the robots go again.

    Attributes:
        reaction_time: added to the predicted stop time when the supervisor asks
            whether the human's present approach leaves time to stop, s.
        rest_speed: every joint speed at most this counts as at rest (m/s, rad/s);
            below the env's "stopped" (0.01) by a factor of 10.
        release_margin: F-bar - F-bar_min (and F-hat - F-bar_min) a held stop needs,
            beyond the sampling margin, before the robots restart.
        release_time: the release conditions must hold this long, s.
        human_speed_cap: the clearance approach test carries the human's measured
            acceleration towards a robot forward until its closing speed reaches this
            (or its present one, if faster), m/s: ISO 13855's walking speed. A person
            who breaks into a run beside moving robots is seen from the first ticks of
            the start, not only once the speed shows. 0: the present speed only.
    """

    reaction_time: float = 0.05
    rest_speed: float = 1e-3
    release_margin: float = 0.5
    release_time: float = 0.5
    human_speed_cap: float = 1.6

    def __post_init__(self) -> None:
        _check_numbers(self, ("reaction_time", "rest_speed", "release_margin", "release_time",
                              "human_speed_cap"), positive=False)


@dataclass(frozen=True)
class CBFParams:
    """Gains of the shield QP (eqs. 30-36) and of the added barriers (docs/SHIELD.md).

    The CBF gains, which the paper does not print, are chosen so that one control
    period with qdd held cannot cross a bound (:meth:`check_period`):

    - ``gamma_c = 10`` 1/s, ``gamma_v = 10`` 1/s: the upper side of (32) and the rows
      (34) are exact for a held step iff gamma * dt <= 1. The lower side of (32) is
      the sampled form ``c_ddot >= -c_dot / dt`` (c_dot exactly 0 at the next tick at
      the latest), so the QP can stop the plan in one tick where torques allow.
    - ``k0 = 25``, ``k1 = 10``: (33) critically damped, double root lambda = 5 1/s.
    - ``gamma_F = 0.5`` 1/s for the three field rows: the robots start braking while
      the human is ~2 s of its present approach away, about the bases' stopping time
      from 1 m/s at 0.5 m/s^2.
    - ``field_accel_bound = 200`` /s^2: |d2F/dt2| seen over the scenario battery
      (184 with a human charging the load); the field rows keep
      F - F_min >= 0.5 * field_accel_bound * dt^2 at the ticks, the zero-order-hold
      error over one period (0.01 at 100 Hz).
    - ``max_control_period = 0.02`` s: the slowest control rate (50 Hz) the shield
      certifies: the held CLIK loop (k_p = 100, k_d = 20) keeps a spectral radius of
      0.71 there (unstable from 10 Hz on), the sampling margin is 0.04 (0.06 % of
      F-bar_min = 68) and the battery holds every limit (docs/SHIELD.md, D).
    - ``torque_margin = 0.02``: the torque rows use 98 % of tau_max, a reserve for the
      change of h(q, qd) during one held control period.

    Attributes:
        gamma_F: ECBF rate of the field rows (31), (31r), (31b), 1/s.
        gamma_c, gamma_v: ECBF rates of the scaling (32) and velocity (34) rows, 1/s.
        k0, k1: position ECBF gains (33), 1/s^2 and 1/s; real roots required.
        delta1, delta2: weights of delta_u and c_ddot in the objective (30).
        torque_rows: "exact" (tau_min <= M qdd + h <= tau_max) or "paper"
            (eq. 5 componentwise approximation as per-joint qdd bounds).
        torque_margin: fraction of tau_max held back in (35), in [0, 1).
        field_accel_bound: bound on |d2F/dt2| behind the sampling margin, 1/s^2.
        max_control_period: the longest control period accepted, s.
        solver: qpsolvers backend tried first; the installed FALLBACK_SOLVERS after it.
        residual_tol: accepted violation of a row, as a distance in the decision
            space (rows are normalised).
        active_tol: distance below which a row is reported active.
        clearance: the clearance barrier (:class:`ClearanceParams`).
        stop: the protective stop's supervisor (:class:`StopParams`).
    """

    gamma_F: float = 0.5
    gamma_c: float = 10.0
    k0: float = 25.0
    k1: float = 10.0
    gamma_v: float = 10.0
    delta1: float = 1.0
    delta2: float = 1.0
    torque_rows: TorqueRows = "exact"
    torque_margin: float = 0.02
    field_accel_bound: float = 200.0
    max_control_period: float = 0.02
    solver: str = "daqp"
    residual_tol: float = 1e-8
    active_tol: float = 1e-7
    clearance: ClearanceParams = field(default_factory=ClearanceParams)
    stop: StopParams = field(default_factory=StopParams)

    def __post_init__(self) -> None:
        _check_numbers(self, (
            "gamma_F", "gamma_c", "k0", "k1", "gamma_v", "delta1", "delta2",
            "field_accel_bound", "max_control_period", "residual_tol", "active_tol",
        ))
        if self.k1**2 < 4.0 * self.k0:
            # Complex roots: the cascade of first-order barriers behind (33) does not exist.
            raise ShieldConfigError(
                f"CBFParams needs real position roots, k1^2 >= 4 k0 (k0={self.k0}, k1={self.k1})"
            )
        if isinstance(self.torque_margin, bool) or not (
                isinstance(self.torque_margin, int | float) and 0.0 <= self.torque_margin < 1.0):
            raise ShieldConfigError(
                f"CBFParams.torque_margin must be in [0, 1), got {self.torque_margin!r}"
            )
        if self.torque_rows not in TORQUE_MODES:
            raise ShieldConfigError(
                f"CBFParams.torque_rows must be one of {TORQUE_MODES}, got {self.torque_rows!r}"
            )
        for name, kind in (("clearance", ClearanceParams), ("stop", StopParams)):
            if not isinstance(getattr(self, name), kind):
                raise ShieldConfigError(
                    f"CBFParams.{name} must be a {kind.__name__}, got {getattr(self, name)!r}"
                )
        available = _available_solvers()
        if self.solver not in available:
            raise ShieldConfigError(
                f"CBFParams.solver {self.solver!r} is not an installed qpsolvers backend; "
                f"available: {available}"
            )

    @property
    def solvers(self) -> tuple[str, ...]:
        """The configured backend, then the installed fallbacks, each once."""
        available = set(_available_solvers())
        chain = [self.solver] + [s for s in FALLBACK_SOLVERS if s in available]
        return tuple(dict.fromkeys(chain))

    @property
    def position_roots(self) -> tuple[float, float]:
        """Rates lambda_1 <= lambda_2 with s^2 + k1 s + k0 = (s + l1)(s + l2)."""
        disc = math.sqrt(self.k1**2 - 4.0 * self.k0)
        return (0.5 * (self.k1 - disc), 0.5 * (self.k1 + disc))

    def sampling_margin(self, dt: float) -> float:
        """Zero-order-hold margin on F - F_min: 0.5 * field_accel_bound * dt^2."""
        return 0.5 * self.field_accel_bound * dt * dt

    def check_period(self, dt: float) -> None:
        """Raise ShieldConfigError unless the shield certifies a control period dt.

        dt must not exceed ``max_control_period`` (see the class docstring); with qdd
        held over dt, (32) and (34) hold at the end of the step iff gamma dt <= 1 and
        (33) keeps its two-barrier cascade iff lambda_max dt <= POSITION_STEP_LIMIT.
        """
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0.0):
            raise ShieldConfigError(f"control period dt must be finite and > 0, got {dt}")
        if dt > self.max_control_period * (1.0 + 1e-9):
            raise ShieldConfigError(
                f"control period {dt:.4g} s ({1.0 / dt:.4g} Hz) is longer than the "
                f"{self.max_control_period:.4g} s ({1.0 / self.max_control_period:.4g} Hz) "
                "the shield certifies (CBFParams.max_control_period, docs/SHIELD.md): "
                "raise control_hz"
            )
        for name in ("gamma_F", "gamma_c", "gamma_v"):
            if getattr(self, name) * dt > 1.0:
                raise ShieldConfigError(
                    f"CBFParams.{name} * dt = {getattr(self, name) * dt:.3g} > 1: one held "
                    "step can cross the bound; lower the gain or the control period"
                )
        if self.position_roots[1] * dt > POSITION_STEP_LIMIT:
            raise ShieldConfigError(
                f"position ECBF root {self.position_roots[1]:.3g} 1/s times dt = {dt} exceeds "
                f"{POSITION_STEP_LIMIT:.3f}: lower k0, k1 or the control period"
            )


def overrides(params: CBFParams | None, **changes: object) -> CBFParams:
    """``params`` (default CBFParams()) with fields replaced; unknown names raise TypeError."""
    import dataclasses

    base = params if params is not None else CBFParams()
    known = {f.name for f in fields(CBFParams)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise TypeError(f"unknown CBFParams fields {unknown}; known: {sorted(known)}")
    return dataclasses.replace(base, **changes)
