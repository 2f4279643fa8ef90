"""The protective stop: joint-space braking within the torque limits (ISO 10218 stop 2).

The stop applies ``qdd = -lambda qdot`` to every joint of every robot with one common
rate lambda: each joint decelerates along its own velocity, all reach rest at the same
time, and the formation moves along its current tangent (the robots' relative poses
change only to second order). lambda is the largest value in ``[0, 1/dt]`` for which
the torque rows (35, exact form) hold:

    -tau_lim <= M(q) (-lambda qdot) + h(q, qdot) <= tau_lim,

so the stop brakes at the torque limits and, once ``lambda = 1/dt`` is admissible (slow
enough), it lands exactly on rest at the end of the tick and then holds still
(qdd = -qdot / dt, gravity compensated by the inner loop). No CLIK feedback and no
delta_u enter: the env applies qdd through ``delta_u = qdd - clik_a - clik_b c_ddot``.
The time scaling follows the robots: c_dot is set to the plan speed that best matches
the braked joint velocities, ``c_dot' = b . qdot' / |b|^2`` with b = clik_b the joint
direction of the plan per unit of c (qdot = b c_dot on the plan), clamped to
[0, c_dot]. The reference then stays where the robots are, so the CLIK terms ask for
no correction when the robots restart (a reference that ran on would ask for metres
per second squared of it, beyond the bases' torque). Where the plan does not move the
joints (b = 0, a rest) c_dot decays with lambda.

:func:`stop_time` predicts how long the stop takes from the current state: the time to
rest at the present deceleration, which is exact while the torque-limited base sets
lambda (constant deceleration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shields.state import ShieldState

try:  # the compiled brake of the shield tick (numba is a runtime dependency)
    from shields.tick_brake import _brake as _compiled_brake
    from shields.tick_brake import brake_stop_time as _compiled_stop_time
    from shields.tick_layout import N_SO, S_BRAKE_C_DDOT, S_LAM, S_STOP_TIME, S_VIOLATION
except ImportError:  # pragma: no cover - numba missing: the numpy reference
    _compiled_brake = _compiled_stop_time = None

#: Bisection steps for the least-violation rate when no rate meets the torque rows.
BRAKE_BISECTIONS = 60


@dataclass(frozen=True)
class Brake:
    """One tick of the protective stop.

    Attributes:
        rate: lambda in 1/s (qdd = -lambda qdot).
        qdd: the joint accelerations, (N, J).
        c_ddot: the time-scaling acceleration, -lambda c_dot.
        delta_u: what the env must add to its CLIK law to apply qdd, (N, J).
        stop_time: predicted time to rest, s (0 at rest).
        torque_violation: worst excess of a torque row (N m or N), 0 when all hold.
    """

    rate: float
    qdd: np.ndarray
    c_ddot: float
    delta_u: np.ndarray
    stop_time: float
    torque_violation: float


def _rate_interval(coef: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[float, float]:
    """The interval of lambda with lower <= coef * lambda <= upper (empty: lo > hi)."""
    moves = coef != 0.0
    fixed_ok = bool(np.all((lower[~moves] <= 0.0) & (upper[~moves] >= 0.0)))
    if not fixed_ok:
        return math.inf, -math.inf
    a, lo, hi = coef[moves], lower[moves], upper[moves]
    if a.size == 0:
        return -math.inf, math.inf
    ends_lo = np.where(a > 0.0, lo, hi) / a
    ends_hi = np.where(a > 0.0, hi, lo) / a
    return float(ends_lo.max()), float(ends_hi.min())


def _worst(coef: np.ndarray, lower: np.ndarray, upper: np.ndarray, lam: float) -> float:
    value = coef * lam
    return float(max(np.max(lower - value, initial=0.0), np.max(value - upper, initial=0.0)))


def brake_rate(qd: np.ndarray, mass_matrix: np.ndarray, bias: np.ndarray,
               tau_max: np.ndarray, torque_margin: float, dt: float) -> tuple[float, float]:
    """(lambda, torque_violation) of the protective stop (module docstring): the largest
    rate in [0, 1/dt] the torque rows allow, else the least-violation rate."""
    mqd = np.einsum("nij,nj->ni", mass_matrix, qd).ravel()      # torque per unit rate
    tau = np.tile((1.0 - torque_margin) * tau_max, qd.shape[0])
    h = bias.ravel()
    coef = -mqd
    lower, upper = -tau - h, tau - h
    lo, hi = _rate_interval(coef, lower, upper)
    lo, hi = max(lo, 0.0), min(hi, 1.0 / dt)
    if lo <= hi:
        return hi, 0.0
    # No admissible rate (h itself beyond the limits, e.g. large Coriolis terms):
    # the least-violation rate on [0, 1/dt], convex piecewise linear in lambda.
    left, right = 0.0, 1.0 / dt
    for _ in range(BRAKE_BISECTIONS):
        m1 = left + (right - left) / 3.0
        m2 = right - (right - left) / 3.0
        if _worst(coef, lower, upper, m1) <= _worst(coef, lower, upper, m2):
            right = m2
        else:
            left = m1
    lam = 0.5 * (left + right)
    return lam, _worst(coef, lower, upper, lam)


def brake_stop_time(qd: np.ndarray, mass_matrix: np.ndarray, bias: np.ndarray,
                    tau_max: np.ndarray, torque_margin: float, dt: float, *,
                    backend: str = "numba") -> float:
    """``protective_brake(state, torque_margin).stop_time`` from the dynamics alone.

    The SSM metric's stopping time on every tick. ``backend="numba"`` runs the shield
    tick's compiled brake (shields.tick_brake; the same rate to rounding), ``"numpy"``
    this module's reference.
    """
    if backend == "numba" and _compiled_stop_time is not None:
        return float(_compiled_stop_time(qd, mass_matrix, bias, tau_max,
                                         float(torque_margin), float(dt)))
    lam, _ = brake_rate(qd, mass_matrix, bias, tau_max, torque_margin, dt)
    return stop_time(qd, lam, dt)


def protective_brake(state: ShieldState, torque_margin: float, *,
                     backend: str = "numpy") -> Brake:
    """The protective stop's action at ``state`` (see the module docstring).

    ``backend="numba"`` runs the shield tick's compiled brake (shields.tick_brake: the
    same numbers to rounding); ``"numpy"``, the default, is the reference.
    """
    dt = state.dt
    qd = state.qd
    if backend == "numba" and _compiled_brake is not None:
        qdd, du, so = np.empty_like(qd), np.empty_like(qd), np.zeros(N_SO)
        _compiled_brake(np.ascontiguousarray(qd, dtype=float), state.mass_matrix,
                        state.bias, state.tau_max, state.clik_a, state.clik_b,
                        float(state.c_dot), float(dt), float(torque_margin), qdd, du, so)
        return Brake(rate=float(so[S_LAM]), qdd=qdd, c_ddot=float(so[S_BRAKE_C_DDOT]),
                     delta_u=du, stop_time=float(so[S_STOP_TIME]),
                     torque_violation=float(so[S_VIOLATION]))
    lam, violation = brake_rate(qd, state.mass_matrix, state.bias, state.tau_max,
                                torque_margin, dt)
    qdd = -lam * qd
    c_ddot = _following_c_ddot(state, qd + qdd * dt, lam)
    delta_u = qdd - state.clik_a - state.clik_b * c_ddot
    return Brake(rate=lam, qdd=qdd, c_ddot=c_ddot, delta_u=delta_u,
                 stop_time=stop_time(qd, lam, dt), torque_violation=violation)


def _following_c_ddot(state: ShieldState, qd_next: np.ndarray, lam: float) -> float:
    """c_ddot bringing c_dot to the plan speed of the next joint velocities (see above)."""
    b = state.clik_b.ravel()
    bb = float(b @ b)
    dt = state.dt
    if bb <= 1e-12:
        return -lam * state.c_dot
    target = float(b @ qd_next.ravel()) / bb
    target = min(max(target, 0.0), state.c_dot)
    return (target - state.c_dot) / dt


def stop_time(qd: np.ndarray, rate: float, dt: float, rest_speed: float = 0.0) -> float:
    """Time for the protective stop at ``rate`` to bring every joint to rest, s.

    At constant deceleration ``rate * |qdot|`` the joints stop after ``1 / rate``; a
    rate capped at ``1 / dt`` stops within the tick. Zero when already at rest.
    """
    if float(np.max(np.abs(qd), initial=0.0)) <= rest_speed:
        return 0.0
    if rate <= 0.0:
        return math.inf
    return max(1.0 / rate, dt)
