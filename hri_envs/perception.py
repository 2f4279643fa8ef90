"""A person tracker between the world and the shield: latency, noise, dropouts, a slow rate.

``Perception`` configures it per env (``perception=`` of both envs); :class:`Tracker`
runs it. Only what the shield reads (``ShieldState.human_p / human_v / human_a``) is
degraded; the env's own metrics (``safety_field``, violations, ``min_distance``) stay on
the true human. On the control-tick grid (period dt):

- a frame is captured on the first control tick of each tracker period ``1 / rate_hz``
  (every tick when ``rate_hz`` is None);
- each point gets Gaussian noise, ``noise`` m per axis, its norm clipped at ``noise_bound``
  (so the declared bound holds by construction);
- a frame is dropped with probability ``drop_rate``, never more than ``max_drops`` in a
  row; the shield keeps the last frame it got;
- a frame reaches the shield ``ceil(latency / dt)`` ticks after its capture (a delay line);
- the velocity is the finite difference of the newest delivered frame and the newest one
  captured at least ``velocity_window`` before it; there is no acceleration (zeros).

Before its first frame arrives the tracker reports the human's pose at reset, as a
tracker that has watched the person stand there (every scenario starts at rest).
Seeded from the env's generator at reset: deterministic per seed.
"""

from __future__ import annotations

import math
import numbers
from collections import deque
from dataclasses import dataclass

import numpy as np

from hri_envs.checks import check_number
from hri_envs.errors import ConfigurationError
from hri_envs.human import MAX_WALKING_SPEED
from hri_envs.skeleton import N_POINTS, POINT_NAMES
from shields.robust import PerceptionBounds

#: Per-point speed bounds, m/s (POINT_NAMES order): the ISO 13855 walking speed 1.6 m/s
#: for the trunk (head, neck, torso, shoulders, hips) and the gait's limbs at that walking
#: speed, measured on the scripted and velocity humans (max over the battery's schedules,
#: elbows 2.3, hands 3.3, knees 2.7, feet 4.3 m/s) with ~10 % to spare.
_LIMB_SPEED = {"elbow": 2.5, "hand": 3.7, "knee": 3.0, "foot": 4.7}
#: Per-point acceleration bounds, m/s^2: measured maxima (trunk 3.3 walking, 9.4 at the
#: shoulders while turning; elbows 7.4, hands 15, knees 12, feet 28) with ~10 % to spare.
#: The battery's ``steps_in`` (0.5 m in 0.6 s, 8.7 m/s^2 at the trunk) exceeds them.
_ACCEL = {"head": 3.7, "neck": 3.7, "torso": 3.7, "shoulder": 10.5, "hip": 6.0,
          "elbow": 8.2, "hand": 16.5, "knee": 13.5, "foot": 31.0}


def _per_point(table: dict[str, float], default: float) -> tuple[float, ...]:
    return tuple(next((v for k, v in table.items() if k in name), default)
                 for name in POINT_NAMES)


POINT_SPEED_BOUND = _per_point(_LIMB_SPEED, MAX_WALKING_SPEED)
POINT_ACCEL_BOUND = _per_point(_ACCEL, 3.7)


@dataclass(frozen=True)
class Perception:
    """A person tracker's imperfections and the bounds the robust shield may rely on.

    ``Perception()`` is perfect: the shield reads the true human (positions, velocities
    and accelerations), exactly as without it.

    Attributes:
        latency: s from capture to the shield (rounded up to control ticks).
        noise: m, standard deviation of the position noise per axis and point.
        drop_rate: probability that a frame is lost, in [0, 1).
        rate_hz: tracker frame rate, Hz, at most the control rate; None: every tick.
        noise_bound: m, the noise's norm is clipped here; None: 3 * noise.
        max_drops: at most this many frames in a row are lost (a bound on the hold).
        velocity_window: s, the finite difference's shortest baseline.
        max_speed: m/s per point (15,) or one number for all: the human never moves a
            point faster (default POINT_SPEED_BOUND, 1.6 m/s at the trunk).
        max_accel: m/s^2 per point (15,) or one number (default POINT_ACCEL_BOUND).
    """

    latency: float = 0.0
    noise: float = 0.0
    drop_rate: float = 0.0
    rate_hz: float | None = None
    noise_bound: float | None = None
    max_drops: int = 1
    velocity_window: float = 0.1
    max_speed: float | tuple[float, ...] = POINT_SPEED_BOUND
    max_accel: float | tuple[float, ...] = POINT_ACCEL_BOUND

    def __post_init__(self) -> None:
        check_number("Perception.latency", self.latency, low=0.0, strict=False)
        check_number("Perception.noise", self.noise, low=0.0, strict=False)
        check_number("Perception.drop_rate", self.drop_rate, low=0.0, strict=False, high=0.99)
        if self.rate_hz is not None:
            check_number("Perception.rate_hz", self.rate_hz, low=0.0)
        if self.noise_bound is not None:
            check_number("Perception.noise_bound", self.noise_bound, low=0.0, strict=False)
        if (isinstance(self.max_drops, bool) or not isinstance(self.max_drops, numbers.Integral)
                or self.max_drops < 0):
            raise ConfigurationError(
                f"Perception.max_drops must be an integer >= 0, got {self.max_drops!r}")
        check_number("Perception.velocity_window", self.velocity_window, low=0.0)
        for name in ("max_speed", "max_accel"):
            object.__setattr__(self, name, _point_bounds(f"Perception.{name}", getattr(self, name)))

    @property
    def is_perfect(self) -> bool:
        """No latency, noise, drops or slow rate: the shield reads the true human."""
        return (self.latency == 0.0 and self.noise == 0.0 and self.drop_rate == 0.0
                and self.rate_hz is None)

    @property
    def noise_limit(self) -> float:
        """The noise's norm bound, m (``noise_bound``, default 3 * noise)."""
        return 3.0 * self.noise if self.noise_bound is None else float(self.noise_bound)

    def ticks(self, dt: float) -> tuple[int, int, int]:
        """(latency ticks, largest gap between captures, velocity baseline) in ticks."""
        lat = math.ceil(self.latency / dt - 1e-9)
        gap = 1 if self.rate_hz is None else math.ceil(1.0 / (self.rate_hz * dt) - 1e-9)
        return lat, gap, max(1, math.ceil(self.velocity_window / dt - 1e-9))

    def check_rate(self, control_hz: float) -> None:
        """ConfigurationError unless the tracker is not faster than the control loop."""
        if self.rate_hz is not None and self.rate_hz > control_hz * (1.0 + 1e-9):
            raise ConfigurationError(
                f"Perception.rate_hz must be <= control_hz = {control_hz:g}, got {self.rate_hz:g}")

    def bounds(self, dt: float) -> PerceptionBounds | None:
        """What the shield may rely on (docs/SHIELD.md, R1); None when perfect.

        age A = (latency ticks + largest gap * (1 + max_drops)) dt covers the oldest
        frame the shield can hold until the next tick; r_j = noise_bound + V_j A;
        e_j = 2 noise_bound / baseline + a_j (A + baseline + largest hold).
        """
        if self.is_perfect:
            return None
        lat, gap, window = self.ticks(dt)
        hold = gap * (1 + self.max_drops)
        age = (lat + hold) * dt
        speed, accel = np.asarray(self.max_speed), np.asarray(self.max_accel)
        e_p = self.noise_limit
        baseline = window * dt
        return PerceptionBounds(
            position=e_p + speed * age,
            velocity=2.0 * e_p / baseline + accel * (age + baseline + hold * dt),
            speed=speed)


def _point_bounds(name: str, value: object) -> tuple[float, ...]:
    if isinstance(value, numbers.Real):
        value = (value,) * N_POINTS
    if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != N_POINTS:
        raise ConfigurationError(f"{name} must be a number or {N_POINTS} numbers, got {value!r}")
    return tuple(check_number(f"{name}[{i}]", v, low=0.0) for i, v in enumerate(value))


class Tracker:
    """The tracker of a :class:`Perception` on a control grid of period ``dt``."""

    def __init__(self, perception: Perception, dt: float) -> None:
        self.perception = perception
        self.dt = float(dt)
        self._lat, self._gap, self._window = perception.ticks(self.dt)

    def reset(self, rng: np.random.Generator, positions: np.ndarray) -> None:
        """Start at tick 0 with the human standing at ``positions`` (15, 3)."""
        self._rng = rng
        self._tick = -1
        self._drops = 0
        self._line: deque[tuple[int, np.ndarray]] = deque()   # captured, not yet delivered
        still = np.array(positions, dtype=float)
        # delivered frames (capture tick, positions), newest last. The reset pose counts
        # as seen one baseline before tick 0: the human stood there (it starts at rest).
        # enough frames to reach one baseline plus the longest hold back (one per tick)
        keep = self._window + self._gap * (1 + self.perception.max_drops) + 2
        self._frames: deque[tuple[int, np.ndarray]] = deque([(-self._window, still)],
                                                            maxlen=keep)
        self.last_capture = -self._window

    def observe(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one control tick with the true ``positions``: (p, v, a) the shield reads."""
        self._tick += 1
        k = self._tick
        p = self.perception
        rate = p.rate_hz
        captures = rate is None or k == 0 or (
            math.floor(k * self.dt * rate + 1e-9) > math.floor((k - 1) * self.dt * rate + 1e-9))
        if captures:
            dropped = p.drop_rate > 0.0 and self._drops < p.max_drops and bool(
                self._rng.random() < p.drop_rate)
            self._drops = self._drops + 1 if dropped else 0
            if not dropped:
                self._line.append((k, positions + self._noise(positions.shape)))
        while self._line and self._line[0][0] + self._lat <= k:
            self._frames.append(self._line.popleft())
        t_new, p_new = self._frames[-1]
        self.last_capture = t_new
        velocity = np.zeros_like(p_new)
        for t_old, p_old in reversed(self._frames):
            if t_old <= t_new - self._window:
                velocity = (p_new - p_old) / ((t_new - t_old) * self.dt)
                break
        return p_new, velocity, np.zeros_like(p_new)

    def _noise(self, shape: tuple[int, ...]) -> np.ndarray:
        sigma = self.perception.noise
        if sigma == 0.0:
            return np.zeros(shape)
        n = self._rng.normal(0.0, sigma, shape)
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        limit = self.perception.noise_limit
        return n * np.minimum(1.0, limit / np.maximum(norm, 1e-300))

