"""The human: a 15-point skeleton (hri_envs.skeleton) walking, scripted or velocity-driven.

Both humans reduce their motion to the same inputs: the pelvis planar position with its first three
time derivatives, the heading with two derivatives, and the distance walked, which
:func:`hri_envs.skeleton._pose` turns into the 15 points with exact velocities and
accelerations. :class:`ScriptedHuman` walks a timed waypoint schedule with rest-to-rest
min-jerk moves; :class:`VelocityHuman` follows velocity commands (a learned human's actions).
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np
from numpy.typing import ArrayLike

from hri_envs.errors import ConfigurationError
from hri_envs.skeleton import (
    BONES,
    N_POINTS,
    POINT_NAMES,
    HumanBody,
    HumanState,
    _Jet,
    _kernel_body,
    _pose,
)

try:  # the scripted walk compiled (numba is a runtime dependency)
    from hri_envs.human_kernel import POWERS as _POWERS
    from hri_envs.human_kernel import scripted_state as _state_kernel
except ImportError:  # pragma: no cover - numba missing: plain floats and the pose kernel
    _state_kernel = _POWERS = None

__all__ = [
    "BONES",
    "MAX_WALKING_SPEED",
    "MIN_JERK_PEAK_FACTOR",
    "N_POINTS",
    "POINT_NAMES",
    "HumanBody",
    "HumanState",
    "ScriptedHuman",
    "VelocityHuman",
    "paper_schedule",
]

MAX_WALKING_SPEED = 1.6
"""m/s, the ISO 13855 walking-speed bound used as the default speed limit."""
MIN_JERK_PEAK_FACTOR = 1.875
"""Peak speed of a rest-to-rest min-jerk move is this times distance / duration."""
TURN_DURATION = 1.0
"""s, longest time a scripted human takes to turn towards a new walking direction."""
HEADING_NATURAL_FREQUENCY = 4.0
"""rad/s, critically damped heading response of VelocityHuman (a 180 deg turn in ~1.2 s)."""
DEFAULT_MAX_ACCEL = 2.5
"""m/s^2, planar acceleration bound of VelocityHuman (brisk human start/stop)."""
DEFAULT_TIME_CONSTANT = 0.25
"""s, each of the two lags of VelocityHuman's velocity response (about 1 s to walking speed)."""
MAX_SUBSTEP = 0.005
"""s, longest RK4 substep of VelocityHuman.step."""
MIN_SEGMENT_DURATION = 0.1
"""s, shortest segment ScriptedHuman.jittered creates when it has to restore the time order."""
_SPEED_RTOL = 1e-9  # admit round-off on schedules built exactly at the speed bound
_MIN_LENGTH = 1e-9  # m, shorter segments are waits
_MIN_COMMAND = 1e-6  # m/s, slower commands keep the current heading target


def _min_jerk(tau: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rest-to-rest quintic s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and its 3 derivatives."""
    t = np.asarray(tau, dtype=float)
    return (
        t**3 * (10.0 + t * (-15.0 + 6.0 * t)),
        30.0 * t**2 * (1.0 - t) ** 2,
        60.0 * t * (1.0 - t) * (1.0 - 2.0 * t),
        60.0 + t * (-360.0 + 360.0 * t),
    )


def _min_jerk_scalar(t: float) -> tuple[float, float, float, float]:
    """_min_jerk of one float, in plain floats (numpy's scalar calls cost ~1 us each)."""
    return (
        t**3 * (10.0 + t * (-15.0 + 6.0 * t)),
        30.0 * t**2 * (1.0 - t) ** 2,
        60.0 * t * (1.0 - t) * (1.0 - 2.0 * t),
        60.0 + t * (-360.0 + 360.0 * t),
    )


def _wrap(angle: ArrayLike) -> np.ndarray:
    """Angle in [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def _as_xy(value: ArrayLike, name: str) -> np.ndarray:
    try:
        xy = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a finite (x, y) pair, got {value!r}") from exc
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise ConfigurationError(f"{name} must be a finite (x, y) pair, got {value!r}")
    return xy


def _positive(value: float, name: str) -> float:
    if not (isinstance(value, int | float | np.number) and np.isfinite(value) and value > 0):
        raise ConfigurationError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _validate_schedule(schedule: ArrayLike, max_speed: float) -> np.ndarray:
    """The schedule as a (K, 3) array, or ConfigurationError naming the offending waypoint."""
    try:
        wp = np.array(schedule, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"schedule must be a sequence of (t, x, y): {exc}") from exc
    if wp.size == 0:
        raise ConfigurationError("schedule is empty: give at least one (t, x, y) waypoint")
    if wp.ndim != 2 or wp.shape[1] != 3:
        raise ConfigurationError(f"schedule must have shape (K, 3) of (t, x, y), got {wp.shape}")
    bad = np.flatnonzero(~np.isfinite(wp).all(axis=1))
    if bad.size:
        k = bad[0]
        raise ConfigurationError(f"schedule waypoint {k} {tuple(wp[k].tolist())} is not finite")
    dur = np.diff(wp[:, 0])
    bad = np.flatnonzero(dur <= 0)
    if bad.size:
        k = bad[0] + 1
        raise ConfigurationError(
            f"schedule waypoint {k} (t={wp[k, 0]}) is not later than waypoint {k - 1} "
            f"(t={wp[k - 1, 0]}): times must be strictly increasing"
        )
    length = np.hypot(*np.diff(wp[:, 1:], axis=0).T)
    peak = MIN_JERK_PEAK_FACTOR * length / dur
    bad = np.flatnonzero(peak > max_speed * (1.0 + _SPEED_RTOL))
    if bad.size:
        k = bad[0] + 1
        t_ok = wp[k - 1, 0] + MIN_JERK_PEAK_FACTOR * length[k - 1] / max_speed
        raise ConfigurationError(
            f"schedule waypoint {k} (t={wp[k, 0]}, x={wp[k, 1]}, y={wp[k, 2]}) is too fast: "
            f"{length[k - 1]:.3f} m in {dur[k - 1]:.3f} s from waypoint {k - 1} needs a peak speed "
            f"of {peak[k - 1]:.3f} m/s (min-jerk, {MIN_JERK_PEAK_FACTOR} * distance / duration) "
            f"> max_speed {max_speed} m/s; arrive at t >= {t_ok:.3f} s"
        )
    return wp


class ScriptedHuman:
    """A human walking a timed waypoint schedule ``[(t, x, y), ...]`` (s, m).

    Each segment is a straight rest-to-rest min-jerk move, so the pelvis is at every waypoint
    exactly on time and its motion is C2; a waypoint equal to the previous one is a wait. Before
    the first and after the last waypoint the human stands still. The body faces the walking
    direction; it turns with a quintic profile lasting up to ``TURN_DURATION``: in place at the
    end of a preceding wait (finishing while it starts walking if the wait is short), or across
    the stop between two moves. A turn never takes more than half of a move.
    """

    def __init__(
        self,
        schedule: ArrayLike,
        body: HumanBody = HumanBody(),
        max_speed: float = MAX_WALKING_SPEED,
    ) -> None:
        self.body = body
        self.max_speed = _positive(max_speed, "max_speed")
        wp = _validate_schedule(schedule, self.max_speed)
        wp.flags.writeable = False
        self.schedule = wp
        if len(wp) == 1:  # one waypoint: stand there; pad with a wait so the segment math works
            wp = np.vstack([wp, wp + [1.0, 0.0, 0.0]])
        self._t, self._xy = wp[:, 0], wp[:, 1:]
        self._delta = np.diff(self._xy, axis=0)
        self._dur = np.diff(self._t)
        self._length = np.hypot(*self._delta.T)
        self._walked = np.concatenate([[0.0], np.cumsum(self._length)])
        self._plan_turns()

    def _plan_turns(self) -> None:
        moving = self._length > _MIN_LENGTH
        direction = np.arctan2(self._delta[:, 1], self._delta[:, 0])
        idx = np.flatnonzero(moving)
        self._heading0 = float(direction[idx[0]]) if idx.size else 0.0
        start, width, delta = [], [], []
        current = self._heading0
        for k in idx[1:]:
            turn = float(_wrap(direction[k] - current))
            current += turn
            if turn == 0.0:
                continue
            if moving[k - 1]:  # straddle the stop between two moves
                before = min(0.5 * TURN_DURATION, 0.5 * self._dur[k - 1])
                after = min(0.5 * TURN_DURATION, 0.5 * self._dur[k])
            else:  # turn in place at the end of the wait, finish while starting if it is short
                before = min(TURN_DURATION, self._dur[k - 1])
                after = min(TURN_DURATION - before, 0.5 * self._dur[k])
            start.append(self._t[k] - before)
            w = before + after
            width.append(w)
            delta.append(turn)
        self._turn_start, self._turn_width = np.array(start), np.array(width)
        self._turn_delta = np.array(delta)
        # the same tables as floats, for state(t) at one instant
        self._scalar = (self._t.tolist(), self._xy.tolist(), self._delta.tolist(),
                        self._dur.tolist(), self._walked.tolist(), self._length.tolist(),
                        list(zip(start, width, delta, strict=True)))
        self._kernel_tables = (*(np.ascontiguousarray(a, dtype=float) for a in (
            self._t, self._xy, self._delta, self._dur, self._walked, self._length,
            self._turn_start, self._turn_width, self._turn_delta)), float(self._heading0))

    @property
    def t_start(self) -> float:
        """Time of the first waypoint (s)."""
        return float(self._t[0])

    @property
    def t_end(self) -> float:
        """Time of the last waypoint (s)."""
        return float(self.schedule[-1, 0])

    @property
    def turns(self) -> np.ndarray:
        """Planned turns, one row ``(t_begin, t_end, heading change)`` (s, s, rad) each."""
        w, d = self._turn_width, self._turn_delta
        return np.column_stack([self._turn_start, self._turn_start + w, d]).reshape(-1, 3)

    def heading(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Heading (rad, unwrapped) and its first two time derivatives at time(s) t."""
        t = np.asarray(t, dtype=float)[..., None]
        x = np.clip((t - self._turn_start) / self._turn_width, 0.0, 1.0)
        s, s1, s2, _ = _min_jerk(x)
        return (
            self._heading0 + s @ self._turn_delta,
            (s1 / self._turn_width) @ self._turn_delta,
            (s2 / self._turn_width**2) @ self._turn_delta,
        )

    def state(self, t: float) -> HumanState:
        """The skeleton at time t (s), in one compiled call (hri_envs.human_kernel, the
        very numbers of :meth:`_state_floats`); :meth:`states` is the reference."""
        t = float(t)
        if not math.isfinite(t):
            raise ConfigurationError(f"time must be finite, got {t}")
        if _state_kernel is None:
            return self._state_floats(t)
        *out, heading = _state_kernel(t, *self._kernel_tables, *_kernel_body(self.body),
                                      _POWERS)
        for a in out:
            a.flags.writeable = False
        return HumanState(*out, float(heading))

    def _state_floats(self, t: float) -> HumanState:
        """state(t) computed in plain floats and posed by the compiled skeleton kernel
        (hri_envs.skeleton)."""
        times, xys, deltas, durs, walked, lengths, turns = self._scalar
        k = min(max(bisect_right(times, t) - 1, 0), len(durs) - 1)
        T = durs[k]
        tau = min(max((t - times[k]) / T, 0.0), 1.0)
        s, s1, s2, s3 = _min_jerk_scalar(tau)
        (x0, y0), (dx, dy) = xys[k], deltas[k]
        v, a, j = s1 / T, s2 / T**2, s3 / T**3
        xy, vel = np.array([x0 + dx * s, y0 + dy * s]), np.array([dx * v, dy * v])
        acc, jerk = np.array([dx * a, dy * a]), np.array([dx * j, dy * j])
        psi = [self._heading0, 0.0, 0.0]
        for start, width, delta in turns:
            h, h1, h2, _ = _min_jerk_scalar(min(max((t - start) / width, 0.0), 1.0))
            psi[0] += h * delta
            psi[1] += h1 / width * delta
            psi[2] += h2 / width**2 * delta
        return _pose(self.body, xy, vel, acc, jerk, _Jet(*psi), walked[k] + lengths[k] * s)

    def states(self, t: ArrayLike) -> HumanState:
        """The skeleton at an array of times (s): every HumanState field gains t's shape in front
        (e.g. positions (T, 15, 3)); vectorised, for analysis and plots."""
        t = np.asarray(t, dtype=float)
        if not np.isfinite(t).all():
            raise ConfigurationError(f"time must be finite, got {t[~np.isfinite(t)].flat[0]}")
        k = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._dur) - 1)
        T = self._dur[k]
        # tau = 0 before the start, 1 after the end: at rest (the jerk then meets zero velocity)
        tau = np.clip((t - self._t[k]) / T, 0.0, 1.0)
        s, s1, s2, s3 = _min_jerk(tau)
        d = self._delta[k]
        xy = self._xy[k] + d * s[..., None]
        vel, acc = d * (s1 / T)[..., None], d * (s2 / T**2)[..., None]
        jerk = d * (s3 / T**3)[..., None]
        walked = self._walked[k] + self._length[k] * s
        return _pose(self.body, xy, vel, acc, jerk, _Jet(*self.heading(t)), walked)

    def jittered(
        self, rng: np.random.Generator, time_jitter: float, pos_jitter: float
    ) -> ScriptedHuman:
        """A perturbed copy: times shifted uniformly in +-time_jitter (s), places shifted
        uniformly in +-pos_jitter (m) per axis, one offset per place so a wait stays a wait.
        Waypoints that become too early are delayed (forward sweep) to keep the time order
        (segments >= MIN_SEGMENT_DURATION) and the speed bound."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        for value, name in ((time_jitter, "time_jitter"), (pos_jitter, "pos_jitter")):
            if not (np.isfinite(value) and value >= 0):
                raise ConfigurationError(f"{name} must be finite and >= 0, got {value}")
        place = np.concatenate([[0], np.cumsum(self._length > _MIN_LENGTH)])
        xy = self._xy + rng.uniform(-pos_jitter, pos_jitter, size=(place[-1] + 1, 2))[place]
        t = self._t + rng.uniform(-time_jitter, time_jitter, size=len(self._t))
        length = np.hypot(*np.diff(xy, axis=0).T)
        shortest = np.maximum(MIN_JERK_PEAK_FACTOR * length / self.max_speed, MIN_SEGMENT_DURATION)
        for k in range(1, len(t)):  # per waypoint, not per tick
            t[k] = max(t[k], t[k - 1] + shortest[k - 1])
        return ScriptedHuman(np.column_stack([t, xy]), body=self.body, max_speed=self.max_speed)


def paper_schedule(
    start_xy: ArrayLike,
    bs1_xy: ArrayLike,
    bs2_xy: ArrayLike,
    t_arrive_bs1: float = 14.0,
    t_leave_bs1: float = 48.5,
    t_arrive_bs2: float = 54.0,
    t_start: float = 2.0,
) -> list[tuple[float, float, float]]:
    """The paper's Sec. VI schedule: stand at ``start_xy`` until ``t_start``, walk to BS1 arriving
    at ``t_arrive_bs1``, wait until ``t_leave_bs1``, cross to BS2 arriving at ``t_arrive_bs2``.
    With the default times BS1-BS2 must be <= 4.69 m apart to respect 1.6 m/s."""
    p0, p1, p2 = (
        _as_xy(p, n) for p, n in ((start_xy, "start_xy"), (bs1_xy, "bs1_xy"), (bs2_xy, "bs2_xy"))
    )
    return [
        (float(t_start), *map(float, p0)),
        (float(t_arrive_bs1), *map(float, p1)),
        (float(t_leave_bs1), *map(float, p1)),
        (float(t_arrive_bs2), *map(float, p2)),
    ]


class VelocityHuman:
    """A human driven by a commanded planar velocity (m/s), e.g. by an agent.

    The command is norm-clipped to ``max_speed`` (direction kept). The pelvis velocity ``u``
    follows it through two lags of ``time_constant`` (an intended velocity ``c_f``, then ``u``),
    the second one acceleration-limited::

        dc_f/dt = (cmd - c_f) / time_constant
        du/dt = clip_norm((c_f - u) / time_constant, max_accel)

    so the acceleration is continuous and bounded by ``max_accel`` and, each lag moving towards a
    point of the speed disc, ``|u| <= max_speed``. Position, velocity and distance walked are
    integrated together with RK4 (substeps <= ``MAX_SUBSTEP``), so the position is the integral
    of the reported velocity to O(h^4). The heading turns towards the command direction as an
    exactly integrated critically damped system (``HEADING_NATURAL_FREQUENCY``); a zero command
    keeps it. Point velocities are continuous; accelerations are finite and jump only when the
    command changes.
    """

    def __init__(
        self,
        start_xy: ArrayLike,
        heading: float = 0.0,
        body: HumanBody = HumanBody(),
        max_speed: float = MAX_WALKING_SPEED,
        max_accel: float = DEFAULT_MAX_ACCEL,
        time_constant: float = DEFAULT_TIME_CONSTANT,
    ) -> None:
        self.body = body
        self.max_speed = _positive(max_speed, "max_speed")
        self.max_accel = _positive(max_accel, "max_accel")
        self.time_constant = _positive(time_constant, "time_constant")
        self._start = _as_xy(start_xy, "start_xy")
        self._heading0 = self._check_heading(heading)
        self.reset()

    @staticmethod
    def _check_heading(heading: float) -> float:
        if not (isinstance(heading, int | float | np.number) and np.isfinite(heading)):
            raise ConfigurationError(f"heading must be a finite angle (rad), got {heading!r}")
        return float(heading)

    def reset(self, start_xy: ArrayLike | None = None, heading: float | None = None) -> None:
        """Stand still at ``start_xy`` facing ``heading`` at time 0 (defaults: constructor's)."""
        if start_xy is not None:
            self._start = _as_xy(start_xy, "start_xy")
        if heading is not None:
            self._heading0 = self._check_heading(heading)
        self.time = 0.0
        self._y = np.zeros(7)  # [x, y, u_x, u_y, c_f_x, c_f_y, distance walked]
        self._y[:2] = self._start
        self._cmd = np.zeros(2)
        self._psi = self._psi_target = self._heading0
        self._psi_rate = 0.0

    @property
    def command(self) -> np.ndarray:
        """The current (clipped) velocity command (m/s)."""
        return self._cmd.copy()

    def set_velocity(self, v: ArrayLike) -> np.ndarray:
        """Command a planar velocity (m/s); returns it after norm clipping to ``max_speed``."""
        cmd = _as_xy(v, "velocity command")
        norm = float(np.hypot(cmd[0], cmd[1]))
        if norm > self.max_speed:
            cmd *= self.max_speed / norm
        self._cmd = cmd
        if norm > _MIN_COMMAND:  # nearest equivalent angle: turn the short way
            self._psi_target = self._psi + float(_wrap(np.arctan2(cmd[1], cmd[0]) - self._psi))
        return cmd.copy()

    def _accel(self, u: np.ndarray, c_f: np.ndarray) -> np.ndarray:
        acc = (c_f - u) / self.time_constant
        norm = float(np.hypot(acc[0], acc[1]))
        return acc * (self.max_accel / norm) if norm > self.max_accel else acc

    def _rates(self, y: np.ndarray) -> np.ndarray:
        u, c_f = y[2:4], y[4:6]
        dc_f = (self._cmd - c_f) / self.time_constant
        return np.concatenate([u, self._accel(u, c_f), dc_f, [np.hypot(u[0], u[1])]])

    def step(self, dt: float) -> None:
        """Advance time by dt (s) holding the command."""
        dt = _positive(dt, "dt")
        n = int(np.ceil(dt / MAX_SUBSTEP))
        h, y = dt / n, self._y
        for _ in range(n):  # substeps of one human, not a loop over points
            k1 = self._rates(y)
            k2 = self._rates(y + 0.5 * h * k1)
            k3 = self._rates(y + 0.5 * h * k2)
            k4 = self._rates(y + h * k3)
            y = y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        speed = float(np.hypot(y[2], y[3]))
        if speed > self.max_speed:  # round-off guard: the exact flow stays in the disc
            y[2:4] *= self.max_speed / speed
        self._y = y
        # critically damped heading: x(t) = (x0 + (v0 + w x0) t) exp(-w t), x = psi - target
        w, x0, v0 = HEADING_NATURAL_FREQUENCY, self._psi - self._psi_target, self._psi_rate
        b, decay = v0 + w * x0, np.exp(-w * dt)
        self._psi = self._psi_target + (x0 + b * dt) * decay
        self._psi_rate = (v0 - w * b * dt) * decay
        self.time += dt

    def state(self) -> HumanState:
        """The skeleton at the current time."""
        xy, u, c_f = self._y[:2], self._y[2:4], self._y[4:6]
        acc = self._accel(u, c_f)
        err = c_f - u
        derr = (self._cmd - c_f) / self.time_constant - acc
        norm = float(np.hypot(err[0], err[1]))
        if norm > self.max_accel * self.time_constant:  # saturated: only the direction turns
            n = err / norm
            jerk = self.max_accel * (derr - n * (n @ derr)) / norm
        else:
            jerk = derr / self.time_constant
        w = HEADING_NATURAL_FREQUENCY
        psi_acc = -w * w * (self._psi - self._psi_target) - 2.0 * w * self._psi_rate
        heading = _Jet(self._psi, self._psi_rate, psi_acc)
        return _pose(self.body, xy, u, acc, jerk, heading, float(self._y[6]))
